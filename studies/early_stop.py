"""Could the finalists' K-trainings be stopped early? What each run's finalists looked like part-way.

With ``final.second_look: full`` every finalist is trained for K, and the one whose training
returns most is measured. Successive halving with continuation (Hyperband's brackets, ASHA)
would start more finalists and, at an early rung of B timesteps, stop all but the best 1/η of
them, which go on to K: for the same timesteps it could look at about twice as many finalists.
Whether that keeps the winner is a question about the K-trainings the runs already made: the
first B timesteps of a finalist's selection training are that training at the rung (the same
run, not another seed), so ranking the finalists by what their curves showed at B and keeping the
top 1/η says which finalists a rung at B would have let go on.

Per terrain, over every run with a full second look whose archive is at hand (its ``best``, each
with its selection training under run id ``seed<S>-final``), for each look at B it prints how
often the finalist with the best K-return was among those kept, the K-return of the best kept
against the best of all (mean over runs), and Spearman's ρ between the look and the K-return
(mean over runs). Looks: the return at B, and the forward distance at B (on the incline, where
a design stands still for a healthy bonus, the distance tells a late climber from a stander).

    python studies/early_stop.py runs/study2/*-*/seed* [--rungs 20000 50000] [--eta 3]

What it does not say: the K-return it compares with is one training (its noise is in the
"best of all" too), and a stopped training continued later need not follow its own curve
exactly (e.g. its episodes restart at the rung).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import statistics
from collections import defaultdict
from pathlib import Path


def at(curve_t, curve_y, upto: float) -> float:
    """The value of the last curve point within ``upto`` timesteps (nan if none)."""
    ys = [y for t, y in zip(curve_t, curve_y) if t <= upto]
    return ys[-1] if ys else math.nan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="co-design run directories (.../TERRAIN-METHOD/seedS; globs allowed)")
    parser.add_argument("--rungs", type=float, nargs="+", default=[20_000, 50_000], help="the rungs' timesteps, B")
    parser.add_argument("--eta", type=int, default=3, help="keep the best 1/eta of the finalists at a rung")
    args = parser.parse_args()
    if args.eta < 2 or any(not b > 0 for b in args.rungs):
        parser.error(f"--eta must be >= 2 and --rungs positive, got eta {args.eta} and rungs {args.rungs}")
    import torch  # the library: after --help
    from score_model_cv import spearman

    from robonet.envs.design import RobotDesign
    from robonet.evaluation import DesignArchive
    from robonet.experiments.scoring import design_seed

    per_terrain: dict[str, list[list]] = defaultdict(list)   # terrain -> per run, its finalists' selection trainings
    runs = sorted({Path(p) for pattern in args.runs for p in (glob.glob(pattern) or [pattern])})
    for run in runs:
        summary, archive_path = run / "summary.json", run / "archive.sqlite"
        if not (summary.is_file() and archive_path.is_file()):
            continue
        best = json.loads(summary.read_text()).get("best", [])
        if len(best) < args.eta + 1 or "second_look: full" not in (run / "config.yaml").read_text():
            continue
        with DesignArchive(archive_path) as archive:
            trainings = {(r.design_key, r.seed): r for r in archive.results(run_id=f"{run.name}-final") if r.ok}
        seed = int(run.name.removeprefix("seed"))
        selection = [trainings.get((e["key"], design_seed(seed, RobotDesign.from_dict(e["design"])))) for e in best]
        if all(r is not None for r in selection):
            per_terrain[run.parent.name.split("-")[0]].append(selection)
    for terrain, finalists_by_run in sorted(per_terrain.items()):
        n = statistics.mean(len(f) for f in finalists_by_run)
        print(f"{terrain}: {len(finalists_by_run)} runs, {n:.0f} finalists each; keep the best "
              f"{math.ceil(n / args.eta):.0f} at a rung (1/{args.eta})")
        looks = {}
        for b in args.rungs:
            looks[f"return at {b / 1000:g}k"] = lambda r, b=b: at(r.timesteps, r.returns, b)
            looks[f"forward distance at {b / 1000:g}k"] = lambda r, b=b: at(r.timesteps, r.distances, b)
        for name, look in looks.items():
            kept_best, shortfalls, rhos = 0, [], []
            for trainings in finalists_by_run:
                k = [r.final_return for r in trainings]
                seen = [look(r) for r in trainings]
                keep = sorted(range(len(trainings)), key=lambda i: -seen[i])[: math.ceil(len(trainings) / args.eta)]
                winner = max(range(len(k)), key=lambda i: k[i])
                kept_best += winner in keep
                shortfalls.append(max(k[i] for i in keep) - k[winner])
                rhos.append(spearman(torch.tensor(seen), torch.tensor(k)))
            print(f"  {name:28s} K-best kept in {kept_best} of {len(finalists_by_run)} runs; best kept − best "
                  f"{statistics.mean(shortfalls):+.1f} (mean); rho with the K-return {statistics.mean(rhos):+.2f}")


if __name__ == "__main__":
    main()
