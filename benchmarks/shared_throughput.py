"""Frames per second of the shared-policy evaluator against the from-scratch PPOEvaluator, in one process.

Both train the same designs for the same budget with the same PPO settings (a recipe's, after
profiles) on one torch thread; rounds alternate between the two so that the machine's drift hits
both alike. A frame is one env step of one copy; the time is the whole evaluation (env, networks,
updates). Prints per-round frames/s and the median ratio shared / scratch.

Usage: ``python benchmarks/shared_throughput.py [--recipe recipes/flat.yaml] [--profile quick]
[--budget 8192] [--rounds 3] [--clock wall|cpu] [--set evaluation.shared.hidden=32]``. ``--cprofile`` instead profiles
one round of the shared evaluator and prints where its time goes (``cProfile``, by cumulative time).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default="recipes/flat.yaml")
    p.add_argument("--profile", action="append", default=None)
    p.add_argument("--set", action="append", default=[], dest="overrides")
    p.add_argument("--budget", type=int, default=8192)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--cprofile", action="store_true", help="profile one shared round instead of timing rounds")
    p.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                   help="cpu: frames per CPU second of this process, steadier when other work shares the cores")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

import numpy as np  # noqa: E402
import torch  # noqa: E402

from robonet.core import config as cfg  # noqa: E402
from robonet.envs import ant_v5_design, random_design  # noqa: E402
from robonet.evaluation import PPOEvaluator  # noqa: E402
from robonet.evaluation.shared_policy import SharedPolicyEvaluator  # noqa: E402
from robonet.experiments.recipe import design_space  # noqa: E402


def frames_per_s(evaluator, designs, terrain: str, budget: int, clock=time.perf_counter) -> float:
    start, frames = clock(), 0
    for i, d in enumerate(designs):
        r = evaluator(d, terrain, budget, seed=i)
        if not r.ok:
            raise SystemExit(f"{type(evaluator).__name__} failed on a design: {r.error}")
        frames += r.timesteps_spent
    return frames / (clock() - start)


def main() -> None:
    args = parser().parse_args()
    torch.set_num_threads(1)
    config = cfg.resolve(args.recipe, args.profile or ["quick"], args.overrides)
    space = design_space(config.space)
    designs = [random_design(space, n, np.random.default_rng(n)) for n in (3, 5, 7)]
    if space.max_nodes >= ant_v5_design().num_nodes:
        designs.append(ant_v5_design())
    scratch = PPOEvaluator(config.evaluation.ppo)
    shared = SharedPolicyEvaluator(config.evaluation.shared, config.evaluation.ppo, space)
    if args.cprofile:
        shared(designs[0], config.terrain.name, 2048, seed=0)   # imports and first calls out of the profile
        profile = cProfile.Profile()
        profile.runcall(frames_per_s, shared, designs, config.terrain.name, args.budget)
        pstats.Stats(profile).sort_stats("cumulative").print_stats(60)
        return
    ratios, clock = [], time.process_time if args.clock == "cpu" else time.perf_counter
    for k in range(args.rounds):
        a = frames_per_s(scratch, designs, config.terrain.name, args.budget, clock)
        b = frames_per_s(shared, designs, config.terrain.name, args.budget, clock)
        ratios.append(b / a)
        unit = "frames/CPU-s" if args.clock == "cpu" else "frames/s"
        print(f"round {k + 1}: scratch {a:7.0f} {unit}, shared {b:7.0f} {unit}, ratio {b / a:.2f}", flush=True)
    print(f"shared / scratch, median over {args.rounds} rounds: {statistics.median(ratios):.2f} "
          f"({len(designs)} designs x {args.budget:,} timesteps each, one core)")


if __name__ == "__main__":
    main()
