"""RoboNet's Algorithm 1: the GFlowNet generator trained on partially trained candidates.

:meth:`CoDesign.step` is one iteration, top to bottom:

1. **sample** a batch of designs from the generator (temperature from the β schedule, Eq. 6);
2. **budget**: the budget rule gives each design its timesteps (cost-aware sampling, Eq. 5);
3. **evaluate** the batch in parallel through the :class:`EvaluationPool` (the
   :class:`DesignArchive` serves designs already trained and keeps every new result);
4. **score**: the learning curves become a batch and the reward transforms (rate, Eq. 4; cost
   penalty; log-reward; optional β exponent) turn it into log R;
5. **propagate** (with a shared policy): the shared weights learn from the candidates' fine-tunes
   (:class:`~robonet.evaluation.shared_policy.SharedPolicy`), and the scorer gets the new version;
6. **learn**: the learner trains on the entry of the scored batch it declares (``learns_from``):
   Trajectory Balance on log R, PPO on the scores for the Transform2Act-style baseline, nothing
   for random search;
7. **schedules** step; 8. **record** every scored candidate (:class:`SearchRecord`) and log the
   iteration's figures (the loop writes them and a checkpoint).

Steps 2–4 are :class:`~robonet.experiments.scoring.CandidateScorer`. After the last iteration
:meth:`CoDesign.finish` runs the final stage (:mod:`robonet.experiments.final_stage`): finalists
from the whole search (or Algorithm 1's fresh batch), a second look, the K-trainings of the top-k
with their quality trainings, and the accounts.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections.abc import Iterable, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from robonet.envs.design import RobotDesign
from robonet.evaluation import DesignArchive, EvaluationPool
from robonet.evaluation.shared_policy import SharedPolicy
from robonet.experiments.final_stage import FinalStage, relative_to
from robonet.experiments.scoring import (
    CandidateScorer,
    ScoredBatch,
    SearchRecord,
    design_seed,
    results_batch,
)
from robonet.gflownet.run import GFlowNetRun
from robonet.rundir.progress import RunProgress
from robonet.rundir.progress import duration as _eta

__all__ = ["CandidateScorer", "CoDesign", "ScoredBatch", "SearchRecord", "design_seed", "results_batch",
           "top_distinct"]


def top_distinct(entries: Iterable[tuple[str, float, Any]], k: int) -> list[tuple[str, float, Any]]:
    """The ``k`` highest-scored ``(key, score, item)`` entries, one per key (its first best score)."""
    best: dict[str, tuple[str, float, Any]] = {}
    for key, score, item in entries:
        if key not in best or score > best[key][1]:
            best[key] = (key, score, item)
    return sorted(best.values(), key=lambda e: -e[1])[:k]


class CoDesign(GFlowNetRun):
    """Algorithm 1: the generator trained on scored candidates, then the final stage.

    Args:
        trainer: the generator's learner (policy, optimiser, sampler). It declares ``learns_from``,
            the entry of the scored batch its ``train_step`` takes (``"log_reward"`` for the GFlowNet
            losses, ``"score"`` for the Transform2Act-style PPO), a tuple of entries (given as a
            TensorDict: the active sampler's ``score`` and ``log_reward``), or ``None`` (random
            search: it never learns).
        scorer: budget rule, evaluation pool and reward transforms.
        final: the final stage (:class:`~robonet.experiments.final_stage.FinalStage`).
        iterations: generator iterations in all (a resumed run continues to this count).
        schedules: the β schedules to step once per iteration (those of the temperature and of
            the reward transforms); checkpointed.
        run_dir: the run directory (metrics.csv, checkpoint.pt, archive, policies).
        archive: the candidates' archive, whose committed rows are the timesteps spent.
        final_batch_size: Algorithm 1's final on-policy batch (``final.candidates = batch`` only;
            default: the trainer's batch size).
        shared: the policy every candidate fine-tunes (``None``: candidates train from scratch);
            the scorer's pool must be evaluating with ``shared.evaluator()``.
        final_shared_pool: with ``shared``, the final stage also fine-tunes the last shared weights
            on the top designs for K, reported beside the from-scratch trainings.
        search_timesteps: the candidates' timesteps at most (``budget.total`` less the most the final
            stage can spend; ``None``: no limit). A batch whose planned budgets no longer fit whole is
            cut to the candidates that do, in the order sampled, and ends the search: the run stays
            within its total whatever designs the sampler prefers (bigger designs cost more).
        **kwargs: :class:`GFlowNetRun`'s logging arguments (``logger``, ``progress``, ``checkpoint_every``).
    """

    def __init__(self, trainer: Any, scorer: CandidateScorer, final: FinalStage, *, iterations: int,
                 schedules: Sequence[Any] = (), run_dir: str | Path, archive: DesignArchive | None = None,
                 final_batch_size: int | None = None, shared: SharedPolicy | None = None,
                 final_shared_pool: EvaluationPool | None = None, search_timesteps: int | None = None,
                 **kwargs: Any):
        if not hasattr(trainer, "learns_from"):
            raise TypeError(f"{type(trainer).__name__} declares no learns_from (the scored entry it learns from, or None)")
        kwargs.setdefault("desc", {None: "random search", "score": "transform2act"}.get(trainer.learns_from, "gflownet"))
        super().__init__(trainer, iterations=iterations, schedules=schedules, run_dir=run_dir, **kwargs)
        self.scorer, self.final, self.archive = scorer, final, archive
        self.final_batch_size = final_batch_size or trainer.batch_size
        self.shared, self.final_shared_pool = shared, final_shared_pool
        if search_timesteps is not None and archive is None:
            raise ValueError("search_timesteps needs the archive, which counts the timesteps spent")
        self.search_timesteps = search_timesteps
        self.search_ended = False   # a batch was cut to the search's timesteps: no more iterations (checkpointed)
        self.record = SearchRecord()           # every candidate scored (checkpointed)
        self.iteration_timesteps: list[float] = []   # candidate timesteps spent after each iteration
        self.run_progress: RunProgress | None = None   # the plan, the estimate and the in-iteration bar text

    def step(self) -> dict[str, float] | None:
        """One iteration of Algorithm 1 (``None``: the search's timesteps are spent, nothing was evaluated)."""
        temperature = self.trainer.temperature
        trajectories, designs = self.trainer.sample()                              # 1. sample
        trajectories, designs = self.within_budget(trajectories, designs)
        if not designs:
            return None
        scored = self.scorer(designs)                                              # 2-4. budget, evaluate, score
        propagated = self.propagate(scored)                                        # 5. knowledge propagation
        learns_from = self.trainer.learns_from                                     # 6. learn
        target = (scored.batch[learns_from] if isinstance(learns_from, str)
                  else scored.batch.select(*learns_from) if learns_from else None)
        loss = self.trainer.train_step(trajectories, target) if learns_from else {}
        self.step_schedules()                                                      # 7. schedules
        if self.run_progress is not None:
            self.run_progress.iteration_done()
        self.record.add(scored, self.iteration + 1)                                # 8. record, log
        spent = self.archive.timesteps_spent(self.archive.run_id) if self.archive is not None else math.nan
        self.iteration_timesteps.append(spent)
        return {**loss, **scored.metrics(), **propagated, "best_return_so_far": self.record.best_return,
                "best_score_so_far": self.record.best_score, "timesteps_spent": spent, "temperature": temperature}

    def done(self) -> bool:
        return super().done() or self.search_ended

    def within_budget(self, trajectories: Any, designs: list[RobotDesign]) -> tuple[Any, list[RobotDesign]]:
        """The batch cut to the candidates whose planned budgets fit in what is left of
        :attr:`search_timesteps` (each candidate spends at most its budget); a cut ends the search."""
        if self.search_timesteps is None:
            return trajectories, designs
        left = self.search_timesteps - self.archive.timesteps_spent(self.archive.run_id)
        fit = 0
        for d in designs:
            left -= int(self.scorer.budget_rule(d))
            if left < 0:
                break
            fit += 1
        if fit == len(designs):
            return trajectories, designs
        self.search_ended = True
        return trajectories[:fit], designs[:fit]

    def propagate(self, scored: ScoredBatch) -> dict[str, float]:
        """The shared weights learn from this batch's fine-tunes; the scorer evaluates with the new version."""
        if self.shared is None:
            return {}
        merged = self.shared.merge(scored.results)
        if merged:   # a new version: the workers get its weights with their next job
            self.scorer.set_evaluator(self.shared.evaluator())
        return {"shared_merged": merged, "shared_version": self.shared.version}

    def postfix(self, row: dict[str, float]) -> dict[str, str]:
        shown = super().postfix(row)
        if self.run_progress is not None and math.isfinite(self.run_progress.rate):
            shown["run ETA"] = _eta(self.run_progress.run_seconds_left(None))
        return shown

    def extra_state(self) -> dict[str, Any]:
        return {"record": self.record.state_dict(), "iteration_timesteps": self.iteration_timesteps,
                "search_ended": self.search_ended,
                "shared": self.shared.state_dict() if self.shared is not None else None}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if "record" in state:
            self.record.load_state_dict(state["record"])
        else:   # a checkpoint from before the record: its top designs and best return
            self.record.load_state_dict({"entries": state.get("best_seen", []),
                                         "best_return": state.get("best_return", -math.inf)})
        self.iteration_timesteps = list(state.get("iteration_timesteps", []))
        self.search_ended = bool(state.get("search_ended", False))
        if self.shared is not None:
            if state.get("shared") is None:
                raise ValueError("the checkpoint holds no shared policy, but this run's evaluation.policy is shared")
            self.shared.load_state_dict(state["shared"])
            self.scorer.set_evaluator(self.shared.evaluator())

    def run(self, resume: bool = False) -> dict[str, Any]:
        """The iterations (from the checkpoint when resuming), then :meth:`finish`."""
        if resume:
            self.resume()
        if self.progress:
            self._start_progress()
        try:
            super().run()
        finally:
            self.scorer.on_progress = None
        return self.finish()

    def _start_progress(self) -> None:
        """The plan line now; then the scorer's progress feeds the bar (evaluations, timesteps, ETAs)."""
        rule = self.scorer.budget_rule
        self.run_progress = progress = RunProgress(
            iterations=self.iterations, batch_size=self.trainer.batch_size, done=self.iteration,
            min_budget=int(rule(self.trainer.space.initial_design())), max_budget=getattr(rule, "max_budget", None),
            final_budget=self.final.budget if self.final.trains else 0, top_k=self.final.trainings_planned(),
            workers=self.scorer.workers, write=lambda line: tqdm.write(line, file=sys.stderr))
        if not self.done():
            tqdm.write(progress.plan_line(), file=sys.stderr)

        def show(batch) -> None:
            text = progress(batch)
            if self.bar is not None:
                self.bar.set_postfix_str(text, refresh=True)

        self.scorer.on_progress = show

    # -- the final stage -----------------------------------------------------------------------
    def finish(self) -> dict[str, Any]:
        """Choose the finalists, train them (and their quality trainings) for K, and account for the run."""
        start = time.perf_counter()
        final_batch = self.final_batch() if self.final.candidates == "batch" else None
        finalists = self.final.choose(self.record, final_batch)
        trained = None
        if finalists and self.final.trains:
            if self.run_progress is not None:
                tqdm.write(self.run_progress.final_line(self.final.trainings_planned()), file=sys.stderr)
            trained = self.final.train(finalists, self.record, self.iteration_timesteps)
        workers = (self.final.pool.num_workers or 1) if self.final.pool is not None else 1
        summary = self.final.account(finalists, trained, policy_path=self._policy_path, workers=workers)
        if trained is not None and summary.get("final_utilisation") is not None and self.progress:
            tqdm.write(f"final stage: {summary['final_trainings'] + sum(len(p['results']) for p in trained.efficiency)} "
                       f"trainings of {self.final.budget:,} timesteps in {_eta(trained.wall_s)}; workers busy "
                       f"{100 * summary['final_utilisation']:.0f} % of it", file=sys.stderr)
        measured = [finalists[i] for i in trained.chosen] if trained is not None else finalists[: self.final.top_k]
        finetuned = self._finetuned(measured)
        summary.update(finetuned)
        summary.update(self._accounts(final_batch, trained, start, finetuned.get("finetune_timesteps", 0)))
        return summary

    def final_batch(self) -> ScoredBatch:
        """Algorithm 1's final on-policy batch, scored; its few new evaluations get their own run id, so
        that candidate_timesteps stays the last metrics.csv row's timesteps_spent."""
        _, designs = self.trainer.sample(self.final_batch_size, temperature=1.0, epsilon=0.0)
        with self.archive.committing_as(self.final_batch_run_id) if self.archive is not None else nullcontext():
            return self.scorer(designs)

    def _finetuned(self, finalists) -> dict[str, Any]:
        """With a shared policy: the same designs fine-tuned from the last shared weights for K."""
        if self.shared is None:
            return {}
        out: dict[str, Any] = {"shared_version": self.shared.version, "best_finetuned": []}
        if finalists and self.final_shared_pool is not None and self.final.budget > 0:
            chosen = [f.design for f in finalists]
            self.final_shared_pool.set_evaluator(self.shared.evaluator())
            tuned = self.final_shared_pool.evaluate(chosen, self.final.budget, terrain=self.scorer.terrain,
                                                    seed=[design_seed(self.scorer.seed, d) for d in chosen])
            where = self.shared.evaluator().finetuned_path
            rows = [{"key": f.design.key, "num_nodes": f.design.num_nodes, "candidate_score": f.score,
                     "final_return": r.final_return, "final_distance": r.final_distance, "budget": r.budget,
                     "status": r.status, "error": r.error, "policy": relative_to(self.run_dir, where(r)),
                     "design": f.design.to_dict()} for f, r in zip(finalists, tuned)]
            out["best_finetuned"] = sorted(rows, key=lambda e: -e["final_return"] if math.isfinite(e["final_return"])
                                           else math.inf)
            out["finetune_timesteps"] = sum(r.timesteps_spent for r in tuned)
        return out

    def _accounts(self, final_batch: ScoredBatch | None, trained, start: float, finetune: int) -> dict[str, Any]:
        """Iterations, the search's best, and every part's timesteps apart (the efficiency points charged to nobody)."""
        a = self.archive
        candidate_steps = a.timesteps_spent(a.run_id) if a is not None else 0
        batch_steps = a.timesteps_spent(self.final_batch_run_id) if a is not None else 0
        second_steps = a.timesteps_spent(self.final.second_look_run_id) if a is not None else 0
        selection = sum(r.timesteps_spent for r in trained.selection) if trained is not None else 0
        quality = sum(r.timesteps_spent for q in trained.quality for r in q) if trained is not None else 0
        efficiency = (sum(r.timesteps_spent for p in trained.efficiency for r in p["results"])
                      if trained is not None else 0)
        scores = final_batch.scores if final_batch is not None else []
        return {
            "iterations": self.iteration,
            "search_ended_by_budget": self.search_ended,   # budget.total cut the search short
            # the best candidates of the whole search by score, each with its return within its own budget
            "best_seen": self.record.top(self.final.top_k),
            "candidates_scored": len(self.record),
            "best_candidate_score": self.record.best_score if math.isfinite(self.record.best_score) else None,
            "best_candidate_return": self.record.best_return if math.isfinite(self.record.best_return) else None,
            **({"final_batch_distinct": len({d.key for d in final_batch.designs}),
                "final_batch_score_median": statistics.median(scores) if scores else math.nan}
               if final_batch is not None else {}),
            "candidate_timesteps": candidate_steps,       # = metrics.csv's last timesteps_spent
            "final_batch_timesteps": batch_steps,         # new evaluations of the final on-policy batch
            "second_look_timesteps": second_steps,        # the finalists' second seed at their candidate budget
            "final_training_timesteps": selection,        # the selection K-trainings (top-k, or every finalist)
            "quality_timesteps": quality,                 # the quality K-trainings (they choose nothing)
            "total_timesteps": candidate_steps + batch_steps + second_steps + selection + quality + finetune,
            "efficiency_timesteps": efficiency,           # the sample-efficiency points, outside the total
            "generator_wall_s": self.wall_s,
            "final_wall_s": time.perf_counter() - start,
            # wall time of the iterations (checkpointed, so it spans resumes) plus the final stage
            "wall_s": self.wall_s + time.perf_counter() - start,
        }

    @property
    def final_batch_run_id(self) -> str:
        return f"{self.archive.run_id}-final-batch" if self.archive is not None else "final-batch"

    def _policy_path(self, result) -> str | None:
        """The saved weights of a finally trained design (the evaluator writes them in its worker)."""
        pool = self.final.pool
        where = getattr(pool.evaluator, "policy_path", None) if pool is not None else None
        return relative_to(self.run_dir, where(result) if where is not None else None)
