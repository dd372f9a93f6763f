"""Evaluate a batch of designs in parallel: serially, in local worker processes, or as Ray tasks.

Evaluation is a task farm (every design trains its own small policy), so the pool hands whole
evaluations to workers instead of distributing one training run. Designs travel as JSON text and
results come back as :class:`EvaluationResult`; nothing is silently dropped: an evaluator that
raises, a non-finite curve, a job past its time limit and a worker that dies twice each become a
``failed`` result, and the run goes on. With an archive, every result is committed as it arrives
and designs already evaluated (same terrain, budget and evaluator) are served from it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import numbers
import os
import pickle
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait as mp_wait
from typing import Any

from robonet.envs.design import RobotDesign
from robonet.evaluation.archive import DesignArchive, design_hash
from robonet.evaluation.result import EvaluationResult, evaluation_deadline

BACKENDS = ("serial", "process", "ray")
Evaluator = Callable[[RobotDesign, str, int, int], EvaluationResult]
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass
class PoolStats:
    """What one :meth:`EvaluationPool.evaluate` call (or all of them, summed) did and cost."""

    designs: int = 0
    evaluated: int = 0
    cache_hits: int = 0
    failed: int = 0
    retries: int = 0
    timesteps_spent: int = 0
    wall_s: float = 0.0

    def __add__(self, other: PoolStats) -> PoolStats:
        return PoolStats(*(getattr(self, f.name) + getattr(other, f.name) for f in dataclasses.fields(self)))


@dataclass
class _Job:
    design_json: str
    design_key: str
    terrain: str
    budget: int
    seed: int
    attempts: int = 0

    def blank(self, evaluator: str) -> EvaluationResult:
        return EvaluationResult(self.design_key, self.design_json, self.terrain, self.budget, self.seed,
                                evaluator=evaluator)


def evaluator_tag(evaluator: Any) -> str:
    """The name of an evaluator's configuration in the cache key: its ``tag``, else its qualified name."""
    tag = getattr(evaluator, "tag", None)
    if isinstance(tag, str):
        return tag
    target = evaluator if hasattr(evaluator, "__qualname__") else type(evaluator)
    return f"{target.__module__}.{target.__qualname__}"


def run_job(evaluator: Evaluator, job: _Job, time_limit_s: float | None, tag: str) -> EvaluationResult:
    """Run one evaluation wherever the backend put it; any exception becomes a failed result."""
    start = time.perf_counter()
    try:
        design = RobotDesign.from_json(job.design_json)
        with evaluation_deadline(time_limit_s):
            result = evaluator(design, job.terrain, job.budget, job.seed)
        if not isinstance(result, EvaluationResult):
            raise TypeError(f"evaluator returned {type(result).__name__}, expected EvaluationResult")
    except Exception as exc:  # noqa: BLE001 - the contract is that a bad design never stops the run
        result = job.blank(tag).failed(f"{type(exc).__name__}: {exc}")
    # The identity fields are the cache key: pin them to the job, whatever the evaluator wrote.
    result = dataclasses.replace(result, design_key=job.design_key, design_json=job.design_json, terrain=job.terrain,
                                 budget=job.budget, seed=job.seed, evaluator=tag, cached=False,
                                 wall_s=result.wall_s or time.perf_counter() - start)
    return result.check_finite()


# -- backends ----------------------------------------------------------------------------------
OnResult = Callable[[_Job, EvaluationResult], None]


class _SerialBackend:
    """In this process, one after another; the time limit is cooperative (see ``check_deadline``)."""

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, **_: Any):
        self.evaluator, self.tag, self.time_limit_s = evaluator, tag, time_limit_s

    def run(self, jobs: list[_Job], on_result: OnResult, stats: PoolStats) -> None:
        for job in jobs:
            on_result(job, run_job(self.evaluator, job, self.time_limit_s, self.tag))

    def close(self) -> None:
        pass


@contextlib.contextmanager
def _thread_env(threads: int):
    """Spawned children inherit the environment at start: give them ``threads`` BLAS/OpenMP threads."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: str(threads) for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_main(conn, payload: bytes, threads: int, time_limit_s: float | None, tag: str) -> None:
    import torch
    from absl import logging as absl_logging

    torch.set_num_threads(threads)
    # dm_control routes MuJoCo's warnings to absl: an unstable candidate would print hundreds of
    # "Nan, Inf or huge value" lines. The env detects and records those blow-ups itself.
    absl_logging.set_verbosity(absl_logging.ERROR)
    evaluator = pickle.loads(payload)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if job is None:
            return
        try:
            conn.send("started")  # the parent's hard time limit runs from here, not from the (slow) spawn
            conn.send(run_job(evaluator, job, time_limit_s, tag))
        except (BrokenPipeError, OSError):  # the parent died while we worked: nobody to report to
            return


class _Worker:
    def __init__(self, ctx, payload: bytes, threads: int, time_limit_s: float | None, tag: str):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, payload, threads, time_limit_s, tag), daemon=True,
                                name="robonet-eval-worker")
        with _thread_env(threads):
            self.proc.start()
        child.close()
        self.job: _Job | None = None
        self.started: float | None = None  # when the worker began the job (None: not yet)

    def stop(self, force: bool = False) -> None:
        if not force and self.proc.is_alive():
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()
        self.conn.close()


class _ProcessBackend:
    """Spawned worker processes that live across batches (their imports cost seconds), one job each at a time."""

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, num_workers: int,
                 threads_per_worker: int = 1, grace_s: float = 10.0, max_retries: int = 1, **_: Any):
        try:  # fail here, in the caller, if the evaluator cannot travel to a spawned worker
            self.payload = pickle.dumps(evaluator)
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            raise TypeError(f"evaluator {evaluator!r} is not picklable ({exc}); the process backend needs a "
                            "top-level function or class instance") from None
        self.tag, self.time_limit_s, self.num_workers = tag, time_limit_s, num_workers
        self.threads, self.grace_s, self.max_retries = threads_per_worker, grace_s, max_retries
        self.ctx = mp.get_context("spawn")
        self.workers: list[_Worker] = []

    def _idle_worker(self) -> _Worker | None:
        for w in list(self.workers):
            if w.job is None and not w.proc.is_alive():  # died between jobs: replace it, no job was lost
                self._retire(w, force=True)
        for w in self.workers:
            if w.job is None:
                return w
        if len(self.workers) < self.num_workers:
            self.workers.append(_Worker(self.ctx, self.payload, self.threads, self.time_limit_s, self.tag))
            return self.workers[-1]
        return None

    def _retire(self, worker: _Worker, force: bool) -> None:
        worker.stop(force=force)
        self.workers.remove(worker)

    def run(self, jobs: list[_Job], on_result: OnResult, stats: PoolStats) -> None:
        for w in list(self.workers):  # still busy with a call that raised (e.g. Ctrl-C): its results are stale
            if w.job is not None:
                self._retire(w, force=True)
        pending = deque(jobs)
        hard_limit = None if self.time_limit_s is None else self.time_limit_s + self.grace_s
        while pending or any(w.job for w in self.workers):
            while pending and (worker := self._idle_worker()) is not None:
                worker.job, worker.started = pending.popleft(), None
                with contextlib.suppress(OSError):  # a dead worker shows up below, and the job is retried
                    worker.conn.send(worker.job)
            busy = [w for w in self.workers if w.job is not None]
            timeout = 1.0
            running = [w.started for w in busy if w.started is not None]
            if hard_limit is not None and running:
                timeout = min(timeout, max(0.0, min(running) + hard_limit - time.monotonic()) + 0.05)
            mp_wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=timeout)
            for w in busy:
                job = w.job
                result = None
                try:
                    while result is None and w.conn.poll():
                        msg = w.conn.recv()
                        if msg == "started":
                            w.started = time.monotonic()
                        else:
                            result = msg
                except (EOFError, OSError):
                    pass
                if result is not None:
                    w.job = None
                    on_result(job, result)
                    continue
                if not w.proc.is_alive() or w.conn.closed:
                    code = w.proc.exitcode
                    self._retire(w, force=True)
                    job.attempts += 1
                    if job.attempts <= self.max_retries:
                        stats.retries += 1
                        pending.appendleft(job)
                    else:
                        on_result(job, job.blank(self.tag).failed(
                            f"worker process died (exit code {code}) in {job.attempts} attempts"))
                elif hard_limit is not None and w.started is not None and time.monotonic() - w.started > hard_limit:
                    self._retire(w, force=True)
                    failed = job.blank(self.tag).failed(f"timeout: killed after {hard_limit:g} s "
                                                        f"(time limit {self.time_limit_s:g} s + grace {self.grace_s:g} s)")
                    on_result(job, dataclasses.replace(failed, wall_s=hard_limit))

    def close(self) -> None:
        for w in list(self.workers):
            self._retire(w, force=False)


def _ray_task(evaluator: Evaluator, job: _Job, time_limit_s: float | None, tag: str, threads: int) -> EvaluationResult:
    import torch

    torch.set_num_threads(threads)
    return run_job(evaluator, job, time_limit_s, tag)


class _RayBackend:
    """Ray tasks, at most ``num_workers`` in flight; Ray itself retries a task whose worker died."""

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, num_workers: int | None,
                 threads_per_worker: int = 1, grace_s: float = 10.0, max_retries: int = 1, address: str | None = None,
                 ray_init_kwargs: dict[str, Any] | None = None, **_: Any):
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is an optional extra
            raise ImportError("backend='ray' needs Ray: pip install 'robonet[ray]'") from exc
        self.ray, self.tag, self.time_limit_s, self.grace_s = ray, tag, time_limit_s, grace_s
        self.threads = threads_per_worker
        self.owns_ray = not ray.is_initialized()
        if self.owns_ray:
            kwargs = {"include_dashboard": False, "log_to_driver": False, **(ray_init_kwargs or {})}
            if address is not None:
                kwargs["address"] = address
            elif num_workers is not None:
                kwargs.setdefault("num_cpus", num_workers * threads_per_worker)
            ray.init(**kwargs)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.num_workers = num_workers or max(1, cpus // threads_per_worker)
        self.task = ray.remote(num_cpus=threads_per_worker, max_retries=max_retries, retry_exceptions=False)(_ray_task)
        self.evaluator_ref = ray.put(evaluator)

    def run(self, jobs: list[_Job], on_result: OnResult, stats: PoolStats) -> None:
        ray = self.ray
        pending, in_flight = deque(jobs), {}
        hard_limit = None if self.time_limit_s is None else self.time_limit_s + self.grace_s
        while pending or in_flight:
            while pending and len(in_flight) < self.num_workers:
                job = pending.popleft()
                ref = self.task.remote(self.evaluator_ref, job, self.time_limit_s, self.tag, self.threads)
                in_flight[ref] = (job, time.monotonic())
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                job, _start = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a crashed task (after Ray's retry) is a failed design
                    result = job.blank(self.tag).failed(f"ray task failed: {type(exc).__name__}: {exc}")
                on_result(job, result)
            if hard_limit is not None:
                for ref, (job, started) in list(in_flight.items()):
                    if time.monotonic() - started > hard_limit:
                        ray.cancel(ref, force=True)
                        del in_flight[ref]
                        on_result(job, job.blank(self.tag).failed(f"timeout: cancelled after {hard_limit:g} s"))

    def close(self) -> None:
        if self.owns_ray and self.ray.is_initialized():
            self.ray.shutdown()


# -- the pool ----------------------------------------------------------------------------------
def _per_design(value: Any, n: int, name: str) -> list[int]:
    values = [value] * n if isinstance(value, numbers.Integral) else list(value)
    if len(values) != n:
        raise ValueError(f"{name} must be one int or one per design ({n}), got {len(values)}")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            raise TypeError(f"{name} must hold ints, got {v!r}")
    return [int(v) for v in values]


def _as_design(d: RobotDesign | str) -> RobotDesign:
    if isinstance(d, RobotDesign):
        return d
    if isinstance(d, str):
        return RobotDesign.from_json(d)
    raise TypeError(f"designs must be RobotDesign or design JSON text, got {type(d).__name__}")


class EvaluationPool:
    """Evaluate designs in parallel and return one :class:`EvaluationResult` per design, in input order.

    ``evaluator(design, terrain, budget, seed) -> EvaluationResult`` must be picklable for the
    process and Ray backends (a :class:`~robonet.evaluation.ppo.PPOEvaluator` is). ``time_limit_s``
    bounds one evaluation's wall time; ``retry_failed`` makes archived failures count as misses.
    ``address`` joins an existing Ray cluster; ``ray_init_kwargs`` go to ``ray.init``.
    """

    def __init__(self, evaluator: Evaluator, backend: str = "process", num_workers: int | None = None, *,
                 archive: DesignArchive | None = None, time_limit_s: float | None = None, retry_failed: bool = False,
                 threads_per_worker: int = 1, grace_s: float = 10.0, max_retries: int = 1, address: str | None = None,
                 ray_init_kwargs: dict[str, Any] | None = None):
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
        self.tag = evaluator_tag(evaluator)
        if backend == "process" and num_workers is None:
            num_workers = max(1, len(os.sched_getaffinity(0)) // threads_per_worker)
        self.num_workers = 1 if backend == "serial" else num_workers
        options = dict(tag=self.tag, time_limit_s=time_limit_s, num_workers=num_workers, grace_s=grace_s,
                       threads_per_worker=threads_per_worker, max_retries=max_retries, address=address,
                       ray_init_kwargs=ray_init_kwargs)
        cls = {"serial": _SerialBackend, "process": _ProcessBackend, "ray": _RayBackend}[backend]
        self._backend = cls(evaluator, **options)
        if backend == "ray":
            self.num_workers = self._backend.num_workers
        self.last_stats = PoolStats()
        self.total_stats = PoolStats()

    def evaluate(self, designs: Sequence[RobotDesign | str], budgets: int | Sequence[int], *, terrain: str = "flat",
                 seed: int | Sequence[int] = 0) -> list[EvaluationResult]:
        """Evaluate each design with its budget (timesteps) on ``terrain``; duplicates are trained once."""
        start = time.perf_counter()
        designs = list(designs)
        if not isinstance(terrain, str):
            raise TypeError(f"terrain must be a terrain name (str), got {type(terrain).__name__}")
        budgets, seeds = _per_design(budgets, len(designs), "budgets"), _per_design(seed, len(designs), "seed")
        for b in budgets:
            if b < 1:
                raise ValueError(f"budgets must be positive timesteps, got {b}")
        stats = PoolStats(designs=len(designs))
        keys, done, jobs = [], {}, {}
        for d, budget, s in zip(designs, budgets, seeds):
            design = _as_design(d)
            text = design.to_json()
            key = (design_hash(text), terrain, budget)
            keys.append(key)
            if key in done or key in jobs:
                continue
            hit = None if self.archive is None else self.archive.lookup(text, terrain, budget, self.tag)
            if hit is not None and (hit.ok or not self.retry_failed):
                done[key] = hit
            else:
                jobs[key] = _Job(text, design.key, terrain, budget, s)
        fresh = set()

        def on_result(job: _Job, result: EvaluationResult) -> None:
            key = (design_hash(job.design_json), job.terrain, job.budget)
            if self.archive is not None:
                self.archive.add(result)
            done[key] = result
            fresh.add(key)
            stats.evaluated += 1
            stats.timesteps_spent += result.timesteps_spent

        # Longest budgets first: the batch finishes sooner when the big jobs do not start last.
        self._backend.run(sorted(jobs.values(), key=lambda j: -j.budget), on_result, stats)
        missing = [k for k in jobs if k not in done]
        if missing:  # a backend bug, not a design's fault: say so rather than drop designs
            raise RuntimeError(f"{len(missing)} evaluations returned no result")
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

    def close(self) -> None:
        self._backend.close()

    def __enter__(self) -> EvaluationPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"EvaluationPool(backend={self.backend_name!r}, num_workers={self.num_workers}, tag={self.tag!r})"
