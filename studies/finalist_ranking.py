"""Did a run's candidate score rank its finalists as full training did? Read from finished records.

The final stage trains the top-k designs by candidate score for K timesteps each. This reads each
record's ``summary.json`` (a run directory or a study record: ``robonet compare`` reads the same
file) and prints, per run, the finalists' scores against their K-trained returns, whether the
top-scored finalist was the best after K, and Spearman's ρ of score against return over the
finalists. It then pools by the rate estimator the run scored with (``rewards``' ``rate`` mode:
``projected`` for RoboNet and random search, ``final`` for vanilla and the Transform2Act-style
baseline), so the comparison is of estimators on the designs each run chose, not of methods.

Run by hand (no training, reads files only)::

    .venv/bin/python studies/finalist_ranking.py studies/table1/records/*-{robonet,vanilla,t2a,random}/seed*

Three finalists a run give a within-run ρ of -1, -0.5, 0.5 or 1 only: one run says little; the
pooled counts are the measurement.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import yaml

from robonet.core.stats import spearman


def rate_mode(run: Path) -> str:
    """The ``rate`` reward's mode the run scored with (``config.yaml``), ``?`` when it has none."""
    config = yaml.safe_load((run / "config.yaml").read_text()) if (run / "config.yaml").exists() else {}
    for entry in (config or {}).get("rewards") or []:
        if isinstance(entry, dict) and entry.get("name") == "rate":
            return str(entry.get("mode", "projected"))
    return "?"


def finalists(run: Path) -> list[tuple[float, float]]:
    """(candidate score, K-trained return) of each finalist whose training finished."""
    summary = json.loads((run / "summary.json").read_text())
    return [(float(b["candidate_score"]), float(b["final_return"])) for b in summary.get("best", [])
            if math.isfinite(float(b["candidate_score"])) and math.isfinite(float(b["final_return"]))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="run directories or study records with summary.json")
    args = ap.parse_args()
    pooled: dict[str, list[tuple[bool, float]]] = defaultdict(list)
    print("| run | rate mode | finalists: score → return after K | top-scored is best | ρ |")
    print("|---|---|---|---|---|")
    for run in args.runs:
        if not (run / "summary.json").exists():
            continue
        rows = finalists(run)
        if len(rows) < 2:
            continue
        mode = rate_mode(run)
        top_is_best = max(rows)[1] == max(r for _, r in rows)
        rho = spearman([s for s, _ in rows], [r for _, r in rows])
        pooled[mode].append((top_is_best, rho))
        pairs = ", ".join(f"{s:.0f} → {r:.0f}" for s, r in sorted(rows, reverse=True))
        print(f"| {run} | {mode} | {pairs} | {'yes' if top_is_best else 'no'} | {rho:+.2f} |")
    print()
    print("| rate mode | runs | top-scored finalist is the best after K | mean within-run ρ |")
    print("|---|---|---|---|")
    for mode, results in sorted(pooled.items()):
        rhos = [rho for _, rho in results if math.isfinite(rho)]
        mean = f"{sum(rhos) / len(rhos):+.2f}" if rhos else "–"
        print(f"| {mode} | {len(results)} | {sum(t for t, _ in results)} of {len(results)} | {mean} |")


if __name__ == "__main__":
    main()
