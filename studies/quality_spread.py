"""Where a Table I row's spread comes from: the K-trainings of one design, or the designs the seeds found.

A row's design quality is the mean over search seeds of each run's best design's quality, itself the
mean of ``s`` K-trainings with other seeds. Its variance over seeds splits into two parts:

    Var(quality over seeds) = σ²_design + σ²_training / s

where σ_training is the spread of one K-training of a fixed design (from each design's ``s`` quality
trainings, pooled over the row's designs) and σ_design the spread of the designs themselves between
seeds. More quality trainings shrink only the second term; only more
seeds (or searches that agree) shrink the first. The report gives both, and the seeds a row would
need for a standard error of ``--target``:

    n = (σ²_design + σ²_training / s) / target²

It reads the records only (``summary.json`` of co-design runs; the Ant-v5 rows' ``quality.json``):

    python studies/quality_spread.py studies/table1/second-edition/*/seed* --target 20

What it does not say: σ_design from two to five seeds is itself a rough estimate. It comes out as
zero when the seeds' spread is below what the trainings alone would give, and above zero by chance
too: the Ant-v5 rows, one design trained 3 times for each of 5 row seeds, read σ_design 0 on flat
ground and about 32 on the incline (where its trainings climb in some seeds and not in others).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def quality_of(run: Path) -> dict | None:
    """The run's design quality entry (``returns``: its quality trainings), or None if it has none."""
    for name, key in (("summary.json", "design_quality"), ("quality.json", "quality")):
        path = run / name
        if path.is_file():
            q = json.loads(path.read_text()).get(key)
            if q and len(q.get("returns") or []) >= 2:
                return q
    return None


def spread(runs: list[Path], target: float) -> list[dict]:
    """One row per TERRAIN-METHOD: seeds, quality mean, σ over seeds, σ_training, σ_design, seeds needed."""
    by_row: dict[str, list[dict]] = defaultdict(list)
    for run in runs:
        q = quality_of(run)
        if q is not None:
            by_row[run.parent.name].append(q)
    out = []
    for row, qs in sorted(by_row.items()):
        s = statistics.mean(len(q["returns"]) for q in qs)
        var_training = statistics.mean(statistics.variance(q["returns"]) for q in qs)   # pooled over the row's designs
        means = [q["return_mean"] for q in qs]
        var_seeds = statistics.variance(means) if len(means) > 1 else float("nan")
        var_design = max(0.0, var_seeds - var_training / s) if len(means) > 1 else float("nan")
        out.append({"row": row, "seeds": len(means), "mean": statistics.mean(means), "sd_seeds": var_seeds ** 0.5,
                    "sd_training": var_training ** 0.5, "trainings": s, "sd_design": var_design ** 0.5,
                    "seeds_needed": (var_design + var_training / s) / target ** 2 if len(means) > 1 else float("nan")})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="record or run directories, TERRAIN-METHOD/seedS")
    parser.add_argument("--target", type=float, default=20.0, help="the standard error a row should reach")
    args = parser.parse_args(argv)
    if not args.target > 0:
        print(f"--target must be positive, got {args.target}", file=sys.stderr)
        return 2
    rows = spread(args.runs, args.target)
    if not rows:
        print("no run with two quality trainings or more among the directories given", file=sys.stderr)
        return 2
    print(f"{'row':22s} {'n':>2s} {'quality':>8s} {'σ seeds':>8s} {'σ training':>10s} {'s':>3s} {'σ design':>8s} "
          f"{'seeds for s.e. ' + format(args.target, 'g'):>20s}")
    for r in rows:
        print(f"{r['row']:22s} {r['seeds']:2d} {r['mean']:8.1f} {r['sd_seeds']:8.1f} {r['sd_training']:10.1f} "
              f"{r['trainings']:3.0f} {r['sd_design']:8.1f} {r['seeds_needed']:20.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
