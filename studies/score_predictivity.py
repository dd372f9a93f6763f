"""Does a candidate's score rank designs as full training does, and is it more signal than seed noise?

The designs are the hard ones: those a co-design run proposed in its last iterations (distinct,
trainable), read from the run's archive. Three steps, each resumable (results are appended to
JSON-lines files in ``--work`` as they arrive, and skipped when there):

1. ``truth``: every design trained from scratch for K timesteps (the final stage's budget) with
   ``--seeds`` PPO seeds, with the run's own PPO settings. The truth of a design is the mean of
   its seeds' final returns. A from-scratch candidate with budget B and the same seed sees exactly
   the first B timesteps of that training (constant learning rate: PPO's updates do not depend on
   the budget), so the from-scratch candidate scores come free as prefixes of these curves.
2. ``shared``: the same designs scored by the shared-policy evaluator. The shared weights are
   first trained as co-design would have trained them: the run's earlier candidates, replayed in
   the run's batches, each fine-tuned from the current weights and merged. Then every late design
   is fine-tuned from those weights for its candidate budget, with ``--seeds`` seeds.
3. ``report``: per estimator, Spearman's ρ of one seed's score against the truth of the other
   seeds (what one candidate evaluation achieves, with no noise shared between score and truth),
   ρ of the seeds' mean score against the whole truth (optimistic for from-scratch scores, whose
   curves are the truth's own first steps), and the variance of the score between designs over
   its variance between seeds of one design (signal / noise).

Usage::

    python studies/score_predictivity.py truth  --run runs/flat-quick/seed0 --work runs/pred-flat
    python studies/score_predictivity.py shared --run runs/flat-quick/seed0 --work runs/pred-flat
    python studies/score_predictivity.py report --run runs/flat-quick/seed0 --work runs/pred-flat

Measures no speed. Budget B is each design's own candidate budget under the run's budget rule
(what the generator sees), or ``--budget N`` for all.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from robonet.core import config as cfg
from robonet.core.stats import spearman

if TYPE_CHECKING:   # the library's heavy modules (torch, MuJoCo) are imported where they are used
    from robonet.envs.design import RobotDesign
    from robonet.evaluation import EvaluationResult

# -- the designs ---------------------------------------------------------------------------------


def late_designs(run_dir: Path, count: int, last_rows: int) -> list[RobotDesign]:
    """The ``count`` most recent distinct designs among the run's last ``last_rows`` candidate rows that trained."""
    from robonet.envs.design import RobotDesign
    from robonet.evaluation import DesignArchive

    config = cfg.resolve(run_dir / "config.yaml")
    with DesignArchive(run_dir / "archive.sqlite") as archive:
        rows = [r for r in archive.results(run_id=f"seed{config.seed}") if r.ok]
    seen, designs = set(), []
    for r in reversed(rows[-last_rows:]):
        if r.design_key not in seen and r.final_return == r.final_return:
            seen.add(r.design_key)
            designs.append(RobotDesign.from_json(r.design_json))
    if len(designs) < count:
        sys.exit(f"the run's last {last_rows} candidate rows hold {len(designs)} distinct designs; need {count}")
    return designs[:count]


# -- score estimators over a batch of curves ------------------------------------------------------


def theil_sen(t: list[float], r: list[float]) -> float:
    """The median of pairwise slopes: a slope that one outlying point cannot swing."""
    slopes = [(r[j] - r[i]) / (t[j] - t[i]) for i in range(len(t)) for j in range(i + 1, len(t)) if t[j] > t[i]]
    return statistics.median(slopes) if slopes else 0.0


def estimators(full_budget: int, horizons: tuple[int, ...] = ()) -> dict:
    """name -> (designs, results, budgets) -> scores. The first three are RateReward's modes; each of
    ``horizons`` adds ``projected`` with that K instead of ``full_budget`` (a shorter extrapolation)."""
    from robonet.experiments.codesign import results_batch
    from robonet.rewards import RateReward

    def rate(**kw):
        reward = RateReward(**kw)
        return lambda designs, results, budgets: reward(results_batch(designs, results, budgets))["score"].tolist()

    def per_curve(fn):
        return lambda designs, results, budgets: [fn(r) for r in results]

    def window(r: EvaluationResult) -> tuple[list[float], list[float]]:
        half = r.timesteps[-1] * 0.5
        pts = [(t, x) for t, x in zip(r.timesteps, r.returns) if t >= half] or list(zip(r.timesteps, r.returns))
        return [p[0] for p in pts], [p[1] for p in pts]

    def robust_projection(r: EvaluationResult) -> float:
        t, x = window(r)
        slope = theil_sen(t, x)
        return statistics.median(x) + slope * max(full_budget - statistics.median(t), 0.0)

    return {
        "projected": rate(mode="projected", full_budget=full_budget, window=0.5, anchor="fit"),
        "slope": rate(mode="slope"),
        "final": rate(mode="final"),
        "theil_sen_projected": per_curve(robust_projection),
        "window_mean": rate(mode="window_mean", window=0.5),
        "area_under_curve": per_curve(lambda r: statistics.fmean(r.returns)),
        **{f"projected_to_{h // 1000}k": rate(mode="projected", full_budget=h, window=0.5, anchor="fit")
           for h in horizons},
    }


def prefix(full: EvaluationResult, budget: int) -> EvaluationResult:
    """The curve a from-scratch candidate evaluation with ``budget`` timesteps (same seed) would have recorded."""
    from robonet.evaluation import EvaluationResult

    n = sum(1 for t in full.timesteps if t <= budget)
    n = max(n, 1)
    return EvaluationResult(full.design_key, full.design_json, full.terrain, budget, full.seed,
                            timesteps=full.timesteps[:n], returns=full.returns[:n], distances=full.distances[:n],
                            episodes=full.episodes[:n], final_return=full.returns[n - 1],
                            final_distance=full.distances[n - 1], timesteps_spent=budget)


def at_timestep(r: EvaluationResult, t: float) -> float:
    """The curve's return at its last point at or before ``t`` (its first point if none is)."""
    points = [x for ts, x in zip(r.timesteps, r.returns) if ts <= t]
    return points[-1] if points else r.returns[0]


# -- statistics (Spearman's rho: robonet.core.stats) -----------------------------------------------


def signal_to_noise(table: list[list[float]]) -> float:
    """Variance between the designs' mean scores over the mean variance between seeds of one design."""
    means = [statistics.fmean(row) for row in table]
    within = statistics.fmean(statistics.variance(row) for row in table)
    return statistics.variance(means) / within if within > 0 else math.inf


# -- files -------------------------------------------------------------------------------------------


def read_jsonl(path: Path) -> list[EvaluationResult]:
    from robonet.evaluation import EvaluationResult

    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [EvaluationResult.from_dict({k: v for k, v in row.items() if k != "policy_state"}) for row in rows]


def append_jsonl(path: Path, results: list[EvaluationResult]) -> None:
    with path.open("a") as f:
        for r in results:
            f.write(json.dumps(r.to_dict()) + "\n")


def train_missing(path: Path, evaluator, designs, budgets, seeds, terrain: str, workers: int) -> list[EvaluationResult]:
    """Evaluate each (design, seed) not yet in ``path``, one seed per pool call; returns every result."""
    from robonet.evaluation import EvaluationPool

    done = {(r.design_key, r.seed) for r in read_jsonl(path)}
    with EvaluationPool(evaluator, backend="process", num_workers=workers) as pool:
        for s in seeds:
            todo = [(d, b) for d, b in zip(designs, budgets) if (d.key, s) not in done]
            if todo:
                results = pool.evaluate([d for d, _ in todo], [b for _, b in todo], terrain=terrain, seed=s)
                append_jsonl(path, results)
                print(f"seed {s}: {len(results)} trained, {sum(r.timesteps_spent for r in results):,} timesteps",
                      flush=True)
    return read_jsonl(path)


def pretrained_shared_policy(run_dir: Path, config, work: Path, last_rows: int, workers: int):
    """A shared policy trained as co-design would have trained it on the run's earlier candidates.

    The candidate rows before the late ones, in the order the run made them, are replayed in batches
    of the run's batch size: each batch is fine-tuned from the current weights (each design with its
    own budget and seed) and merged, one version per batch. Resumable: the weights are saved after
    every batch (``work/shared_policy.pt``).
    """
    import torch

    from robonet.evaluation import DesignArchive, EvaluationPool
    from robonet.evaluation.shared_policy import SharedPolicy
    from robonet.experiments.recipe import design_space

    policy = SharedPolicy(config.evaluation.shared, config.evaluation.ppo, design_space(config.space))
    saved = work / "shared_policy.pt"
    done = 0
    if saved.is_file():
        state = torch.load(saved, weights_only=False)
        policy.load_state_dict(state["policy"])
        done = state["batches"]
    with DesignArchive(run_dir / "archive.sqlite") as archive:
        rows = [r for r in archive.results(run_id=f"seed{config.seed}")][:-last_rows]
    size = config.generator.batch_size
    batches = [rows[i:i + size] for i in range(0, len(rows), size)]
    for b, batch in enumerate(batches):
        if b < done:
            continue
        with EvaluationPool(policy.evaluator(), backend="process", num_workers=workers) as pool:
            results = pool.evaluate([r.design_json for r in batch], [r.budget for r in batch],
                                    terrain=config.terrain.name, seed=[r.seed for r in batch])
        merged = policy.merge(results)
        returns = [r.final_return for r in results if r.ok]
        print(f"shared policy batch {b + 1}/{len(batches)}: {merged} fine-tunes merged -> version {policy.version}, "
              f"median candidate return {statistics.median(returns) if returns else math.nan:.1f}, "
              f"{sum(r.timesteps_spent for r in results):,} timesteps", flush=True)
        torch.save({"policy": policy.state_dict(), "batches": b + 1}, saved)
    return policy


def budgets_of(config, designs, fixed: int | None) -> list[int]:
    """Each design's candidate budget under the run's budget rule, as ``robonet run`` builds it
    (``robonet.experiments.recipe.build``'s scorer), or ``fixed`` for all."""
    if fixed is not None:
        return [fixed] * len(designs)
    from robonet.experiments.recipe import build

    with tempfile.TemporaryDirectory(prefix="score-predictivity-") as scratch:
        parts = build(config, scratch)   # its pools start workers only when asked to evaluate: never here
        try:
            return [int(parts.scorer.budget_rule(d)) for d in designs]
        finally:
            parts.pool.close()
            parts.final_pool.close()
            parts.archive.close()
            parts.final_pool.archive.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("step", choices=["truth", "shared", "report"])
    p.add_argument("--run", required=True, help="the co-design run whose late designs are measured")
    p.add_argument("--work", required=True, help="directory for this benchmark's results (resumable)")
    p.add_argument("--designs", type=int, default=20)
    p.add_argument("--last-rows", type=int, default=64, help="candidate rows counted as late (4 quick iterations)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--budget", type=int, help="one candidate budget for all (default: the run's budget rule)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--set", action="append", default=[], dest="overrides",
                   help="override the run's config, e.g. evaluation.shared.transfer=trunk (use a new --work)")
    p.add_argument("--horizons", type=int, nargs="*", default=[],
                   help="report: also project each curve to these timesteps instead of K (e.g. 30000 40000)")
    args = p.parse_args()
    import torch

    from robonet.evaluation import PPOEvaluator

    torch.set_num_threads(1)
    run_dir, work = Path(args.run), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    config = cfg.resolve(run_dir / "config.yaml", (), args.overrides)
    designs = late_designs(run_dir, args.designs, args.last_rows)
    K, terrain = config.final.budget, config.terrain.name
    budgets = budgets_of(config, designs, args.budget)
    if args.step == "truth":
        train_missing(work / "truth.jsonl", PPOEvaluator(config.evaluation.ppo), designs, [K] * len(designs),
                      args.seeds, terrain, args.workers)
        return
    if args.step == "shared":
        shared = pretrained_shared_policy(run_dir, config, work, args.last_rows, args.workers)
        train_missing(work / "shared.jsonl", shared.evaluator(), designs, budgets, args.seeds, terrain, args.workers)
        return
    truth = {(r.design_key, r.seed): r for r in read_jsonl(work / "truth.jsonl") if r.ok}
    keep = [i for i, d in enumerate(designs) if all((d.key, s) in truth for s in args.seeds)]
    designs, budgets = [designs[i] for i in keep], [budgets[i] for i in keep]
    true_return = [statistics.fmean(truth[(d.key, s)].final_return for s in args.seeds) for d in designs]
    between = statistics.variance(true_return)
    within = statistics.fmean(statistics.variance([truth[(d.key, s)].final_return for s in args.seeds])
                              for d in designs)
    print(f"{len(designs)} late designs of {run_dir}, {terrain}; truth = mean {K:,}-step return over seeds "
          f"{args.seeds} (between/within variance of the truth itself: {between / within:.1f})")
    sources = {"from scratch": {(d.key, s): prefix(truth[(d.key, s)], b) for d, b in zip(designs, budgets)
                                for s in args.seeds}}
    shared = {(r.design_key, r.seed): r for r in read_jsonl(work / "shared.jsonl")}
    if all((d.key, s) in shared for d in designs for s in args.seeds):
        sources["shared"] = shared
    # A from-scratch candidate of seed s is the start of the truth's seed-s training: scored against the
    # truth of the *other* seeds, so that the two share no noise (the same for the shared evaluator).
    held_out = [[statistics.fmean(truth[(d.key, t)].final_return for t in args.seeds if t != s) for d in designs]
                for s in args.seeds]
    # Zero- and few-shot: the curve's first point (episodes of the first batch, collected before any
    # update on this design) and its last point within 5k timesteps, mean ± s.e. over designs x seeds.
    for source, results in sources.items():
        cells = []
        for at in (0, 5120):
            values = [at_timestep(results[(d.key, s)], at) for d in designs for s in args.seeds]
            mean = statistics.fmean(values)
            cells.append(f"{mean:7.1f} ± {statistics.stdev(values) / math.sqrt(len(values)):5.1f}")
        print(f"{source:>13s}: return of the first batch (zero-shot) {cells[0]}, within 5k timesteps {cells[1]}")
    print(f"{'evaluator':>13s} {'estimator':>20s} {'rho one seed':>13s} {'rho seed mean':>14s} {'signal/noise':>13s}")
    for source, results in sources.items():
        for name, fn in estimators(K, tuple(args.horizons)).items():
            table = [[0.0] * len(args.seeds) for _ in designs]
            for j, s in enumerate(args.seeds):
                scores = fn(designs, [results[(d.key, s)] for d in designs], budgets)
                for i, x in enumerate(scores):
                    table[i][j] = x
            one = statistics.fmean(spearman([row[j] for row in table], held_out[j]) for j in range(len(args.seeds)))
            rho = spearman([statistics.fmean(row) for row in table], true_return)
            print(f"{source:>13s} {name:>20s} {one:+13.2f} {rho:+14.2f} {signal_to_noise(table):13.1f}")


if __name__ == "__main__":
    main()
