"""RoboNet's Algorithm 1: the GFlowNet generator trained on partially trained candidates.

One iteration, top to bottom (the loop itself is :meth:`GFlowNetTrainer.run`):

1. the generator samples a batch of designs (temperature from the β schedule, Eq. 6);
2. :class:`CandidateScorer` asks the budget rule for each design's timesteps (cost-aware
   sampling, Eq. 5), evaluates the batch in parallel through the :class:`EvaluationPool`
   (the :class:`DesignArchive` serves designs already trained and keeps every new result),
   turns the learning curves into a batch and runs the reward transforms (rate, Eq. 4; cost
   penalty; log-reward; optional β exponent) to get log R;
3. one Trajectory Balance step on the batch; the schedules step.

After the last iteration :meth:`CoDesign.finish` samples a final batch on-policy, trains the top-k
distinct designs with the full budget K and reports them with their policies.
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from robonet.envs.design import RobotDesign
from robonet.evaluation import DesignArchive, EvaluationPool, EvaluationResult
from robonet.gflownet import GFlowNetTrainer
from robonet.rewards import design_cost


def design_seed(base_seed: int, design: RobotDesign) -> int:
    """A seed per (run seed, design): the same design is trained the same way wherever it is evaluated."""
    digest = hashlib.sha1(f"{base_seed}:{design.key}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def results_batch(designs: Sequence[RobotDesign], results: Sequence[EvaluationResult],
                  budgets: Sequence[int]) -> TensorDict:
    """The reward transforms' input: one row per design, learning curves padded to a common length.

    Keys: ``curve_timesteps``/``curve_return``/``curve_mask`` ``[B, L]``, ``budget``, ``timesteps``
    (spent), ``num_nodes``, ``cost_codes`` (sum of cost codes), ``final_return``,
    ``final_distance`` (NaN where an evaluation failed) and ``ok``, all ``[B]``.
    """
    B = len(designs)
    L = max([len(r.timesteps) for r in results] + [1])
    steps = torch.zeros(B, L, dtype=torch.float64)
    returns = torch.zeros(B, L, dtype=torch.float64)
    mask = torch.zeros(B, L, dtype=torch.bool)
    for i, r in enumerate(results):
        n = len(r.timesteps)
        if n:
            steps[i, :n] = torch.tensor(r.timesteps, dtype=torch.float64)
            returns[i, :n] = torch.tensor(r.returns, dtype=torch.float64)
            mask[i, :n] = torch.isfinite(returns[i, :n])
    return TensorDict(
        curve_timesteps=steps,
        curve_return=returns,
        curve_mask=mask,
        budget=torch.tensor([float(b) for b in budgets], dtype=torch.float64),
        timesteps=torch.tensor([float(r.timesteps_spent) for r in results], dtype=torch.float64),
        num_nodes=torch.tensor([d.num_nodes for d in designs]),
        cost_codes=torch.tensor([design_cost(d) for d in designs], dtype=torch.float64),
        final_return=torch.tensor([r.final_return for r in results], dtype=torch.float64),
        final_distance=torch.tensor([r.final_distance for r in results], dtype=torch.float64),
        ok=torch.tensor([r.ok for r in results]),
        batch_size=[B],
    )


class CandidateScorer:
    """The generator's reward: budget rule → parallel evaluation → reward transforms → log R [B].

    A callable ``designs -> log_reward`` for :class:`GFlowNetTrainer`. It keeps the last batch's
    results and reward batch, which :meth:`metrics` turns into the per-iteration log.
    """

    def __init__(self, pool: EvaluationPool, budget_rule: Callable[[RobotDesign], int], reward: Callable,
                 terrain: str, seed: int = 0, archive: DesignArchive | None = None):
        self.pool, self.budget_rule, self.reward, self.terrain, self.seed = pool, budget_rule, reward, terrain, seed
        self.archive = archive if archive is not None else pool.archive
        self.last_results: list[EvaluationResult] = []
        self.last_batch: TensorDict | None = None
        self.best_return = -math.inf

    def evaluate(self, designs: Sequence[RobotDesign], budgets: Sequence[int] | None = None
                 ) -> tuple[list[EvaluationResult], TensorDict]:
        budgets = [int(self.budget_rule(d)) for d in designs] if budgets is None else list(budgets)
        seeds = [design_seed(self.seed, d) for d in designs]
        results = self.pool.evaluate(designs, budgets, terrain=self.terrain, seed=seeds)
        batch = self.reward(results_batch(designs, results, budgets))
        return results, batch

    def __call__(self, designs: list[RobotDesign]) -> torch.Tensor:
        self.last_results, self.last_batch = self.evaluate(designs)
        return self.last_batch["log_reward"].float()

    def metrics(self, designs: list[RobotDesign], log_reward: torch.Tensor) -> dict[str, float]:
        """Per-iteration figures: scores, returns, distances, distinct designs, timesteps spent."""
        score = self.last_batch["score"].tolist()
        ok = [r for r in self.last_results if r.ok and math.isfinite(r.final_return)]
        returns = [r.final_return for r in ok]
        if returns:
            self.best_return = max(self.best_return, max(returns))
        stats = self.pool.last_stats
        spent = self.archive.timesteps_spent(self.archive.run_id) if self.archive is not None else math.nan
        return {
            "score_mean": statistics.fmean(score), "score_median": statistics.median(score), "score_max": max(score),
            "log_reward_mean": float(log_reward.mean()),
            "return_mean": statistics.fmean(returns) if returns else math.nan,
            "return_max": max(returns) if returns else math.nan,
            "distance_max": max((r.final_distance for r in ok), default=math.nan),
            "best_return_so_far": self.best_return,
            "distinct_designs": len({d.key for d in designs}),
            "mean_nodes": statistics.fmean(d.num_nodes for d in designs),
            "evaluated": stats.evaluated, "cache_hits": stats.cache_hits, "failed": stats.failed,
            "timesteps_spent": spent,
        }


@dataclass
class FinalDesign:
    """A top design after full training, with where its policy weights were saved."""

    design: RobotDesign
    candidate_score: float
    result: EvaluationResult
    policy_path: str | None = None

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {
            "key": self.design.key, "num_nodes": self.design.num_nodes, "candidate_score": self.candidate_score,
            "final_return": r.final_return, "final_distance": r.final_distance, "budget": r.budget,
            "status": r.status, "error": r.error, "policy": self.policy_path, "design": json.loads(r.design_json),
        }


class CoDesign:
    """Algorithm 1 over a trainer, a scorer and a final-training pool; see the module docstring."""

    def __init__(self, trainer: GFlowNetTrainer, scorer: CandidateScorer, *, iterations: int, run_dir: str | Path,
                 final_pool: EvaluationPool | None = None, final_budget: int = 0, top_k: int = 3,
                 final_batch_size: int | None = None):
        self.trainer, self.scorer, self.iterations = trainer, scorer, iterations
        self.run_dir = Path(run_dir)
        self.final_pool, self.final_budget, self.top_k = final_pool, final_budget, top_k
        self.final_batch_size = final_batch_size or trainer.batch_size
        trainer.batch_metrics = scorer.metrics

    def run(self, resume: bool = False) -> dict[str, Any]:
        if resume and (self.run_dir / "checkpoint.pt").is_file():
            self.trainer.load_checkpoint(self.run_dir / "checkpoint.pt")
        self.trainer.run(self.iterations)
        return self.finish()

    def finish(self) -> dict[str, Any]:
        """Final batch on-policy, top-k distinct by candidate score, full training with budget K."""
        start = time.perf_counter()
        _, designs = self.trainer.sample(self.final_batch_size, temperature=1.0, epsilon=0.0)
        results, batch = self.scorer.evaluate(designs)
        scores = batch["score"].tolist()
        ranked: dict[str, tuple[float, RobotDesign, EvaluationResult]] = {}
        for d, s, r in zip(designs, scores, results):
            if r.ok and (d.key not in ranked or s > ranked[d.key][0]):
                ranked[d.key] = (s, d, r)
        top = sorted(ranked.values(), key=lambda x: -x[0])[: self.top_k]
        if top and self.final_pool is not None and self.final_budget > 0:
            chosen = [d for _, d, _ in top]
            trained = self.final_pool.evaluate(chosen, self.final_budget, terrain=self.scorer.terrain,
                                               seed=[design_seed(self.scorer.seed, d) for d in chosen])
            finals = [FinalDesign(d, s, r, self._policy_path(r)) for (s, d, _), r in zip(top, trained)]
        else:  # no final training asked for: report the candidates as they were scored
            finals = [FinalDesign(d, s, r) for s, d, r in top]
        finals.sort(key=lambda f: -f.result.final_return if math.isfinite(f.result.final_return) else math.inf)
        archive = self.scorer.archive
        final_archive = self.final_pool.archive if self.final_pool is not None else None
        candidate_steps = archive.timesteps_spent(archive.run_id) if archive is not None else 0
        final_steps = (final_archive.timesteps_spent(final_archive.run_id) if final_archive is not None
                       else sum(f.result.timesteps_spent for f in finals if not f.result.cached))
        summary = {
            "iterations": self.trainer.iteration,
            "best": [f.to_dict() for f in finals],
            "final_batch_distinct": len({d.key for d in designs}),
            "final_batch_score_median": statistics.median(scores) if scores else math.nan,
            "candidate_timesteps": candidate_steps,
            "final_training_timesteps": final_steps,
            "total_timesteps": candidate_steps + final_steps,
            "generator_wall_s": self.trainer.wall_s,
            "final_wall_s": time.perf_counter() - start,
            # wall time of the iterations (checkpointed, so it spans resumes) plus the final stage
            "wall_s": self.trainer.wall_s + time.perf_counter() - start,
        }
        return summary

    def _policy_path(self, result: EvaluationResult) -> str | None:
        """The saved weights of a finally trained design (the evaluator writes them in its worker)."""
        where = getattr(self.final_pool.evaluator, "policy_path", None) if self.final_pool is not None else None
        path = where(result) if where is not None else None
        if path is None or not Path(path).is_file():
            return None
        try:
            return str(Path(path).resolve().relative_to(self.run_dir.resolve()))
        except ValueError:
            return str(path)
