"""Where would the hand-made Ant-v5 design rank among a co-design run's candidates?

A run can only find a design its candidate score prefers. This trains the Ant-v5 design (Gymnasium's
morphology, ``robonet train-design --design ant-v5``) the way the run trained each candidate: the
run's PPO settings, the run's candidate budget (its budget rule's cap: Ant-v5 is not in the run's
design space), one training per seed. It scores each training with the run's own reward stack
(``config.yaml``'s rewards, the cost penalty normalised by its budget rule, Ant-v5's cost being its
own), and prints that score's percentile among the scores of every distinct candidate the run
scored (as ``studies/score_model_cv.py`` computes them). A design whose K-step quality is above the
run's best but whose candidate score is mid-pack tells that the candidate score, not the search,
is what keeps the run from it.

Usage::

    python studies/reference_rank.py --runs runs/study2/incline-robonet/seed0 runs/study2/incline-random/seed0 \
        --seeds 0 1 2

Each run directory needs ``config.yaml`` and ``archive.sqlite``; runs of one terrain share the
trainings (they are made once per terrain and budget). One core, about 10 s a training at 20k steps.
"""

from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", type=Path, required=True, help="co-design run directories")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="Ant-v5's training seeds")
    args = parser.parse_args()
    from score_model_cv import reward_stack, scored_designs  # torch and the library: after --help

    from robonet.core import config as cfg
    from robonet.envs.presets import ant_v5_design
    from robonet.evaluation import PPOEvaluator
    from robonet.experiments.scoring import results_batch

    design = ant_v5_design()
    trained: dict[tuple[str, int, int], object] = {}
    for run in args.runs:
        config = cfg.resolve(run / "config.yaml")
        reward, _ = reward_stack(config)
        budget = int(config.budget.cap)
        _, candidates = scored_designs(run)
        scores = sorted(candidates.tolist())
        evaluator = PPOEvaluator(config.evaluation.ppo)
        line = []
        for seed in args.seeds:
            key = (config.terrain.key, budget, seed)
            if key not in trained:
                trained[key] = evaluator(design, config.terrain.key, budget, seed)
            result = trained[key]
            score = float(reward(results_batch([design], [result], [budget]))["score"][0])
            below = sum(s < score for s in scores) / len(scores)
            line.append(f"seed {seed}: score {score:.0f} (return {result.final_return:.1f}, "
                        f"distance {result.final_distance:.2f} m), percentile {100 * below:.0f}")
        print(f"{run} ({config.terrain.key}, {len(scores)} designs, budget {budget:,}; candidates' median "
              f"{statistics.median(scores):.0f}, 90th percentile {scores[math.floor(0.9 * (len(scores) - 1))]:.0f}, "
              f"best {scores[-1]:.0f})")
        for text in line:
            print(f"  Ant-v5 {text}")


if __name__ == "__main__":
    main()
