"""Where evaluations run: the job record, running one job, and the serial and Ray backends.

A backend takes a list of :class:`Job` and calls ``on_result(job, result)`` once per job as
results arrive, in any order; the pool (:mod:`robonet.evaluation.pool`) decides what to run and
keeps the order. ``on_result`` may return more jobs (a :class:`~robonet.evaluation.pool.FollowUp`'s),
which the backend runs next, in the same call (:func:`queueing`). The process backend, with its
worker processes, is in :mod:`robonet.evaluation.workers`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from robonet.core import plugins
from robonet.envs.design import RobotDesign
from robonet.evaluation.result import EvaluationResult, evaluation_deadline

Evaluator = Callable[[RobotDesign, str, int, int], EvaluationResult]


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
class BatchProgress:
    """One :meth:`EvaluationPool.evaluate` call as it stands, for :attr:`EvaluationPool.on_progress`."""

    jobs: int                 # evaluations to train (archive hits excluded)
    timesteps: int            # their budgets, summed
    done: int = 0
    timesteps_done: int = 0   # budgets of the finished ones
    cache_hits: int = 0       # served from the archive
    last: EvaluationResult | None = None   # the result that just came in (None at the call's start)


@dataclass
class Job:
    """One evaluation to run: a design (as JSON), where, for how long, with which seed; and its tries so far."""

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


def worker_imports(jobs: list[Job], imports: tuple[str, ...], reruns_main: bool) -> tuple[str, ...]:
    """What a worker must import for ``jobs``: the pool's ``imports``, then the source of each job's terrain
    (:func:`robonet.core.plugins.source_of`). A terrain no worker process can import is one line, before any work."""
    from robonet.envs.terrains import TERRAINS, terrain_name

    sources = []
    for name in sorted({terrain_name(job.terrain) for job in jobs}):
        if name in TERRAINS:
            factory = TERRAINS.get(name)
            plugins.check_worker_importable(factory, f"terrain {name!r}", reruns_main=reruns_main)
            sources.append(plugins.source_of(factory))
    return tuple(plugins.merged(imports, sources))


def run_job(evaluator: Evaluator, job: Job, time_limit_s: float | None, tag: str) -> EvaluationResult:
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
OnResult = Callable[[Job, EvaluationResult], "list[Job] | None"]


def queueing(on_result: OnResult, pending: deque) -> Callable[[Job, EvaluationResult], None]:
    """``on_result`` whose returned jobs go to the front of ``pending``, in their order: they start on the
    next free worker, before the jobs already waiting."""
    def report(job: Job, result: EvaluationResult) -> None:
        more = on_result(job, result)
        if more:
            pending.extendleft(reversed(more))
    return report


class SerialBackend:
    """In this process, one after another; the time limit is cooperative (see ``check_deadline``)."""

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, **_: Any):
        self.evaluator, self.tag, self.time_limit_s = evaluator, tag, time_limit_s

    def set_evaluator(self, evaluator: Evaluator, tag: str) -> None:
        self.evaluator, self.tag = evaluator, tag

    def run(self, jobs: list[Job], on_result: OnResult, stats: PoolStats) -> None:
        pending = deque(jobs)
        report = queueing(on_result, pending)
        while pending:
            job = pending.popleft()
            report(job, run_job(self.evaluator, job, self.time_limit_s, self.tag))

    def close(self) -> None:
        pass


def _ray_task(evaluator: Evaluator, job: Job, time_limit_s: float | None, tag: str, threads: int,
              imports: tuple[str, ...] = ()) -> EvaluationResult:
    import torch

    torch.set_num_threads(threads)
    try:  # once per worker process: a second load of the same specs is a no-op
        plugins.load_entry_points()
        plugins.load(imports)
    except Exception as err:  # noqa: BLE001 - a failed result that says why, not a crashed task
        return job.blank(tag).failed(f"the Ray worker could not import the run's components: {err}")
    return run_job(evaluator, job, time_limit_s, tag)


def package_runtime_env(runtime_env: dict[str, Any] | None = None) -> dict[str, Any]:
    """``runtime_env`` plus this ``robonet`` package in its ``py_modules``: Ray ships the driver's copy to
    every worker of the job, so the nodes of an existing cluster need robonet's dependencies
    installed, not robonet itself (nor the same version of it)."""
    import robonet

    env = dict(runtime_env or {})
    package = os.path.dirname(os.path.abspath(robonet.__file__))
    modules = list(env.get("py_modules", []))
    if package not in modules:
        modules.append(package)
    env["py_modules"] = modules
    return env


class RayBackend:
    """Ray tasks, at most ``num_workers`` in flight; Ray itself retries a task whose worker died.

    With ``address`` (``"auto"``: the ``RAY_ADDRESS`` variable, else the cluster ``ray start``
    last started on this machine; or ``"HOST:PORT"``) the tasks run on that cluster, and the
    package reaches its workers through the job's ``runtime_env`` (:func:`package_runtime_env`).
    Without it, a local Ray instance of ``num_workers`` CPUs is started for the pool.
    """

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, num_workers: int | None,
                 threads_per_worker: int = 1, grace_s: float = 10.0, max_retries: int = 1, address: str | None = None,
                 ray_init_kwargs: dict[str, Any] | None = None, imports: tuple[str, ...] = (), **_: Any):
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is an optional extra
            raise ImportError("backend='ray' needs Ray: pip install 'robonet[ray]'") from exc
        self.ray, self.tag, self.time_limit_s, self.grace_s = ray, tag, time_limit_s, grace_s
        self.threads, self.imports = threads_per_worker, tuple(imports)
        self.owns_ray = not ray.is_initialized()
        if self.owns_ray:
            kwargs = {"include_dashboard": False, "log_to_driver": False, **(ray_init_kwargs or {})}
            if address is not None:
                kwargs["address"] = address
                kwargs["runtime_env"] = package_runtime_env(kwargs.get("runtime_env"))
            elif num_workers is not None:
                kwargs.setdefault("num_cpus", num_workers * threads_per_worker)
            ray.init(**kwargs)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.num_workers = num_workers or max(1, cpus // threads_per_worker)
        self.task = ray.remote(num_cpus=threads_per_worker, max_retries=max_retries, retry_exceptions=False)(_ray_task)
        self.evaluator_ref = ray.put(evaluator)
        self.in_flight: dict[Any, tuple[Job, float]] = {}

    def set_evaluator(self, evaluator: Evaluator, tag: str) -> None:
        """Evaluate with ``evaluator`` from now on: it goes into the object store once, every task reads it there."""
        self.evaluator_ref, self.tag = self.ray.put(evaluator), tag

    def run(self, jobs: list[Job], on_result: OnResult, stats: PoolStats) -> None:
        ray = self.ray
        self._cancel(self.in_flight)  # left over from a call that raised (e.g. Ctrl-C): stale
        imports = worker_imports(jobs, self.imports, reruns_main=False)
        pending, in_flight = deque(jobs), self.in_flight
        on_result = queueing(on_result, pending)
        hard_limit = None if self.time_limit_s is None else self.time_limit_s + self.grace_s
        while pending or in_flight:
            while pending and len(in_flight) < self.num_workers:
                job = pending.popleft()
                ref = self.task.remote(self.evaluator_ref, job, self.time_limit_s, self.tag, self.threads, imports)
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

    def _cancel(self, in_flight: dict[Any, tuple[Job, float]]) -> None:
        for ref in list(in_flight):
            try:
                self.ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or gone: nothing left to stop
                pass
        in_flight.clear()

    def close(self) -> None:
        if self.ray.is_initialized():
            self._cancel(self.in_flight)
            if self.owns_ray:
                self.ray.shutdown()
