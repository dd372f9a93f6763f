"""RoboNet's Algorithm 1: the GFlowNet generator trained on partially trained candidates.

:meth:`CoDesign.step` is one iteration, top to bottom:

1. **sample** a batch of designs from the generator (temperature from the β schedule, Eq. 6);
2. **budget**: the budget rule gives each design its timesteps (cost-aware sampling, Eq. 5);
3. **evaluate** the batch in parallel through the :class:`EvaluationPool` (the
   :class:`DesignArchive` serves designs already trained and keeps every new result);
4. **score**: the learning curves become a batch and the reward transforms (rate, Eq. 4; cost
   penalty; log-reward; optional β exponent) turn it into log R;
5. **propagate** (with a shared policy): the shared weights learn from the candidates' fine-tunes
   (:class:`~robonet.evaluation.shared_policy.SharedPolicy`), and the pool gets the new version;
6. **learn**: one Trajectory Balance step on the batch (PPO steps on the scores for the
   Transform2Act-style baseline, :mod:`robonet.gflownet.design_ppo`);
7. **schedules** step; 8. **log** the iteration's figures (the loop writes them and a checkpoint).

Steps 2–4 are :class:`CandidateScorer`, which returns log R and the batch's figures together.
After the last iteration :meth:`CoDesign.finish` samples a final batch on-policy, trains the top-k
distinct designs with the full budget K and reports them with their policies.
"""

from __future__ import annotations

import hashlib
import json
import math
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from robonet.envs.design import RobotDesign
from robonet.evaluation import DesignArchive, EvaluationPool, EvaluationResult
from robonet.evaluation.pool import PoolStats
from robonet.evaluation.shared_policy import SharedPolicy
from robonet.gflownet import GFlowNetTrainer
from robonet.gflownet.design_ppo import DesignPPOTrainer
from robonet.gflownet.run import GFlowNetRun
from robonet.rewards import design_cost
from robonet.rundir.progress import RunProgress
from robonet.rundir.progress import duration as _eta


def design_seed(base_seed: int, design: RobotDesign) -> int:
    """A seed per (run seed, design): the same design is trained the same way wherever it is evaluated."""
    digest = hashlib.sha1(f"{base_seed}:{design.key}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def top_distinct(entries: Iterable[tuple[str, float, Any]], k: int) -> list[tuple[str, float, Any]]:
    """The ``k`` highest-scored ``(key, score, item)`` entries, one per key (its first best score)."""
    best: dict[str, tuple[str, float, Any]] = {}
    for key, score, item in entries:
        if key not in best or score > best[key][1]:
            best[key] = (key, score, item)
    return sorted(best.values(), key=lambda e: -e[1])[:k]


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
        pool: evaluates the designs (and serves archived ones).
        budget_rule: ``design -> timesteps`` for a candidate.
        reward: the reward transforms (a TorchRL ``Compose``) over :func:`results_batch`; it must
            write ``score`` and ``log_reward``.
        terrain: the terrain every candidate is trained on.
        seed: the run's seed; each design's training seed is :func:`design_seed` of it.
    """

    def __init__(self, pool: EvaluationPool, budget_rule: Callable[[RobotDesign], int], reward: Callable,
                 terrain: str, seed: int = 0):
        self.pool, self.budget_rule, self.reward, self.terrain, self.seed = pool, budget_rule, reward, terrain, seed

    def __call__(self, designs: Sequence[RobotDesign], budgets: Sequence[int] | None = None) -> ScoredBatch:
        designs = list(designs)
        budgets = [int(self.budget_rule(d)) for d in designs] if budgets is None else list(budgets)
        seeds = [design_seed(self.seed, d) for d in designs]
        results = self.pool.evaluate(designs, budgets, terrain=self.terrain, seed=seeds)
        batch = self.reward(results_batch(designs, results, budgets))
        return ScoredBatch(designs, results, batch, self.pool.last_stats)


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


class CoDesign(GFlowNetRun):
    """Algorithm 1: the generator trained on scored candidates, then the final stage.

    Args:
        trainer: the generator's learner (policy, optimiser, sampler): Trajectory Balance, or PPO on
            the scores for the Transform2Act-style baseline.
        scorer: budget rule, evaluation pool and reward transforms.
        iterations: generator iterations in all (a resumed run continues to this count).
        schedules: the β schedules to step once per iteration (those of the temperature and of
            the reward transforms); checkpointed.
        run_dir: the run directory (metrics.csv, checkpoint.pt, archive, policies).
        archive: the candidates' archive, whose committed rows are the timesteps spent.
        final_pool: trains the top-k designs with the full budget and saves their policies.
        final_budget: K, the full training budget (0: no final training).
        top_k: how many distinct designs the final stage trains.
        final_batch_size: the final on-policy batch (default: the trainer's batch size).
        final_candidates: where the top-k come from: ``batch``, the final on-policy batch
            (Algorithm 1), or ``search``, every candidate the run scored with the final batch
            (its ``best_seen`` too: nothing the search evaluated is passed over). ``search`` reads
            the candidates' results from ``archive`` when there is no final training.
        uniform: sample uniformly and never learn (the random-search baseline).
        shared: the policy every candidate fine-tunes (``None``: candidates train from scratch);
            the scorer's pool must be evaluating with ``shared.evaluator()``.
        final_shared_pool: with ``shared``, the final stage also fine-tunes the last shared weights
            on the top designs for K, reported beside the from-scratch trainings.
        **kwargs: :class:`GFlowNetRun`'s logging arguments (``logger``, ``progress``, ``checkpoint_every``).
    """

    def __init__(self, trainer: GFlowNetTrainer | DesignPPOTrainer, scorer: CandidateScorer, *, iterations: int,
                 schedules: Sequence[Any] = (), run_dir: str | Path, archive: DesignArchive | None = None,
                 final_pool: EvaluationPool | None = None, final_budget: int = 0, top_k: int = 3,
                 final_batch_size: int | None = None, final_candidates: str = "batch", uniform: bool = False,
                 shared: SharedPolicy | None = None, final_shared_pool: EvaluationPool | None = None, **kwargs: Any):
        kwargs.setdefault("desc", "random search" if uniform else
                          "transform2act" if getattr(trainer, "learns_from", "") == "score" else "gflownet")
        super().__init__(trainer, iterations=iterations, schedules=schedules, run_dir=run_dir, **kwargs)
        self.scorer, self.archive, self.uniform = scorer, archive, uniform
        self.final_pool, self.final_budget, self.top_k = final_pool, final_budget, top_k
        self.final_batch_size = final_batch_size or trainer.batch_size
        if final_candidates not in ("batch", "search"):
            raise ValueError(f"final_candidates must be 'batch' or 'search', got {final_candidates!r}")
        self.final_candidates = final_candidates
        self.shared, self.final_shared_pool = shared, final_shared_pool
        self.best_return = -math.inf          # the best candidate return seen so far (checkpointed)
        self.run_progress: RunProgress | None = None   # the plan, the estimate and the in-iteration bar text
        self.best_score = -math.inf           # the best candidate score (what the run optimises) so far
        self.best_seen: list[dict[str, Any]] = []   # the top_k distinct candidates by score over the whole run

    def step(self) -> dict[str, float]:
        """One iteration of Algorithm 1."""
        temperature = self.trainer.temperature
        trajectories, designs = self.trainer.sample(uniform=self.uniform)         # 1. sample
        scored = self.scorer(designs)                                              # 2-4. budget, evaluate, score
        propagated = self.propagate(scored)                                        # 5. knowledge propagation
        if self.uniform:                                                           # 6. learn (random search: no)
            loss = {"loss_tb": math.nan, "log_z": math.nan}
        else:   # TB learns from log R; the Transform2Act-style PPO from the scores themselves
            target = scored.scores if getattr(self.trainer, "learns_from", "") == "score" else scored.log_reward
            loss = self.trainer.train_step(trajectories, target)
        self.step_schedules()                                                      # 7. schedules
        if self.run_progress is not None:
            self.run_progress.iteration_done()
        self.best_return = max([self.best_return, *scored.returns()])              # 8. log
        self.remember_best(scored, self.iteration + 1)
        spent = self.archive.timesteps_spent(self.archive.run_id) if self.archive is not None else math.nan
        return {**loss, **scored.metrics(), **propagated, "best_return_so_far": self.best_return,
                "best_score_so_far": self.best_score, "timesteps_spent": spent, "temperature": temperature}

    def remember_best(self, scored: ScoredBatch, iteration: int) -> None:
        """Keep the ``top_k`` distinct candidates of the whole run by score (evaluations that trained only)."""
        entries = {e["key"]: e for e in self.best_seen}
        for d, score, r in zip(scored.designs, scored.scores, scored.results):
            if not (r.ok and math.isfinite(score)) or (d.key in entries and entries[d.key]["score"] >= score):
                continue
            entries[d.key] = {"key": d.key, "num_nodes": d.num_nodes, "score": score, "return": r.final_return,
                              "distance": r.final_distance, "budget": r.budget, "iteration": iteration,
                              "design": json.loads(r.design_json)}
        self.best_seen = sorted(entries.values(), key=lambda e: -e["score"])[: self.top_k]
        if self.best_seen:
            self.best_score = max(self.best_score, self.best_seen[0]["score"])

    def propagate(self, scored: ScoredBatch) -> dict[str, float]:
        """The shared weights learn from this batch's fine-tunes; the pool evaluates with the new version."""
        if self.shared is None:
            return {}
        merged = self.shared.merge(scored.results)
        if merged:   # a new version: the workers get its weights with their next job
            self.scorer.pool.set_evaluator(self.shared.evaluator())
        return {"shared_merged": merged, "shared_version": self.shared.version}

    def postfix(self, row: dict[str, float]) -> dict[str, str]:
        shown = {} if self.uniform else super().postfix(row)   # random search trains nothing: no loss to show
        if self.run_progress is not None:
            if math.isfinite(self.run_progress.rate):
                shown["run ETA"] = _eta(self.run_progress.run_seconds_left(None))
        return shown

    def extra_state(self) -> dict[str, Any]:
        return {"best_return": self.best_return, "best_score": self.best_score, "best_seen": self.best_seen,
                "shared": self.shared.state_dict() if self.shared is not None else None}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.best_return = state.get("best_return", -math.inf)
        self.best_score = state.get("best_score", -math.inf)
        self.best_seen = list(state.get("best_seen", []))
        if self.shared is not None:
            if state.get("shared") is None:
                raise ValueError("the checkpoint holds no shared policy, but this run's evaluation.policy is shared")
            self.shared.load_state_dict(state["shared"])
            self.scorer.pool.set_evaluator(self.shared.evaluator())

    def run(self, resume: bool = False) -> dict[str, Any]:
        """The iterations (from the checkpoint when resuming), then :meth:`finish`."""
        if resume:
            self.resume()
        if self.progress:
            self._start_progress()
        try:
            super().run()
        finally:
            self.scorer.pool.on_progress = None
        return self.finish()

    def _start_progress(self) -> None:
        """The plan line now; then the pool's events feed the bar (evaluations, timesteps, ETAs)."""
        rule = self.scorer.budget_rule
        self.run_progress = progress = RunProgress(
            iterations=self.iterations, batch_size=self.trainer.batch_size, done=self.iteration,
            min_budget=int(rule(self.trainer.space.initial_design())), max_budget=getattr(rule, "max_budget", None),
            final_budget=self.final_budget if self.final_pool is not None else 0, top_k=self.top_k,
            workers=self.scorer.pool.num_workers or 1, write=lambda line: tqdm.write(line, file=sys.stderr))
        if self.iteration < self.iterations:
            tqdm.write(progress.plan_line(), file=sys.stderr)

        def show(batch) -> None:
            text = progress(batch)
            if self.bar is not None:
                self.bar.set_postfix_str(text, refresh=True)

        self.scorer.pool.on_progress = show

    def finish(self) -> dict[str, Any]:
        """Final batch on-policy, top-k distinct by candidate score, full training with budget K."""
        start = time.perf_counter()
        _, designs = self.trainer.sample(self.final_batch_size, temperature=1.0, epsilon=0.0)
        # The final batch's few new evaluations get their own run id, so that candidate_timesteps stays
        # the last metrics.csv row's timesteps_spent (mostly archive hits, even after a resume).
        with self.archive.committing_as(self.final_batch_run_id) if self.archive is not None else nullcontext():
            scored = self.scorer(designs)
        entries = [(d.key, s, (d, r)) for d, s, r in zip(designs, scored.scores, scored.results) if r.ok]
        if self.final_candidates == "search":   # the whole search's best by score, not only the final batch's
            entries += [(e["key"], e["score"], (RobotDesign.from_dict(e["design"]), None)) for e in self.best_seen]
        top = [(s, d, r) for _, s, (d, r) in top_distinct(entries, self.top_k)]
        if top and self.final_pool is not None and self.final_budget > 0:
            chosen = [d for _, d, _ in top]
            if self.run_progress is not None:
                tqdm.write(self.run_progress.final_line(len(chosen)), file=sys.stderr)
            trained = self.final_pool.evaluate(chosen, self.final_budget, terrain=self.scorer.terrain,
                                               seed=[design_seed(self.scorer.seed, d) for d in chosen])
            finals = [FinalDesign(d, s, r, self._policy_path(r)) for (s, d, _), r in zip(top, trained)]
        else:  # no final training asked for: report the candidates as they were scored
            finals = [FinalDesign(d, s, r if r is not None else self._candidate_result(d)) for s, d, r in top]
        finals.sort(key=lambda f: -f.result.final_return if math.isfinite(f.result.final_return) else math.inf)
        finetuned = []
        if top and self.final_shared_pool is not None and self.shared is not None and self.final_budget > 0:
            chosen = [d for _, d, _ in top]   # the same designs, fine-tuned from the last shared weights for K
            self.final_shared_pool.set_evaluator(self.shared.evaluator())
            tuned = self.final_shared_pool.evaluate(chosen, self.final_budget, terrain=self.scorer.terrain,
                                                    seed=[design_seed(self.scorer.seed, d) for d in chosen])
            where = self.shared.evaluator().finetuned_path
            finetuned = sorted((FinalDesign(d, s, r, self._relative(where(r))) for (s, d, _), r in zip(top, tuned)),
                               key=lambda f: -f.result.final_return if math.isfinite(f.result.final_return)
                               else math.inf)
        final_archive = self.final_pool.archive if self.final_pool is not None else None
        candidate_steps = self.archive.timesteps_spent(self.archive.run_id) if self.archive is not None else 0
        batch_steps = (self.archive.timesteps_spent(self.final_batch_run_id) if self.archive is not None
                       else sum(r.timesteps_spent for r in scored.results if not r.cached))
        final_steps = (final_archive.timesteps_spent(final_archive.run_id) if final_archive is not None
                       else sum(f.result.timesteps_spent for f in finals if not f.result.cached))
        scores = scored.scores
        return {
            "iterations": self.iteration,
            "best": [f.to_dict() for f in finals],
            **({"best_finetuned": [f.to_dict() for f in finetuned], "shared_version": self.shared.version}
               if self.shared is not None else {}),
            # the best candidates of the whole search by score, each with its return within its own budget
            "best_seen": self.best_seen,
            "best_candidate_score": self.best_score if math.isfinite(self.best_score) else None,
            "best_candidate_return": self.best_return if math.isfinite(self.best_return) else None,
            "final_batch_distinct": len({d.key for d in designs}),
            "final_batch_score_median": statistics.median(scores) if scores else math.nan,
            "candidate_timesteps": candidate_steps,       # = metrics.csv's last timesteps_spent
            "final_batch_timesteps": batch_steps,         # new evaluations of the final on-policy batch
            "final_training_timesteps": final_steps,
            "total_timesteps": candidate_steps + batch_steps + final_steps,
            "generator_wall_s": self.wall_s,
            "final_wall_s": time.perf_counter() - start,
            # wall time of the iterations (checkpointed, so it spans resumes) plus the final stage
            "wall_s": self.wall_s + time.perf_counter() - start,
        }

    def _candidate_result(self, design: RobotDesign) -> EvaluationResult:
        """A ``best_seen`` candidate's archived evaluation at the budget it was scored with (``final_candidates='search'``)."""
        entry = next(e for e in self.best_seen if e["key"] == design.key)
        rows = [] if self.archive is None else self.archive.results(run_id=self.archive.run_id)
        found = [r for r in rows if r.design_key == design.key and r.budget == entry["budget"] and r.ok]
        if not found:
            raise LookupError(f"candidate {design.key} is not in this run's archive (final_candidates='search')")
        return max(found, key=lambda r: r.final_return)

    @property
    def final_batch_run_id(self) -> str:
        return f"{self.archive.run_id}-final-batch" if self.archive is not None else "final-batch"

    def _policy_path(self, result: EvaluationResult) -> str | None:
        """The saved weights of a finally trained design (the evaluator writes them in its worker)."""
        where = getattr(self.final_pool.evaluator, "policy_path", None) if self.final_pool is not None else None
        return self._relative(where(result) if where is not None else None)

    def _relative(self, path: str | None) -> str | None:
        """A saved file's path relative to the run directory (None if it was not written)."""
        if path is None or not Path(path).is_file():
            return None
        try:
            return str(Path(path).resolve().relative_to(self.run_dir.resolve()))
        except ValueError:
            return str(path)
