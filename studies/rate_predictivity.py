"""Does a candidate's short learning curve predict how good the design is after full training?

Every fully trained curve (``robonet train-design`` outputs and the final trainings in a run's
archive) holds, in its first B timesteps, exactly what a candidate evaluation of the same design,
seed and PPO settings with budget B saw: PPO's updates do not depend on the budget (constant
learning rate). So each full curve gives one pair (score of its first B steps, return after K).
This prints, per budget B, the Spearman rank correlation between the K-step return and each
candidate score: the rate reward's ``projected`` and ``slope`` modes against the plain
``final`` return (the vanilla GFlowNet's reward, the baseline). The final trainings are the top
designs of their runs, so they are a selected sample; the train-design curves are not.

Usage: ``python studies/rate_predictivity.py --curves 'runs/q/ant-flat/seed*' 'runs/q/flat-*/seed*'
[--budgets 10000 20000 40000] [--full-budget 100000]``. Measures no speed; reads finished runs only.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path
from typing import TYPE_CHECKING

from robonet.core.stats import spearman

if TYPE_CHECKING:   # the library's heavy modules (torch, MuJoCo) are imported where they are used
    from robonet.evaluation import EvaluationResult


def full_curves(patterns: list[str], full_budget: int) -> list[EvaluationResult]:
    """The finished trainings with ``full_budget`` timesteps under the directories the globs match."""
    from robonet.evaluation import DesignArchive, EvaluationResult

    found = []
    for pattern in patterns:
        for d in sorted(glob.glob(pattern)):
            d = Path(d)
            if (d / "result.json").is_file():
                r = EvaluationResult.from_dict(json.loads((d / "result.json").read_text()))
                found += [r] if r.ok and r.budget == full_budget else []
            elif (d / "archive.sqlite").is_file():
                with DesignArchive(d / "archive.sqlite") as archive:
                    found += [r for r in archive.results(status="ok") if r.budget == full_budget]
    return found


def prefix(full: EvaluationResult, budget: int) -> EvaluationResult:
    """The curve a candidate evaluation with ``budget`` timesteps would have recorded."""
    from robonet.evaluation import EvaluationResult

    n = sum(1 for t in full.timesteps if t <= budget)
    if n == 0:
        raise ValueError(f"budget {budget} ends before the curve's first point ({full.timesteps[0]:.0f})")
    return EvaluationResult(full.design_key, full.design_json, full.terrain, budget, full.seed,
                            timesteps=full.timesteps[:n], returns=full.returns[:n], distances=full.distances[:n],
                            episodes=full.episodes[:n], final_return=full.returns[n - 1],
                            final_distance=full.distances[n - 1], timesteps_spent=budget)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--curves", nargs="+", required=True, help="globs of train-design outputs and run directories")
    p.add_argument("--budgets", nargs="+", type=int, default=[10_000, 20_000, 40_000])
    p.add_argument("--full-budget", type=int, default=100_000)
    args = p.parse_args()
    from robonet.envs.design import RobotDesign
    from robonet.experiments.codesign import results_batch
    from robonet.rewards import RateReward

    curves = full_curves(args.curves, args.full_budget)
    if len(curves) < 3:
        raise SystemExit(f"need at least 3 finished {args.full_budget}-step trainings, found {len(curves)}")
    truth = [c.final_return for c in curves]
    scores = {"projected": RateReward("projected", full_budget=args.full_budget, window=0.5, anchor="fit"),
              "slope": RateReward("slope"), "final (baseline)": RateReward("final")}
    designs = [RobotDesign.from_json(c.design_json) for c in curves]
    print(f"{len(curves)} trainings of {args.full_budget:,} steps; Spearman rank correlation with their final return")
    print(f"{'budget':>8s} " + " ".join(f"{name:>17s}" for name in scores))
    for budget in args.budgets:
        batch = results_batch(designs, [prefix(c, budget) for c in curves], [budget] * len(curves))
        row = [spearman(m(batch.clone())["score"].tolist(), truth) for m in scores.values()]
        print(f"{budget:8,d} " + " ".join(f"{r:+17.2f}" for r in row))


if __name__ == "__main__":
    main()
