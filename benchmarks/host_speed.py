"""How fast this host is: raw Ant-v5 ``mj_step`` control steps per second, on one core and on all.

Wall times measured on different hosts differ by up to 3x for the same code and seed, so a wall
time means little without the speed of the host it was measured on. The study script
(``table1_study.sh``) runs this before each run starts or resumes and keeps its lines beside the
run's record (``host.jsonl``); a wall time divided by the ratio of two hosts' numbers compares them
roughly (the raw physics is most, not all, of a co-design run's time).

Run by hand::

    .venv/bin/python benchmarks/host_speed.py [--seconds 2] [--out host.json]

Prints one JSON line: ``raw_ant_steps_per_s`` (the median of five rounds of the raw loop of
``env_throughput.py``, row (a)); ``raw_ant_steps_per_s_all_cpus``, the same loop run in one process
per CPU at once (the mean of their medians: what each of a run's evaluation workers gets when all
are busy, which on a virtual machine can be well below the one-core number); ``load_1min`` (the
load average before measuring: above ~0.5 the numbers are of a busy host), ``cpus``,
``cpu_model`` and the UTC time.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=2.0, help="about how long to measure")
    p.add_argument("--out", type=Path, default=None, help="also write the line to this file")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

from env_throughput import raw_rate  # noqa: E402

from robonet.envs.mjcf import compile_model  # noqa: E402
from robonet.envs.presets import ant_v5_design  # noqa: E402


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def median_rate(seconds: float) -> float:
    """Median of five rounds of the raw Ant-v5 loop, each about ``seconds`` long."""
    model = compile_model(ant_v5_design())
    steps = max(200, int(raw_rate(model, 500) * seconds / 5))   # a first round sizes the five
    return statistics.median(raw_rate(model, steps) for _ in range(5))


def main() -> None:
    args = parser().parse_args()
    load = os.getloadavg()[0]
    rate = median_rate(args.seconds)
    cpus = os.cpu_count() or 1
    with multiprocessing.get_context("spawn").Pool(cpus) as pool:
        all_cpus = statistics.mean(pool.map(median_rate, [args.seconds] * cpus))
    line = json.dumps({"raw_ant_steps_per_s": round(rate), "raw_ant_steps_per_s_all_cpus": round(all_cpus),
                       "load_1min": round(load, 2), "cpus": cpus, "cpu_model": cpu_model(),
                       "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    print(line)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(line + "\n")


if __name__ == "__main__":
    main()
