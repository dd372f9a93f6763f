"""Evaluate a batch of designs in parallel: serially, in local worker processes, or as Ray tasks.

Evaluation is a task farm (every design trains its own small policy), so the pool hands whole
evaluations to workers instead of distributing one training run. Designs travel as JSON text and
results come back as :class:`EvaluationResult`; nothing is silently dropped: an evaluator that
raises, a non-finite curve, a job past its time limit and a worker that dies twice each become a
``failed`` result, and the run goes on. With an archive, every result is committed as it arrives
and designs already evaluated (same terrain, budget and evaluator; with ``seed_in_key``, the same
seed too) are served from it. The backends are in :mod:`robonet.evaluation.backends` and
:mod:`robonet.evaluation.workers`.
"""

from __future__ import annotations

import dataclasses
import numbers
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from robonet.core.validate import is_whole
from robonet.envs.design import RobotDesign
from robonet.evaluation.archive import DesignArchive, design_hash
from robonet.evaluation.backends import (
    BatchProgress,
    Evaluator,
    Job,
    PoolStats,
    RayBackend,
    SerialBackend,
    evaluator_tag,
)
from robonet.evaluation.result import EvaluationResult
from robonet.evaluation.workers import ProcessBackend

BACKENDS = ("serial", "process", "ray")
#: Where cache hits may come from: any row of the archive, only this pool's archive run id, or nowhere.
CACHE_MODES = ("archive", "run", "off")
__all__ = ["BACKENDS", "CACHE_MODES", "EvaluationPool", "Evaluator", "FollowUp", "PoolStats", "evaluator_tag"]


def _per_design(value: Any, n: int, name: str) -> list[int]:
    values = [value] * n if isinstance(value, numbers.Integral) else list(value)
    if len(values) != n:
        raise ValueError(f"{name} must be one int or one per design ({n}), got {len(values)}")
    for v in values:
        if not is_whole(v):
            raise TypeError(f"{name} must hold ints, got {v!r}")
    return [int(v) for v in values]


def _as_design(d: RobotDesign | str) -> RobotDesign:
    if isinstance(d, RobotDesign):
        return d
    if isinstance(d, str):
        return RobotDesign.from_json(d)
    raise TypeError(f"designs must be RobotDesign or design JSON text, got {type(d).__name__}")


def _cache_mode(cache: Any) -> str:
    if cache not in CACHE_MODES:
        raise ValueError(f"cache {cache!r} is not allowed; use one of {CACHE_MODES}")
    return cache


@dataclass(frozen=True)
class FollowUp:
    """Evaluations chosen from the results of a call's first ``after`` evaluations, run in the same call.

    A pool call ends with workers idle while its slowest jobs finish. A second round that depends on
    the first (the next rung of successive halving; the quality trainings of the finalists with the
    best selection returns) would wait for that end and then start with idle workers again. A
    follow-up instead joins the queue the moment its inputs are in, ahead of the jobs still waiting,
    so the workers stay busy across both rounds.

    Args:
        after: how many of the call's evaluations (the first ones, counted after ``replicates``) it
            depends on.
        choose: ``results -> [(design, budget, seed), ...]``: given those results in order, the evaluations
            to add (none: nothing is added). Their results follow the call's own, in this order.
    """

    after: int
    choose: Callable[[list[EvaluationResult]], Sequence[tuple[RobotDesign | str, int, int]]]


class EvaluationPool:
    """Evaluate designs in parallel and return one :class:`EvaluationResult` per design, in input order.

    ``evaluator(design, terrain, budget, seed) -> EvaluationResult`` must be picklable for the
    process and Ray backends (a :class:`~robonet.evaluation.ppo.PPOEvaluator` is).

    An evaluation's identity (its key in one batch and in the archive) is (design, terrain,
    budget, evaluator tag), plus the seed when ``seed_in_key`` is set. Without it, a design
    asked for with two different seeds in one call is an error, not one result returned twice.

    Args:
        evaluator: the callable that trains and scores one design.
        backend: ``"serial"`` (this process), ``"process"`` (spawned workers) or ``"ray"``.
        num_workers: workers (default: one per core, or the Ray cluster's CPUs).
        archive: a :class:`DesignArchive` that every result is committed to and hits are served from.
        time_limit_s: bounds one evaluation's wall time (a slower one is a failed result).
        retry_failed: archived failures count as misses (retrained).
        seed_in_key: the seed is part of an evaluation's identity: one result per seed replicate.
        cache: where hits may come from (:data:`CACHE_MODES`): ``"archive"`` (any row of the
            archive file: a resumed run reuses everything), ``"run"`` (only rows committed under
            the archive's own ``run_id``), ``"off"`` (never; every call trains). Results are
            committed whatever the mode. :meth:`evaluate` can override it per call.
        threads_per_worker: torch/BLAS threads per worker.
        grace_s: how far past ``time_limit_s`` a process/Ray job may run before it is killed.
        max_retries: retries of a job whose worker process died.
        address: an existing Ray cluster to join; ``ray_init_kwargs`` go to ``ray.init``.
        imports: modules or ``.py`` files (:mod:`robonet.core.plugins`) that every worker process imports
            before its first job; the module defining a job's terrain is added by itself.
    """

    def __init__(self, evaluator: Evaluator, backend: str = "process", num_workers: int | None = None, *,
                 archive: DesignArchive | None = None, time_limit_s: float | None = None, retry_failed: bool = False,
                 seed_in_key: bool = False, cache: str = "archive", threads_per_worker: int = 1, grace_s: float = 10.0,
                 max_retries: int = 1, address: str | None = None, ray_init_kwargs: dict[str, Any] | None = None,
                 imports: Sequence[str] = ()):
        if backend not in BACKENDS:
            raise ValueError(f"backend {backend!r} is not allowed; use one of {BACKENDS}")
        if not callable(evaluator):
            raise TypeError(f"evaluator must be callable(design, terrain, budget, seed), got {type(evaluator).__name__}")
        if num_workers is not None and num_workers < 1:
            raise ValueError(f"num_workers must be >= 1 or None, got {num_workers}")
        if time_limit_s is not None and not time_limit_s > 0:
            raise ValueError(f"time_limit_s must be positive or None, got {time_limit_s!r}")
        if archive is not None and not isinstance(archive, DesignArchive):
            raise TypeError(f"archive must be a DesignArchive, got {type(archive).__name__}")
        self.evaluator, self.backend_name, self.archive, self.retry_failed = evaluator, backend, archive, retry_failed
        self.seed_in_key, self.cache = bool(seed_in_key), _cache_mode(cache)
        self.tag = evaluator_tag(evaluator)
        if backend == "process" and num_workers is None:
            num_workers = max(1, len(os.sched_getaffinity(0)) // threads_per_worker)
        self.num_workers = 1 if backend == "serial" else num_workers
        options = dict(tag=self.tag, time_limit_s=time_limit_s, num_workers=num_workers, grace_s=grace_s,
                       threads_per_worker=threads_per_worker, max_retries=max_retries, address=address,
                       ray_init_kwargs=ray_init_kwargs, imports=tuple(imports))
        cls = {"serial": SerialBackend, "process": ProcessBackend, "ray": RayBackend}[backend]
        self._backend = cls(evaluator, **options)
        if backend == "ray":
            self.num_workers = self._backend.num_workers
        self.last_stats = PoolStats()
        self.total_stats = PoolStats()
        #: Called with a :class:`BatchProgress` when an :meth:`evaluate` call starts training and after
        #: each result (a progress bar: ``robonet.rundir.progress.RunProgress``); ``None``: nothing is called.
        self.on_progress: Callable[[BatchProgress], Any] | None = None

    def set_evaluator(self, evaluator: Evaluator) -> None:
        """Evaluate with ``evaluator`` from now on (e.g. a shared policy's new weights): its ``tag`` becomes
        the cache key's, so results of the old one are never served for the new one. The workers
        keep running; each gets the new evaluator with its next job (Ray: through the object store)."""
        if not callable(evaluator):
            raise TypeError(f"evaluator must be callable(design, terrain, budget, seed), got {type(evaluator).__name__}")
        self.evaluator, self.tag = evaluator, evaluator_tag(evaluator)
        self._backend.set_evaluator(evaluator, self.tag)

    def evaluate(self, designs: Sequence[RobotDesign | str], budgets: int | Sequence[int], *, terrain: str = "flat",
                 seed: int | Sequence[int] = 0, replicates: int = 1, cache: str | None = None,
                 on_progress: Callable[[BatchProgress], Any] | None = None,
                 seed_in_key: bool | None = None, follow_up: FollowUp | None = None) -> list[EvaluationResult]:
        """Evaluate each design with its budget (timesteps) on ``terrain``; identical evaluations are trained once.

        ``replicates=k`` trains each design with the seeds ``seed, seed + 1, ..., seed + k - 1``
        (its own seed, if one per design is given), each cached under its seed, and returns the
        ``k`` results of a design one after another: ``len(designs) * k`` in all. ``cache``
        overrides the pool's cache mode for this call (e.g. ``"off"``: train whatever the archive holds);
        ``on_progress`` the pool's :attr:`on_progress` (the caller's own view of this call's progress);
        ``seed_in_key=True`` makes the seed part of each evaluation's identity for this call (a second
        seed of an archived design is trained, not served). ``follow_up`` (:class:`FollowUp`) adds
        evaluations chosen from the results of the first designs, in this same call; their results
        follow the others.
        """
        start = time.perf_counter()
        designs = list(designs)
        if not isinstance(terrain, str):
            raise TypeError(f"terrain must be a terrain name (str), got {type(terrain).__name__}")
        if not is_whole(replicates) or replicates < 1:
            raise ValueError(f"replicates must be an int >= 1, got {replicates!r}")
        cache = self.cache if cache is None else _cache_mode(cache)
        budgets, seeds = _per_design(budgets, len(designs), "budgets"), _per_design(seed, len(designs), "seed")
        if replicates > 1:
            designs = [d for d in designs for _ in range(replicates)]
            budgets = [b for b in budgets for _ in range(replicates)]
            seeds = [s + r for s in seeds for r in range(replicates)]
        by_seed = (self.seed_in_key if seed_in_key is None else seed_in_key) or replicates > 1
        if follow_up is not None and not (isinstance(follow_up, FollowUp) and 0 <= follow_up.after <= len(designs)):
            raise ValueError(f"follow_up must be a FollowUp on at most the call's {len(designs)} designs, "
                             f"got {follow_up!r}")
        stats = PoolStats()   # its designs, follow-ups included, are counted at the end
        keys, asked, done, jobs = [], {}, {}, {}

        def admit(designs, budgets, seeds) -> list[Job]:
            """Key each evaluation, serve the archive's hits, and return the jobs left to train."""
            new = []
            for b in budgets:
                if b < 1:
                    raise ValueError(f"budgets must be positive timesteps, got {b}")
            for d, budget, s in zip(designs, budgets, seeds, strict=True):
                design = _as_design(d)
                text = design.to_json()
                key = (design_hash(text), terrain, budget) + ((s,) if by_seed else ())
                keys.append(key)
                if key in asked:
                    if asked[key] != s:  # without the seed in the key, this would silently be one result
                        raise ValueError(f"design {design.key!r} is asked for with seeds {asked[key]} and {s} in one "
                                         "call, but this pool keys evaluations on (design, terrain, budget) and would "
                                         "train it once; pass replicates=k, or EvaluationPool(..., seed_in_key=True), "
                                         "for one result per seed")
                    continue
                asked[key] = s
                hit = self._lookup(text, terrain, budget, s if by_seed else None, cache)
                if hit is not None and (hit.ok or not self.retry_failed):
                    done[key] = hit
                else:
                    jobs[key] = Job(text, design.key, terrain, budget, s)
                    new.append(jobs[key])
            return new

        # Longest budgets first: the batch finishes sooner when the big jobs do not start last.
        queue = sorted(admit(designs, budgets, seeds), key=lambda j: -j.budget)
        awaited = {k for k in keys[: follow_up.after] if k not in done} if follow_up is not None else set()
        unfollowed = [follow_up] if follow_up is not None else []

        def follow(key=None) -> list[Job]:
            """The follow-up's jobs, once the last result it depends on (``key``) is in; else none."""
            awaited.discard(key)
            if not unfollowed or awaited:
                return []
            inputs = [dataclasses.replace(done[k], cached=k not in fresh) for k in keys[: follow_up.after]]
            chosen = list(unfollowed.pop().choose(inputs))
            served = len(done)
            if chosen:
                ds, bs, ss = (list(x) for x in zip(*chosen))
                more = admit(ds, _per_design(bs, len(ds), "follow-up budgets"), _per_design(ss, len(ds), "follow-up seeds"))
            else:
                more = []
            progress.jobs, progress.timesteps = progress.jobs + len(more), progress.timesteps + sum(j.budget for j in more)
            progress.cache_hits += len(done) - served
            return more

        fresh = set()
        progress = BatchProgress(len(queue), sum(j.budget for j in queue), cache_hits=len(done))
        queue = follow() + queue   # every result it needs was served from the archive
        report = on_progress if on_progress is not None else self.on_progress
        if report is not None and jobs:
            report(progress)

        def on_result(job: Job, result: EvaluationResult) -> list[Job]:
            key = (design_hash(job.design_json), job.terrain, job.budget) + ((job.seed,) if by_seed else ())
            if self.archive is not None:
                self.archive.add(result)
            done[key] = result
            fresh.add(key)
            stats.evaluated += 1
            stats.timesteps_spent += result.timesteps_spent
            more = follow(key)
            if report is not None:
                progress.done, progress.timesteps_done, progress.last = \
                    progress.done + 1, progress.timesteps_done + job.budget, result
                report(progress)
            return more

        self._backend.run(queue, on_result, stats)
        missing = [k for k in jobs if k not in done]
        if missing:  # a backend bug, not a design's fault: say so rather than drop designs
            raise RuntimeError(f"{len(missing)} evaluations returned no result")
        stats.designs = len(keys)
        out = []
        for key in keys:
            result = done[key]
            if key in fresh:
                fresh.discard(key)  # the first occurrence is the trained one; repeats are cache hits
                out.append(result)
            else:
                stats.cache_hits += 1
                out.append(dataclasses.replace(result, cached=True))
        stats.failed = sum(not r.ok for r in out)
        stats.wall_s = time.perf_counter() - start
        self.last_stats, self.total_stats = stats, self.total_stats + stats
        return out

    def _lookup(self, text: str, terrain: str, budget: int, seed: int | None, cache: str) -> EvaluationResult | None:
        if self.archive is None or cache == "off":
            return None
        run_id = self.archive.run_id if cache == "run" else None
        return self.archive.lookup(text, terrain, budget, self.tag, seed=seed, run_id=run_id)

    def pids(self) -> list[int]:
        """The process ids of the pool's worker processes (empty for the serial and Ray backends)."""
        return self._backend.pids() if hasattr(self._backend, "pids") else []

    def close(self) -> None:
        self._backend.close()

    def __enter__(self) -> EvaluationPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"EvaluationPool(backend={self.backend_name!r}, num_workers={self.num_workers}, tag={self.tag!r}, "
                f"seed_in_key={self.seed_in_key}, cache={self.cache!r})")
