"""What the active sampler's own work costs a co-design run: its share of each iteration's wall time.

The active sampler (``--profile active``) fits its score model, takes ``generator.active.steps``
generator steps on the acquisition and draws ``oversample`` × B candidates to rank, all in the
main process while the evaluation workers wait. Each iteration's row of ``metrics.csv`` holds
``model_fit_s``, ``generator_s`` and ``oversample_s`` (rows from before ``oversample_s`` was
logged leave it out), and ``wall_s`` (cumulative), whose difference is the iteration's wall time:
the baseline the overhead is a share of. This prints, per run and iteration, the split and the
share, then the range of the shares over every iteration given. The aim is ≤ 10 %.

    python benchmarks/active_overhead.py studies/table1/second-edition/*-active/seed*

Nothing here runs anything: the runs measured themselves. Their host and load (host.jsonl beside
each record) say what the seconds mean.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

PARTS = ("model_fit_s", "generator_s", "oversample_s")


def _number(row: dict, key: str) -> float:
    try:
        return float(row.get(key) or "nan")
    except ValueError:
        return math.nan


def iterations(run_dir: Path) -> list[dict[str, float]]:
    """Per iteration: its wall time, each part of the active sampler's work, their sum and share."""
    with (run_dir / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and "generator_s" not in rows[0]:
        raise ValueError(f"{run_dir}: metrics.csv has no generator_s column (not an active-sampler run)")
    out, previous = [], 0.0
    for row in rows:
        wall = _number(row, "wall_s")
        parts = {k: _number(row, k) for k in PARTS}
        overhead = sum(v for v in parts.values() if math.isfinite(v))
        out.append({"iteration": int(row["iteration"]), "wall_s": wall - previous, **parts,
                    "overhead_s": overhead, "share": overhead / (wall - previous)})
        previous = wall
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories or Table I records of --profile active")
    args = parser.parse_args(argv)
    shares = []
    for run in args.runs:
        try:
            rows = iterations(run)
        except (OSError, ValueError, KeyError) as err:
            print(f"active_overhead: {err}", file=sys.stderr)
            return 2
        print(f"{run}")
        print("  iteration   wall s   fit s   steps s   oversample s   share")
        for r in rows:
            over = "–" if not math.isfinite(r["oversample_s"]) else f"{r['oversample_s']:.2f}"
            print(f"  {r['iteration']:9d} {r['wall_s']:8.1f} {r['model_fit_s']:7.2f} {r['generator_s']:9.2f} "
                  f"{over:>14} {100 * r['share']:6.1f} %")
        shares += [r["share"] for r in rows]
    print(f"share of an iteration's wall time, over {len(shares)} iterations: {100 * min(shares):.1f}-"
          f"{100 * max(shares):.1f} % (mean {100 * sum(shares) / len(shares):.1f} %; the aim is <= 10 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
