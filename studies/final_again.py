"""A finished co-design run's final stage again, with other final settings, on the same search.

The final stage is the only part of a run that its ``final`` settings change: the candidates, the
archive of their evaluations and the generator's checkpoint stay what they are. So a new final
stage (``final.second_look: full``, say) is measured on the very searches a study already made,
paired run by run, without searching again. For each RUN_DIR (``.../TERRAIN-METHOD/seedS``) this
makes OUT/TERRAIN-METHOD/seedS: a copy of the run (config.yaml with the ``--set`` overrides of
``final.*``, archive.sqlite, checkpoint.pt, metrics.csv, host.jsonl and the saved policies; no
summary.json), drops from the copy's archive the rows that only the old final stage used (its
second look's and fresh final batch's), and finishes it with ``robonet resume``. K-trainings of the
old final stage with the same design and seed are served from the archive with their policies, as
a resumed run's are; everything else is trained. ``--method NAME`` names the copies' method
(e.g. a run of ``--profile paper-algorithm1`` whose search is RoboNet's: ``--method robonet``).

    python studies/final_again.py runs/study2/*-{robonet,random,active}/seed* --out runs/final-full \\
        --set final.second_look=full --set final.finalists=10 --set final.top_k=1

What the copies' summaries say: the new final stage's choice, its design quality and every part's
timesteps as the run would have spent them (served trainings count, as they were spent once). Not
the run's wall time or the final stage's utilisation: served trainings take no time. A search that
``budget.total`` cut short stays cut (a cheaper final stage would have left it more room).
A copy that has its summary.json is left alone; a run that is not finished is refused.
"""

from __future__ import annotations

import argparse
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

COPIED = ("config.yaml", "checkpoint.pt", "metrics.csv", "host.jsonl")


def copy_run(run: Path, to: Path, overrides: list[str]) -> None:
    """``run`` into ``to`` with the overrides applied to its config, ready for ``robonet resume``."""
    import yaml

    from robonet.core import config as cfg

    to.mkdir(parents=True, exist_ok=True)
    for name in COPIED:
        if (run / name).is_file():
            shutil.copy2(run / name, to / name)
    if (run / "policies").is_dir():
        shutil.copytree(run / "policies", to / "policies", dirs_exist_ok=True)
    raw = yaml.safe_load((run / "config.yaml").read_text())
    (to / "config.yaml").write_text(yaml.safe_dump(cfg.apply_overrides(raw, overrides), sort_keys=False))
    with sqlite3.connect(run / "archive.sqlite") as source, sqlite3.connect(to / "archive.sqlite") as target:
        source.backup(target)   # whole, the write-ahead log included
    run_id = f"seed{raw['seed']}"
    with sqlite3.connect(to / "archive.sqlite") as archive:
        archive.execute("DELETE FROM evaluations WHERE run_id IN (?, ?)",
                        (f"{run_id}-second-look", f"{run_id}-final-batch"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="finished co-design run directories (.../TERRAIN-METHOD/seedS)")
    parser.add_argument("--out", type=Path, required=True, help="where the copies go (OUT/TERRAIN-METHOD/seedS)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="final.KEY=VALUE",
                        help="a final setting of the copies (repeatable); only final.* may change")
    parser.add_argument("--method", help="the copies' method name (default: the run's own)")
    args = parser.parse_args()
    bad = [o for o in args.overrides if not o.startswith("final.")]
    if bad:
        parser.error(f"--set {bad[0]!r}: only final.* settings change the final stage alone")
    for run in args.runs:
        if not (run / "summary.json").is_file() or not (run / "archive.sqlite").is_file():
            parser.error(f"{run} is not a finished co-design run (no summary.json or archive.sqlite)")
    for run in args.runs:
        terrain, _, method = run.parent.name.partition("-")
        to = args.out / f"{terrain}-{args.method or method}" / run.name
        if (to / "summary.json").is_file():
            print(f"{to}: finished, left alone")
            continue
        if not (to / "checkpoint.pt").is_file():
            copy_run(run, to, args.overrides)
        done = subprocess.run([sys.executable, "-m", "robonet", "resume", str(to)], capture_output=True, text=True)
        print(f"{run} -> {to}: {'done' if done.returncode == 0 else 'failed'}")
        if done.returncode != 0:
            print(done.stderr[-2000:], file=sys.stderr)


if __name__ == "__main__":
    main()
