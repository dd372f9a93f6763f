"""Significance tests between a study's methods: Welch's t-test per terrain, Fisher's exact test of climbers.

Reads the same run directories or records as ``robonet compare --by-terrain`` (a run's method is
its parent directory's name without the terrain, ``robonet.cli.method_table.read_study_run``) and
prints one Markdown table per test; reads files only, trains nothing, measures no speed.

    python studies/method_tests.py studies/table1/records/*/seed* --reference robonet --climb 3

Reading the output:

- Welch table, one row per terrain and pair (the reference against every other method, or every
  pair without ``--reference``): the difference of the mean best returns (first minus second),
  Welch's t, its Welch–Satterthwaite degrees of freedom and the two-sided p-value
  (``robonet.core.stats.welch``; scipy's ``ttest_ind(equal_var=False)`` gives the same). A method
  with one run has no p-value (a dash).
- With ``--climb M`` and ``--reference``, a second table per terrain: how many of each method's runs
  have a best design that went further than M metres (on the incline, a robot that climbs), and
  Fisher's exact one-sided p that the reference's share is above that of the other searches pooled
  (the methods named by ``--not-searches``, by default the hand-made ``ant``, are left out of the pool).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from robonet.core.stats import fisher_exact_greater, mean_se, welch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run directories or study records (TERRAIN-METHOD/seedS)")
    p.add_argument("--reference", help="test this method against each other one (default: every pair)")
    p.add_argument("--climb", type=float, default=None, metavar="M",
                   help="also count runs whose best design went further than M metres (needs --reference)")
    p.add_argument("--not-searches", nargs="*", default=["ant"], metavar="METHOD",
                   help="methods left out of the pooled searches of the climber test (default: ant)")
    args = p.parse_args()
    if args.climb is not None and args.reference is None:
        p.error("--climb needs --reference")

    from robonet.cli.method_table import read_study_run

    runs = [read_study_run(r) for r in {r.resolve(): r for r in args.runs}.values()]
    methods = list(dict.fromkeys(sorted(r.method for r in runs)))
    terrains = list(dict.fromkeys(r.terrain for r in runs))
    if args.reference is not None and args.reference not in methods:
        p.error(f"--reference {args.reference!r} is not a method of these runs; methods: {', '.join(methods)}")
    cell = {(m, t): [r for r in runs if r.method == m and r.terrain == t] for m in methods for t in terrains}
    if args.reference is not None:
        pairs = [(args.reference, m) for m in methods if m != args.reference]
    else:
        pairs = [(a, b) for i, a in enumerate(methods) for b in methods[i + 1:]]

    print("| terrain | comparison | n | Δ best return | Welch t | dof | p (two-sided) |")
    print("|---|---|---|---|---|---|---|")
    for t in terrains:
        for a, b in pairs:
            xa, xb = [r.best_return for r in cell[a, t]], [r.best_return for r in cell[b, t]]
            if not xa or not xb:
                continue
            stat, dof, pval = welch(xa, xb)
            delta = mean_se(xa)[0] - mean_se(xb)[0]
            figures = (f"{stat:+.2f} | {dof:.1f} | {pval:.3f}" if pval == pval else "– | – | –")
            print(f"| {t} | {a} − {b} | {len(xa)} vs {len(xb)} | {delta:+.1f} | {figures} |")

    if args.climb is not None:
        print(f"\n| terrain | method | runs beyond {args.climb:g} m | of |")
        print("|---|---|---|---|")
        tests = []
        for t in terrains:
            counts = {m: (sum(r.best_distance > args.climb for r in cell[m, t]), len(cell[m, t])) for m in methods
                      if cell[m, t]}
            for m, (k, n) in counts.items():
                print(f"| {t} | {m} | {k} | {n} |")
            if args.reference in counts:
                k1, n1 = counts[args.reference]
                others = [c for m, c in counts.items() if m != args.reference and m not in args.not_searches]
                k2, n2 = sum(k for k, _ in others), sum(n for _, n in others)
                if n2:
                    tests.append((t, k1, n1, k2, n2, fisher_exact_greater(k1, n1, k2, n2)))
        print(f"\n| terrain | {args.reference} | the other searches | Fisher's exact p (one-sided) |")
        print("|---|---|---|---|")
        for t, k1, n1, k2, n2, pval in tests:
            print(f"| {t} | {k1} of {n1} | {k2} of {n2} | {pval:.3f} |")


if __name__ == "__main__":
    main()
