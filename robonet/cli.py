"""The ``robonet`` console script.

::

    robonet run RECIPE [--profile P ...] [--set key=value ...] [--out DIR] [--seed N]
                       [--workers N] [--backend process|ray|serial] [--resume]
    robonet resume RUN_DIR
    robonet report RUN_DIR
    robonet compare RUN_DIR [RUN_DIR ...] [--plot FILE.png] [--markdown]
    robonet export RUN_DIR [--top K] [--out DIR]
    robonet render DESIGN.json -o FILE.png [--terrain T] [--backend auto|mujoco|matplotlib]
    robonet train-design DESIGN.json|--design ant-v5 [--terrain T] [--steps N] [--out DIR]

``run`` resolves the recipe (:mod:`robonet.config`), saves the resolved config in the run
directory and dispatches on its ``experiment``. Bad input (a missing file, an unknown component,
a wrong type, a value out of range) is one line on stderr and exit status 2, never a traceback
(``ROBONET_DEBUG=1`` shows it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from robonet import config as cfg

USER_ERRORS = (ValueError, TypeError, FileNotFoundError, NotADirectoryError, KeyError, json.JSONDecodeError)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robonet", description="Sample-efficient robot co-design with GFlowNets.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a recipe (YAML)")
    r.add_argument("recipe", help="path to the recipe, e.g. recipes/flat.yaml")
    r.add_argument("--out", help="run directory (default: runs/<recipe>[-<profiles>]/seed<N>)")
    r.add_argument("--seed", type=int, help="overrides the recipe's seed")
    r.add_argument("--profile", action="append", default=[], metavar="P",
                   help="merge the recipe's profiles.P section (repeatable; applied in order)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one entry, e.g. --set generator.iterations=200 (repeatable; after profiles)")
    r.add_argument("--workers", type=int, help="evaluation workers (codesign recipes)")
    r.add_argument("--backend", choices=["process", "ray", "serial"], help="evaluation backend (codesign recipes)")
    r.add_argument("--resume", action="store_true", help="continue from the run directory's checkpoint")
    r.set_defaults(func=_run)

    s = sub.add_parser("resume", help="continue a stopped or killed run from its directory")
    s.add_argument("run_dir")
    s.set_defaults(func=_resume)

    s = sub.add_parser("report", help="print a finished run's best designs and redraw its plots")
    s.add_argument("run_dir")
    s.set_defaults(func=_report)

    s = sub.add_parser("compare", help="compare finished runs side by side")
    s.add_argument("run_dirs", nargs="+")
    s.add_argument("--plot", help="also write their best-so-far curves to this PNG")
    s.add_argument("--markdown", action="store_true", help="print the tables as Markdown")
    s.set_defaults(func=_compare)

    s = sub.add_parser("export", help="write the top designs of a run as standalone MJCF XML and design JSON")
    s.add_argument("run_dir")
    s.add_argument("--top", type=int, default=3, help="how many designs (default 3)")
    s.add_argument("--out", help="output directory (default: RUN_DIR/export)")
    s.set_defaults(func=_export)

    s = sub.add_parser("render", help="draw a design to a PNG (MuJoCo offscreen, or matplotlib without GL)")
    s.add_argument("design_file")
    s.add_argument("-o", "--output", required=True)
    s.add_argument("--terrain", default="flat")
    s.add_argument("--backend", default="auto", choices=["auto", "mujoco", "matplotlib"])
    s.set_defaults(func=_render)

    from robonet.evaluation.train_design import add_cli

    add_cli(sub)
    return p


def _run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    if args.workers is not None:
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        overrides.append(f"evaluation.workers={args.workers}")
    if args.backend is not None:
        overrides.append(f"evaluation.backend={args.backend}")
    config = cfg.resolve(args.recipe, args.profile, overrides)
    name = "-".join([Path(args.recipe).stem, *args.profile])
    out = Path(args.out) if args.out else Path("runs") / name / f"seed{config.seed}"
    if args.resume and not (out / "checkpoint.pt").is_file():
        raise FileNotFoundError(f"--resume needs a checkpoint, but {out / 'checkpoint.pt'} does not exist")
    cfg.save_config(config, out / "config.yaml")
    return _execute(config, out, args.resume)


def _execute(config, out: Path, resume: bool) -> int:
    summary = cfg.experiment_module(config.experiment).run(config, out, resume=resume)
    # The designs themselves are in summary.json; the terminal gets the figures.
    brief = {k: ([{f: v for f, v in b.items() if f != "design"} for b in val] if k == "best" else val)
             for k, val in summary.items()}
    print(json.dumps(brief, indent=2))
    print(f"wrote {out}/")
    return 0


def _run_dir(path: str) -> Path:
    run_dir = Path(path)
    if not run_dir.is_dir():
        raise NotADirectoryError(f"run directory {path!r} does not exist")
    return run_dir


def _resume(args: argparse.Namespace) -> int:
    run_dir = _run_dir(args.run_dir)
    saved = run_dir / "config.yaml"
    if not saved.is_file():
        raise FileNotFoundError(f"{saved} does not exist: is {args.run_dir!r} a run directory?")
    config = cfg.resolve(saved)
    return _execute(config, run_dir, resume=True)


def _terrain_of(run_dir: Path):
    from robonet.envs.terrains import make_terrain

    saved = run_dir / "config.yaml"
    if saved.is_file():
        import yaml

        terrain = (yaml.safe_load(saved.read_text()) or {}).get("terrain", {})
        if isinstance(terrain, dict) and "name" in terrain:
            return make_terrain(terrain["name"], **terrain.get("params", {}))
    return make_terrain("flat")


def _report(args: argparse.Namespace) -> int:
    from robonet.report import plot_run, report_text

    run_dir = _run_dir(args.run_dir)
    print(report_text(run_dir))
    for path in plot_run(run_dir, _terrain_of(run_dir)):
        print(f"wrote {path}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from robonet.report import compare_runs

    print(compare_runs([_run_dir(d) for d in args.run_dirs], args.plot, markdown=args.markdown))
    return 0


def _export(args: argparse.Namespace) -> int:
    from robonet.envs.design import RobotDesign
    from robonet.envs.mjcf import export_xml
    from robonet.report import read_summary

    if args.top < 1:
        raise ValueError(f"--top must be >= 1, got {args.top}")
    run_dir = _run_dir(args.run_dir)
    best = read_summary(run_dir)["best"][: args.top]
    out = Path(args.out) if args.out else run_dir / "export"
    out.mkdir(parents=True, exist_ok=True)
    terrain = _terrain_of(run_dir)
    for i, entry in enumerate(best, 1):
        design = RobotDesign.from_dict(entry["design"])
        (out / f"design_{i}.json").write_text(design.to_json(indent=2) + "\n")
        xml = export_xml(design, out / f"design_{i}.xml", terrain)
        print(f"#{i}: return {entry['final_return']:.1f}, {entry['final_distance']:.2f} m -> {xml}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from robonet.envs.design import RobotDesign
    from robonet.envs.terrains import make_terrain
    from robonet.render import render

    path = Path(args.design_file)
    if not path.is_file():
        raise FileNotFoundError(f"design file {args.design_file!r} does not exist")
    design = RobotDesign.from_json(path.read_text())
    used = render(design, args.output, make_terrain(args.terrain), backend=args.backend)
    print(f"wrote {args.output} ({used})")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as err:
        if os.environ.get("ROBONET_DEBUG"):  # the traceback, for a bug report
            raise
        text = str(err) if not isinstance(err, KeyError) else f"missing entry {err}"
        print(f"robonet: error: {' '.join(text.split())}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # a subcommand's own usage error, given as text
        if isinstance(exc.code, str):
            print(f"robonet: error: {exc.code}", file=sys.stderr)
            return 2
        raise
    except KeyboardInterrupt:
        print("robonet: interrupted; `robonet resume RUN_DIR` continues a run", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `robonet report RUN | head`: the reader left; nothing is wrong with the run
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit-time flush stays quiet
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
