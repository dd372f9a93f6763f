"""How many of the designs two co-design runs evaluated are the same designs.

Two runs of one seed that differ only in how candidates are scored show whether the scores steer
the generator: if they do, the runs' proposals part ways after the first iteration (the untrained
generator's, the same for both). Prints, for the candidate rows of each run's archive (the final
stage's K-step trainings left out), the distinct designs of each and how many both evaluated, then
the overlap in blocks of ``--block`` rows (one iteration's batch, until cache hits, which an archive
does not store, make the blocks drift).

Usage: ``python studies/design_overlap.py RUN_A RUN_B [--block 16] [--blocks 5]``. Measures no speed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from robonet.core import config as cfg


def candidate_keys(run_dir: Path) -> list[str]:
    """The design keys of the run's candidate rows, in the order the run made them."""
    from robonet.evaluation import DesignArchive

    config = cfg.resolve(run_dir / "config.yaml")
    with DesignArchive(run_dir / "archive.sqlite") as archive:
        rows = archive.results(run_id=f"seed{config.seed}")
    return [r.design_key for r in rows if r.budget < config.final.budget]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs=2, type=Path, help="two run directories (config.yaml and archive.sqlite)")
    p.add_argument("--block", type=int, default=16, help="rows per block (one iteration's batch; default 16)")
    p.add_argument("--blocks", type=int, default=5, help="how many blocks to compare (default 5)")
    args = p.parse_args()
    a, b = (candidate_keys(r) for r in args.runs)
    both = set(a) & set(b)
    print(f"{args.runs[0]}: {len(a)} candidate rows, {len(set(a))} distinct designs")
    print(f"{args.runs[1]}: {len(b)} candidate rows, {len(set(b))} distinct designs")
    print(f"evaluated by both: {len(both)} designs")
    k = args.block
    blocks = [len(set(a[i:i + k]) & set(b[i:i + k])) for i in range(0, min(len(a), len(b), k * args.blocks), k)]
    print(f"the same designs in blocks of {k} rows: {', '.join(map(str, blocks))}")


if __name__ == "__main__":
    main()
