"""Full training of one design with the same evaluator that judged it: curve CSV and PNG, policy weights.

This is the last step of a co-design run (train the top designs with the full budget) and the
reference run of Gymnasium's Ant morphology (``--design ant-v5``). Exposed on the command line as
``robonet train-design DESIGN.json|--design ant-v5 --terrain flat --steps N [--out DIR]``.

The output directory is a record like a run directory (:mod:`robonet.rundir.lock`): locked while the
training runs, and never overwritten in silence (``overwrite=True`` / ``--overwrite`` moves an
earlier result aside to ``DIR.old-<timestamp>``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robonet.core import plugins
from robonet.core.stats import format_mean_se
from robonet.core.validate import is_whole
from robonet.rundir import RunClaim, RunDirectory, checks
from robonet.rundir.records import TRAIN_CONFIG, record_of

if TYPE_CHECKING:   # the command line builds its parser (and answers --help) before it imports MuJoCo or torch
    from robonet.envs.design import RobotDesign
    from robonet.evaluation.ppo import PPOConfig, PPOEvaluator
    from robonet.evaluation.result import EvaluationResult

#: ``--design NAME``: the hand-made designs by name, each a ``module:function`` that builds it
NAMED_DESIGNS = {"ant-v5": "robonet.envs.presets:ant_v5_design"}


def named_design(name: str) -> RobotDesign:
    import importlib

    module, _, function = NAMED_DESIGNS[name].partition(":")
    return getattr(importlib.import_module(module), function)()


class _Progress:
    """Prints steps, frames/s, ETA and the latest curve point at most every ``every_s`` seconds."""

    def __init__(self, total: int, every_s: float = 10.0, stream=None):
        self.total, self.every_s, self.stream = total, every_s, stream
        self.start = self.last = time.perf_counter()

    def __call__(self, curve: dict[str, Any]) -> None:
        now = time.perf_counter()
        spent = curve["timesteps_spent"]
        if now - self.last < self.every_s and spent < self.total:
            return
        self.last = now
        fps = spent / max(now - self.start, 1e-9)
        eta = (self.total - spent) / max(fps, 1e-9)
        point = ""
        if curve["returns"]:
            point = f"  return {curve['returns'][-1]:8.1f}  distance {curve['distances'][-1]:6.2f} m"
        print(f"{spent:>10d}/{self.total} steps ({100 * spent / self.total:5.1f}%)  {fps:6.0f} frames/s  "
              f"ETA {eta / 60:6.1f} min{point}", file=self.stream, flush=True)


def write_curve_csv(result: EvaluationResult, path: str | Path) -> Path:
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["timesteps", "return", "forward_distance", "episodes"])
        w.writerows(zip(result.timesteps, result.returns, result.distances, result.episodes))
    return path


def plot_curve(result: EvaluationResult, path: str | Path, title: str = "") -> Path:
    """Return and forward distance against timesteps, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_d) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, values, label in ((ax_r, result.returns, "mean episode return"),
                              (ax_d, result.distances, "mean forward distance (m)")):
        ax.plot(result.timesteps, values, lw=1.2)
        ax.set_xlabel("timesteps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title or f"{result.terrain}: {result.budget:,} timesteps, seed {result.seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def train_design(design: RobotDesign | str, terrain: str = "flat", steps: int = 1_000_000,
                 out_dir: str | Path = "runs/train-design", seed: int = 0,
                 config: PPOConfig | dict[str, Any] | None = None, verbose: bool = True,
                 overwrite: bool = False) -> EvaluationResult:
    """Train ``design`` for ``steps`` timesteps; write ``design.json``, ``curve.csv``, ``curve.png``,
    ``policy.pt`` (:func:`~robonet.evaluation.networks.save_policy`; run it with
    ``policy_from_state(load_policy(path))``), ``train_config.json`` (the terrain and the imports
    it needs, read back by every command) and ``result.json`` to ``out_dir``.

    Every argument is checked before ``out_dir`` is created. An ``out_dir`` that already holds a
    result is refused (:class:`~robonet.rundir.lock.RunDirectoryError`) unless ``overwrite``, which
    moves it aside first; another process training into it is refused too.
    """
    from robonet.envs.design import RobotDesign
    from robonet.evaluation.networks import save_policy
    from robonet.evaluation.ppo import PPOEvaluator

    if isinstance(design, str):
        design = RobotDesign.from_json(design)
    if not isinstance(design, RobotDesign):
        raise TypeError(f"design must be a RobotDesign or its JSON, got {type(design).__name__}")
    terrain = checks.terrain_option(terrain, what="terrain")   # a name or a terrain key with parameters
    if not is_whole(steps) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    checks.seed(seed)
    progress = _Progress(steps) if verbose else None
    evaluator = PPOEvaluator(config, keep_policy=True, progress=progress)  # checks the config's fields
    out = checks.output_dir(out_dir, "out_dir")
    record = RunDirectory(out, what="output directory", resumable=False)
    if not overwrite:
        record.refuse_if_holds_run()
    with RunClaim(record, new_run=True, overwrite=overwrite, undo_on=(ValueError, TypeError)):
        result = evaluator(design, terrain, steps, seed)
        (out / "design.json").write_text(design.to_json(indent=1))
        write_curve_csv(result, out / "curve.csv")
        if result.timesteps:
            plot_curve(result, out / "curve.png", f"{design.num_nodes}-node design on {terrain}: "
                                                  f"{result.timesteps_spent:,} timesteps, seed {seed}")
        if result.policy_state is not None:
            save_policy(out / "policy.pt", result.policy_state, result)
        _write_train_config(out, design, terrain, steps, seed, evaluator)
        (out / "result.json").write_text(json.dumps(result.to_dict(), indent=1))  # last: the record is complete
    return result


def _write_train_config(out: Path, design: RobotDesign, terrain: str, steps: int, seed: int,
                        evaluator: PPOEvaluator, seeds: list[int] | None = None) -> None:
    """``train_config.json``: what the training needs to be read back (its terrain with parameters, and the
    imports that registered a user's terrain), so ``play``/``render``/``report`` of it need no ``--import``."""
    from robonet.envs.terrains import parse_terrain_key

    name, params = parse_terrain_key(terrain)
    record = {"command": "train-design", "design_key": design.key, "terrain": {"name": name, "params": params},
              "steps": steps, "seed": seed, **({"seeds": seeds} if seeds else {}),
              "ppo": evaluator.config.to_dict(), "imports": plugins.loaded()}
    (out / TRAIN_CONFIG).write_text(json.dumps(record, indent=1) + "\n")


# -- command line ------------------------------------------------------------------------------
def add_cli(subparsers, parents=()) -> argparse.ArgumentParser:
    """Add ``train-design`` to an ``argparse`` subparsers object (``robonet/cli.py`` wires it in, with
    the ``parents`` every subcommand shares)."""
    p = subparsers.add_parser("train-design", help="train one design with PPO and write its learning curve",
                              description=__doc__.splitlines()[0], parents=list(parents))
    _add_arguments(p)
    return p


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("design_file", nargs="?", help="design JSON file (RobotDesign.to_json)")
    p.add_argument("--design", choices=sorted(NAMED_DESIGNS), help="a named design instead of a file")
    checks.add_terrain_arguments(p, "terrain (default: the design file's run's terrain, else flat)")
    p.add_argument("--steps", type=checks.count_arg, default=1_000_000,
                   help="training timesteps (default: 1,000,000)")
    p.add_argument("--out", default=None, help="output directory (default: runs/train-design/<name>-<terrain>)")
    p.add_argument("--seed", type=checks.seed_arg, default=0)
    p.add_argument("--seeds", type=checks.count_arg, default=1,
                   help="train S times with the seeds SEED..SEED+S-1, each into OUT/seed<N>/, and write the design's "
                        "quality (mean ± s.e. of return and distance) to OUT/quality.json (default 1: one training in OUT)")
    p.add_argument("--config", default=None,
                   help="JSON or YAML file of PPOConfig fields to override, or a run's config.yaml (its evaluation.ppo); "
                        "default: the design file's run's PPO settings, else PPOConfig's")
    p.add_argument("--overwrite", action="store_true",
                   help="move a result already in --out aside (to OUT.old-<timestamp>) and train afresh")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_cli)


def _read_config(path: str | Path) -> PPOConfig:
    from robonet.evaluation.ppo import PPOConfig

    raw = checks.read_yaml(path, "--config file") or {}
    if not isinstance(raw, dict):
        raise ValueError(f"--config file {str(path)!r} must map PPOConfig fields to values, got {type(raw).__name__}")
    if raw.get("experiment") == "codesign":   # a run's config.yaml: the PPO its candidates and finalists trained with
        from robonet.core import config as cfg

        return cfg.resolve(path, recorded=True).evaluation.ppo
    try:
        return PPOConfig.from_dict(raw)
    except (ValueError, TypeError, KeyError) as err:
        raise ValueError(f"--config file {str(path)!r}: {' '.join(str(err).split())}") from None


def run_cli(args: argparse.Namespace) -> int:
    """``robonet train-design``: every input is checked (terrain, design file, config, --out) before training."""
    if (args.design_file is None) == (args.design is None):
        raise SystemExit("train-design: give exactly one of DESIGN.json or --design {" + ",".join(NAMED_DESIGNS) + "}")
    args.terrain = checks.terrain_of_args(args)   # the terrain key, parameters included (None: not given)
    home = None
    if args.design is not None:
        design, name = named_design(args.design), args.design
    else:
        design, name = checks.read_design(args.design_file), Path(args.design_file).stem
        home = record_of(Path(args.design_file), kinds=("summary.json",))   # a co-design run's export
        if home is not None and not (home / "config.yaml").is_file():
            home = None   # only its config.yaml says how its designs were judged
    run = None
    if home is not None:   # a design exported from a run trains where, and as, the run judged it
        from robonet.core import config as cfg

        run = cfg.resolve(home / "config.yaml", recorded=True)   # its imports are imported too
    if args.terrain is None:
        args.terrain = run.terrain.key if run is not None else "flat"
    config = _read_config(args.config) if args.config else run.evaluation.ppo if run is not None else None
    if home is not None and not args.quiet:
        print(f"train-design: {args.design_file} comes from the run {home}: its terrain {args.terrain} and "
              f"{'its' if not args.config else 'the given'} PPO settings")
    from robonet.envs.terrains import terrain_slug

    out = checks.output_dir(args.out or f"runs/train-design/{name}-{terrain_slug(args.terrain)}")
    if not args.overwrite:
        RunDirectory(out, what="output directory", resumable=False).refuse_if_holds_run()
        if (out / "quality.json").is_file():
            raise ValueError(f"output directory {str(out)!r} holds a design's quality (quality.json); "
                             f"--overwrite moves it aside")
    args.active_run = out
    if args.seeds > 1:
        return _train_seeds(design, args, config, out)
    result = train_design(design, args.terrain, args.steps, out, seed=args.seed, config=config,
                          verbose=not args.quiet, overwrite=args.overwrite)
    if not result.ok:
        print(f"train-design: training failed: {result.error}", file=sys.stderr)
        return 1
    print(f"final return {result.final_return:.1f}, forward distance {result.final_distance:.2f} m, "
          f"{result.timesteps_spent:,} timesteps in {result.wall_s:.0f} s; wrote {out}/")
    return 0


def _train_seeds(design: RobotDesign, args: argparse.Namespace, config: PPOConfig | None, out: Path) -> int:
    """``--seeds S``: S independent trainings, then the design's quality over them (``quality.json``, written last)."""
    from robonet.experiments.final_stage import quality_of

    seeds = [args.seed + k for k in range(args.seeds)]
    results = []
    for seed in seeds:
        result = train_design(design, args.terrain, args.steps, out / f"seed{seed}", seed=seed, config=config,
                              verbose=not args.quiet, overwrite=args.overwrite)
        print(f"seed {seed}: final return {result.final_return:.1f}, forward distance {result.final_distance:.2f} m")
        results.append(result)
    quality = quality_of(results)
    record = {"design_key": design.key, "terrain": args.terrain, "budget": args.steps, "seed": args.seed,
              "seeds": seeds, "evaluator": results[0].evaluator, "quality": quality,
              "timesteps_spent": sum(r.timesteps_spent for r in results), "wall_s": sum(r.wall_s for r in results)}
    from robonet.evaluation.ppo import PPOEvaluator

    _write_train_config(out, design, args.terrain, args.steps, args.seed, PPOEvaluator(config), seeds)
    (out / "quality.json").write_text(json.dumps(record, indent=1) + "\n")
    if not quality["seeds"]:
        print("train-design: every training failed", file=sys.stderr)
        return 1
    print(f"design quality over {quality['seeds']} trainings: return {format_mean_se(quality['return_mean'], math.nan if quality['return_se'] is None else quality['return_se'])}, "
          f"forward distance {format_mean_se(quality['distance_mean'], math.nan if quality['distance_se'] is None else quality['distance_se'], digits=2)} m; wrote {out}/quality.json")
    return 0
