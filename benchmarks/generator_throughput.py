"""Generator throughput on the toy space: trajectories sampled per second, and sampled + trained per second.

    .venv/bin/python benchmarks/generator_throughput.py [--batch-sizes 32 256] [--repeats 20] [--warmup 3] [--set key=value] [--json out.json]

One torch thread ("one core"). Each figure is the median over ``--repeats`` batches after warm-up,
in CPU time of this process (robust to other tenants on a shared machine) and in wall time.
The in-run baseline is the same sampler driven one graph at a time (batch size 1, B calls): the
ratio is what batching buys, measured under the same load. Anchors from the issue (not measured
here): torchgfn's graph-building example trains ~178 trajectories/s, recursionpharma/gflownet
reports ~130/s with 8 workers; the target is >= 1,800/s sampled and trained at B = 256.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--recipe", default="recipes/toy.yaml")
    p.add_argument("--warmup", type=int, default=3, help="training iterations before measuring (400: a trained policy)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="recipe override, e.g. --set generator.layers=2")
    p.add_argument("--json", help="also write the results here")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

import torch  # noqa: E402

from robonet.core import config as cfg  # noqa: E402
from robonet.experiments.toy import build  # noqa: E402
from robonet.gflownet.loss import valid_steps  # noqa: E402

TORCHGFN_TRAINED_PER_S = 178.0


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median (cpu seconds, wall seconds) of ``fn()`` over ``repeats`` calls."""
    cpu, wall = [], []
    for _ in range(repeats):
        c, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return statistics.median(cpu), statistics.median(wall)


def measure(config, B: int, repeats: int, warmup: int) -> dict[str, float]:
    run, _ = build(config)
    trainer = run.trainer
    trainer.batch_size = B
    run.iterations = warmup
    run.run()                                                # warm-up (and the log Z initialisation)

    def sample():
        trainer.sample(B)

    def sample_and_train():
        td, designs = trainer.sample(B)
        trainer.train_step(td, run.log_reward(designs))

    def one_at_a_time():
        for _ in range(B):
            trainer.sample(1)

    td, _ = trainer.sample(B)
    traj_len = float(valid_steps(td["next", "done"].squeeze(-1)).sum(-1).float().mean())
    s_cpu, s_wall = timed(sample, repeats)
    t_cpu, t_wall = timed(sample_and_train, repeats)
    b_cpu, _ = timed(one_at_a_time, max(3, repeats // 5))
    return {
        "batch_size": B, "warmup_iterations": warmup, "mean_actions_per_trajectory": traj_len,
        "sampled_per_s_cpu": B / s_cpu, "sampled_per_s_wall": B / s_wall,
        "trained_per_s_cpu": B / t_cpu, "trained_per_s_wall": B / t_wall,
        "unbatched_sampled_per_s_cpu": B / b_cpu,
        "batching_speedup": b_cpu / s_cpu,
        "trained_vs_torchgfn": B / t_cpu / TORCHGFN_TRAINED_PER_S,
    }


def main() -> None:
    args = parser().parse_args()
    torch.set_num_threads(1)
    config = cfg.resolve(args.recipe, overrides=["generator.progress=false", "generator.checkpoint_every=0", *args.overrides])
    results = []
    for B in args.batch_sizes:
        row = measure(config, B, args.repeats, args.warmup)
        results.append(row)
        print(f"B={B:4d} ({row['mean_actions_per_trajectory']:.1f} actions/trajectory)  "
              f"sampled {row['sampled_per_s_cpu']:7.0f}/s cpu ({row['sampled_per_s_wall']:7.0f}/s wall)  "
              f"sampled+trained {row['trained_per_s_cpu']:7.0f}/s cpu ({row['trained_per_s_wall']:7.0f}/s wall)  "
              f"one-at-a-time baseline {row['unbatched_sampled_per_s_cpu']:5.0f}/s -> batching x{row['batching_speedup']:.1f}"
              f"  trained vs torchgfn's 178/s: x{row['trained_vs_torchgfn']:.1f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"generator": vars(config.generator), "results": results}, f, indent=2)


if __name__ == "__main__":
    main()
