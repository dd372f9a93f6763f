"""How well does each fidelity of a second look rank a run's finalists by their design quality?

A final stage's second look ranks the finalists with a fidelity between the candidate score (one
training of at most 20k timesteps) and design quality (the mean return of independent K = 100k
trainings). Which fidelity ranks them best is measured here from K-trainings the runs already
made: PPO's updates do not depend on the budget, so the first B timesteps of a K-training's
learning curve are a B-step training with the same seed, and a design trained for K several times
(a measured finalist: its selection and quality trainings, or a sample-efficiency point's design)
gives per training the score a B-step look would have given and, from its other trainings, a
quality that look did not see (leave-one-out). Per terrain, over every design with at least three
K-trainings in the runs' archives (run id ``seed<S>-final``), this prints Spearman's ρ between the
look and that quality for: the recipes' projected score (``rate``, ``mode: projected``, ``window:
0.5``, ``anchor: fit``, to K) from the first 20k, 30k and 50k timesteps; the return reached after
the first 20k and 50k and its mean over their last half (``mode: final`` and ``window_mean``, no
projection); the forward distance reached after the first 20k and 50k (which tells a climber from a stander, where a return made
mostly of the healthy bonus hardly does); the mean of two 20k scores of different seeds
(``second_look: seed``); and the return of one whole K-training (``second_look: full``). Trainings of one design share its quality, so the pairs are not
independent: read ρ as a ranking's strength, not with a p-value.

    python studies/look_fidelity.py runs/study2/*-*/seed* [--full-budget 100000]
"""

from __future__ import annotations

import argparse
import glob
import itertools
import statistics
from collections import defaultdict
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="co-design run directories (.../TERRAIN-METHOD/seedS; globs allowed)")
    parser.add_argument("--full-budget", type=float, default=100_000, help="K, the projection's horizon")
    args = parser.parse_args()
    import torch  # the library: after --help
    from early_stop import at
    from score_model_cv import spearman
    from tensordict import TensorDict

    from robonet.evaluation import DesignArchive
    from robonet.rewards.rate import RateReward

    projected = RateReward("projected", full_budget=args.full_budget, window=0.5, anchor="fit")
    final, window_mean = RateReward("final"), RateReward("window_mean", window=0.5)

    def look(result, upto: float, estimator=projected) -> float:
        points = [(t, r) for t, r in zip(result.timesteps, result.returns) if t <= upto]
        td = TensorDict({"curve_timesteps": torch.tensor([[t for t, _ in points]], dtype=torch.float64),
                         "curve_return": torch.tensor([[r for _, r in points]], dtype=torch.float64),
                         "curve_mask": torch.ones(1, len(points), dtype=torch.bool)}, [1])
        return estimator(td)["score"].item()

    designs: dict[str, list[list]] = defaultdict(list)   # terrain -> per design, its K-trainings
    runs = sorted({Path(p) for pattern in args.runs for p in (glob.glob(pattern) or [pattern])})
    for run in runs:
        if not (run / "archive.sqlite").is_file():
            continue
        with DesignArchive(run / "archive.sqlite") as archive:
            trainings = archive.results(run_id=f"{run.name}-final")
        by_design = defaultdict(list)
        for r in trainings:
            if r.ok:
                by_design[r.design_key].append(r)
        designs[run.parent.name.split("-")[0]] += [rs for rs in by_design.values() if len(rs) >= 3]
    for terrain, groups in sorted(designs.items()):
        print(f"{terrain}: {len(groups)} designs with 3 or more K-trainings, {sum(map(len, groups))} trainings")
        rows = {f"projected score from the first {b // 1000}k": (lambda rs, i, b=b: look(rs[i], b)) for b in
                (20_000, 30_000, 50_000)}
        for b in (20_000, 50_000):   # the curve's level without the projection's slope
            rows[f"return after the first {b // 1000}k (mode: final)"] = lambda rs, i, b=b: look(rs[i], b, final)
            rows[f"mean return over the last half of the first {b // 1000}k (mode: window_mean)"] = (
                lambda rs, i, b=b: look(rs[i], b, window_mean))
        for b in (20_000, 50_000):   # how far it went: climbing, which the return's healthy bonus blurs
            rows[f"forward distance after the first {b // 1000}k"] = lambda rs, i, b=b: at(rs[i].timesteps, rs[i].distances, b)
        rows["one whole K-training's return (second_look: full)"] = lambda rs, i: rs[i].final_return
        for name, estimate in rows.items():
            xs, ys = zip(*[(estimate(rs, i), statistics.fmean(o.final_return for j, o in enumerate(rs) if j != i))
                           for rs in groups for i in range(len(rs))])
            print(f"  {name}: rho {spearman(torch.tensor(xs), torch.tensor(ys)):+.2f} ({len(xs)} looks)")
        pairs = [((look(rs[i], 20_000) + look(rs[j], 20_000)) / 2,
                  statistics.fmean(o.final_return for m, o in enumerate(rs) if m not in (i, j)))
                 for rs in groups for i, j in itertools.combinations(range(len(rs)), 2)]
        xs, ys = zip(*pairs)
        print(f"  mean of two 20k scores of two seeds (second_look: seed): rho "
              f"{spearman(torch.tensor(xs), torch.tensor(ys)):+.2f} ({len(xs)} looks)")


if __name__ == "__main__":
    main()
