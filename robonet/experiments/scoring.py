"""Steps 2–4 of Algorithm 1 (budget → evaluate → score) and the record of every candidate scored.

:class:`CandidateScorer` owns the evaluation pool: the loop asks it to score designs, to change the
evaluator (a shared policy's new weights) and to report progress, and never reaches into the pool.
:class:`SearchRecord` is the run's one record of what the search found: every distinct design it
scored, with its best score, return and distance and the iteration that found it. The best so far,
the finalists and the sample-efficiency points are all read from it.
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from robonet.envs.design import DesignSpace, RobotDesign
from robonet.evaluation import EvaluationPool, EvaluationResult
from robonet.evaluation.pool import BatchProgress, PoolStats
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


def trial_designs(space: DesignSpace, count: int = 3) -> list[RobotDesign]:
    """``count`` designs of ``space`` for a dry run: the initial design, then ones grown from it
    by a link at a time (as far as the space allows), so their sizes and costs differ."""
    designs, d = [], space.initial_design()
    rng = np.random.default_rng(0)
    for _ in range(count):
        designs.append(d)
        free = [(p, s) for p in d.paths for s in d.free_slots(p)]
        if free and d.num_nodes < space.max_nodes:
            p, s = free[int(rng.integers(len(free)))]
            d = d.attach_indices(p, s, [int(rng.integers(k)) for k in space.num_options])
    return designs


def trial_batch(designs: Sequence[RobotDesign], budgets: Sequence[int]) -> TensorDict:
    """A :func:`results_batch` made up without training, for the reward chain's dry run
    (:func:`robonet.rewards.pipeline.dry_run`): it has every key and shape of a real batch, so a
    component's mistake shows before the first (expensive) batch has trained rather than after it.

    Every design but the last trained, with a learning curve rising over its budget; the last
    failed as an evaluation can (no curve, NaN final figures, ``ok`` False), because a component
    must give that row a number too.
    """
    results = []
    for i, (d, b) in enumerate(zip(designs, budgets, strict=True)):
        result = EvaluationResult(d.key, d.to_json(), "trial", int(b), 0)
        if i < len(designs) - 1:
            steps = [b * (j + 1) / 4 for j in range(4)]
            returns = [10.0 * (i + 1) * (j + 1) for j in range(4)]
            distances = [r / 100 for r in returns]
            result = EvaluationResult(d.key, d.to_json(), "trial", int(b), 0, timesteps=steps, returns=returns,
                                      distances=distances, episodes=[1] * 4, final_return=returns[-1],
                                      final_distance=distances[-1], timesteps_spent=int(b))
        else:
            result = result.failed("a failed evaluation (trial row)")
        results.append(result)
    return results_batch(designs, results, budgets)


@dataclass
class ScoredBatch:
    """One batch of candidates after evaluation and scoring: what the generator learns from and what is logged."""

    designs: list[RobotDesign]
    results: list[EvaluationResult]
    batch: TensorDict              # results_batch(...) after the reward transforms: score, log_reward, ...
    stats: PoolStats               # what the pool did for this batch (evaluated, cache hits, failures)

    @property
    def log_reward(self) -> torch.Tensor:
        return self.batch["log_reward"].float()

    @property
    def scores(self) -> list[float]:
        return self.batch["score"].tolist()

    def returns(self) -> list[float]:
        """Final returns of the candidates that trained (failed ones have none)."""
        return [r.final_return for r in self.results if r.ok and math.isfinite(r.final_return)]

    def metrics(self) -> dict[str, float]:
        """The batch's figures: scores, returns, distances, distinct designs, pool counts."""
        score, returns = self.scores, self.returns()
        ok = [r for r in self.results if r.ok and math.isfinite(r.final_return)]
        return {
            "score_mean": statistics.fmean(score), "score_median": statistics.median(score), "score_max": max(score),
            "log_reward_mean": float(self.log_reward.mean()),
            "return_mean": statistics.fmean(returns) if returns else math.nan,
            "return_max": max(returns) if returns else math.nan,
            "distance_max": max((r.final_distance for r in ok), default=math.nan),
            "distinct_designs": len({d.key for d in self.designs}),
            "mean_nodes": statistics.fmean(d.num_nodes for d in self.designs),
            "evaluated": self.stats.evaluated, "cache_hits": self.stats.cache_hits, "failed": self.stats.failed,
        }


class CandidateScorer:
    """Steps 2–4 of Algorithm 1: budget rule → parallel evaluation → reward transforms → log R.

    Args:
        pool: evaluates the designs (and serves archived ones); the scorer owns it.
        budget_rule: ``design -> timesteps`` for a candidate.
        reward: the reward transforms (a TorchRL ``Compose``) over :func:`results_batch`; it must
            write ``score`` and ``log_reward``.
        terrain: the terrain every candidate is trained on.
        seed: the run's seed; each design's training seed is :func:`design_seed` of it.
        on_progress: called with the pool's :class:`~robonet.evaluation.pool.BatchProgress` as
            each evaluation of a scoring call finishes (a progress bar, say); settable later.
    """

    def __init__(self, pool: EvaluationPool, budget_rule: Callable[[RobotDesign], int], reward: Callable,
                 terrain: str, seed: int = 0, on_progress: Callable[[BatchProgress], Any] | None = None):
        self.pool, self.budget_rule, self.reward, self.terrain, self.seed = pool, budget_rule, reward, terrain, seed
        self.on_progress = on_progress

    def __call__(self, designs: Sequence[RobotDesign], budgets: Sequence[int] | None = None,
                 seed: int | None = None) -> ScoredBatch:
        """Score ``designs`` (each at its budget rule's timesteps unless ``budgets`` are given), trained
        with the seeds :func:`design_seed` of ``seed`` (default: the run's; another seed is trained
        anew, never served from an archived evaluation of the run's seed)."""
        designs = list(designs)
        budgets = [int(self.budget_rule(d)) for d in designs] if budgets is None else list(budgets)
        base = self.seed if seed is None else seed
        seeds = [design_seed(base, d) for d in designs]
        results = self.pool.evaluate(designs, budgets, terrain=self.terrain, seed=seeds, on_progress=self.on_progress,
                                     seed_in_key=True if seed is not None and seed != self.seed else None)
        batch = self.reward(results_batch(designs, results, budgets))
        return ScoredBatch(designs, results, batch, self.pool.last_stats)

    @property
    def workers(self) -> int:
        return self.pool.num_workers or 1

    def set_evaluator(self, evaluator: Any) -> None:
        """Evaluate from now on with ``evaluator`` (a shared policy's new version: the workers get it with their next job)."""
        self.pool.set_evaluator(evaluator)


class SearchRecord:
    """Every distinct design the search scored: its best score, with that evaluation's return, distance,
    budget and the iteration that found it (failed evaluations are left out). Checkpointed with the run.

    The one "best" of a run: the best score and return so far, the top designs, and the finalists
    of the final stage all come from here.
    """

    def __init__(self) -> None:
        self.entries: dict[str, dict[str, Any]] = {}
        self.best_return = -math.inf     # the best candidate return seen (any evaluation that trained)

    def add(self, scored: ScoredBatch, iteration: int) -> None:
        self.best_return = max([self.best_return, *scored.returns()])
        for d, score, r in zip(scored.designs, scored.scores, scored.results):
            if not (r.ok and math.isfinite(score)):
                continue
            known = self.entries.get(d.key)
            if known is not None and known["score"] >= score:
                continue
            self.entries[d.key] = {"key": d.key, "num_nodes": d.num_nodes, "score": score, "return": r.final_return,
                                   "distance": r.final_distance, "budget": r.budget,
                                   "iteration": known["iteration"] if known else iteration,
                                   "design": json.loads(r.design_json)}

    def top(self, k: int, until_iteration: int | None = None) -> list[dict[str, Any]]:
        """The ``k`` best-scored designs (found by ``until_iteration``, if given), best first."""
        found = [e for e in self.entries.values() if until_iteration is None or e["iteration"] <= until_iteration]
        return sorted(found, key=lambda e: -e["score"])[:k]

    @property
    def best_score(self) -> float:
        return max((e["score"] for e in self.entries.values()), default=-math.inf)

    def __len__(self) -> int:
        return len(self.entries)

    def state_dict(self) -> dict[str, Any]:
        return {"entries": list(self.entries.values()), "best_return": self.best_return}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.entries = {e["key"]: e for e in state["entries"]}
        self.best_return = state["best_return"]
