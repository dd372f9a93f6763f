"""The process backend: spawned worker processes that live across batches, one job each at a time.

Workers are started with the ``spawn`` method (a clean interpreter: no copied torch or MuJoCo
state), which costs seconds of imports, so they are kept for the pool's life. Two rules keep a
run's stop in the parent's hands:

- **Signals.** A worker ignores SIGINT: Ctrl-C reaches the whole process group, and the parent
  alone decides how the run stops (it kills busy workers, whose results would be stale, and
  prints one line). SIGINT is blocked in the parent while a worker is spawned, so the worker
  never sees one before it has set that up.
- **Orphans.** A worker watches its parent (a thread polling ``os.getppid()``) and exits within
  about half a second of the parent's death, however the parent died (``kill -9`` included).

Both are set up by :func:`robonet.core.worker_boot.worker_entry`, the worker's first code, before
its slow imports.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
from collections import deque
from multiprocessing.connection import wait as mp_wait
from typing import Any

from robonet.core.worker_boot import worker_entry
from robonet.evaluation.backends import Evaluator, Job, OnResult, PoolStats, queueing, run_job, worker_imports

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@contextlib.contextmanager
def _spawn_env(threads: int):
    """Spawned children inherit the environment and the signal mask at start: ``threads`` BLAS/OpenMP
    threads, and SIGINT blocked until the worker has chosen to ignore it."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: str(threads) for k in _THREAD_VARS})
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a Ctrl-C that came meanwhile is raised here


@contextlib.contextmanager
def _main_without_a_file():
    """A ``__main__`` whose ``__file__`` is no file (``python - <<EOF`` sets ``'<stdin>'``) is hidden from
    the spawn, which would otherwise try to run that path again in the child and die."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    hide = isinstance(path, str) and getattr(main, "__spec__", None) is None and not os.path.isfile(path)
    if hide:
        del main.__file__
    try:
        yield
    finally:
        if hide:
            main.__file__ = path


def serve(conn, payload: bytes, threads: int, time_limit_s: float | None, tag: str,
          problem: str | None = None) -> None:
    """A worker's life after :func:`~robonet.core.worker_boot.worker_entry`: take jobs, send results, until told to stop.

    ``problem``: why this worker cannot evaluate (its imports failed); every job fails with it.
    """
    import torch
    from absl import logging as absl_logging

    torch.set_num_threads(threads)
    # dm_control routes MuJoCo's warnings to absl: an unstable candidate would print hundreds of
    # "Nan, Inf or huge value" lines. The env detects and records those blow-ups itself.
    absl_logging.set_verbosity(absl_logging.ERROR)
    evaluator, problem = _unpickled(payload, problem)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if job is None:
            return
        if isinstance(job, tuple):  # ("evaluator", payload, tag): the pool's evaluator changed (new weights)
            evaluator, problem = _unpickled(job[1], problem)
            tag = job[2]
            continue
        try:
            conn.send("started")  # the parent's hard time limit runs from here, not from the (slow) spawn
            conn.send(run_job(evaluator, job, time_limit_s, tag) if problem is None else job.blank(tag).failed(problem))
        except (BrokenPipeError, OSError):  # the parent died while we worked: nobody to report to
            return


def _unpickled(payload: bytes, problem: str | None):
    if problem is not None:
        return None, problem
    try:
        return pickle.loads(payload), None
    except Exception as err:  # noqa: BLE001 - e.g. a class of the parent's __main__: fail the jobs, say why
        return None, (f"the evaluation worker could not rebuild the evaluator ({type(err).__name__}: {err}); define "
                      f"its classes in a module or .py file named in the recipe's imports: (or --import)")


class _Worker:
    def __init__(self, ctx, payload: bytes, threads: int, time_limit_s: float | None, tag: str,
                 imports: tuple[str, ...] = ()):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=worker_entry, daemon=True, name="robonet-eval-worker",
                                args=(child, payload, threads, time_limit_s, tag, os.getpid(), imports,
                                      f"{__name__}:serve"))
        self.job: Job | None = None
        self.started: float | None = None  # when the worker began the job (None: not yet)
        self.version = 0                   # which of the backend's evaluators the worker holds
        try:
            with _spawn_env(threads), _main_without_a_file():
                self.proc.start()
        finally:
            child.close()

    def stop(self, force: bool = False) -> None:
        """Ask an idle worker to leave (``force``: kill it at once, e.g. when it is busy with a stale job)."""
        if not force and self.proc.is_alive():
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()
        self.conn.close()


def _pickled(evaluator: Evaluator) -> bytes:
    try:  # fail here, in the caller, if the evaluator cannot travel to a spawned worker
        return pickle.dumps(evaluator)
    except (pickle.PicklingError, AttributeError, TypeError) as exc:
        raise TypeError(f"evaluator {evaluator!r} is not picklable ({exc}); the process backend needs a "
                        "top-level function or class instance") from None


class ProcessBackend:
    """Spawned worker processes that live across batches (their imports cost seconds), one job each at a time."""

    def __init__(self, evaluator: Evaluator, tag: str, time_limit_s: float | None, num_workers: int,
                 threads_per_worker: int = 1, grace_s: float = 10.0, max_retries: int = 1,
                 imports: tuple[str, ...] = (), **_: Any):
        self.payload, self.version = _pickled(evaluator), 0
        self.imports = self.worker_imports = tuple(imports)   # the pool's; then with the jobs' terrains
        self.tag, self.time_limit_s, self.num_workers = tag, time_limit_s, num_workers
        self.threads, self.grace_s, self.max_retries = threads_per_worker, grace_s, max_retries
        self.ctx = mp.get_context("spawn")
        self.workers: list[_Worker] = []

    def set_evaluator(self, evaluator: Evaluator, tag: str) -> None:
        """Evaluate with ``evaluator`` from now on; each worker gets it with its next job (once per change)."""
        self.payload, self.tag, self.version = _pickled(evaluator), tag, self.version + 1

    def pids(self) -> list[int]:
        """The worker processes' ids (for monitoring, and for tests that check none is left behind)."""
        return [w.proc.pid for w in self.workers if w.proc.pid is not None]

    def _idle_worker(self) -> _Worker | None:
        for w in list(self.workers):
            if w.job is None and not w.proc.is_alive():  # died between jobs: replace it, no job was lost
                self._retire(w, force=True)
        for w in self.workers:
            if w.job is None:
                return w
        if len(self.workers) < self.num_workers:
            self.workers.append(_Worker(self.ctx, self.payload, self.threads, self.time_limit_s, self.tag,
                                        self.worker_imports))
            self.workers[-1].version = self.version
            return self.workers[-1]
        return None

    def _retire(self, worker: _Worker, force: bool) -> None:
        worker.stop(force=force)
        self.workers.remove(worker)

    def run(self, jobs: list[Job], on_result: OnResult, stats: PoolStats) -> None:
        for w in list(self.workers):  # still busy with a call that raised (e.g. Ctrl-C): its results are stale
            if w.job is not None:
                self._retire(w, force=True)
        needed = worker_imports(jobs, self.worker_imports, reruns_main=True)
        if needed != self.worker_imports:  # a terrain from a module the running workers have not imported
            for w in [w for w in self.workers if w.job is None]:
                self._retire(w, force=False)
            self.worker_imports = needed
        pending = deque(jobs)
        on_result = queueing(on_result, pending)
        hard_limit = None if self.time_limit_s is None else self.time_limit_s + self.grace_s
        while pending or any(w.job for w in self.workers):
            while pending and (worker := self._idle_worker()) is not None:
                worker.job, worker.started = pending.popleft(), None
                with contextlib.suppress(OSError):  # a dead worker shows up below, and the job is retried
                    if worker.version != self.version:
                        worker.conn.send(("evaluator", self.payload, self.tag))
                        worker.version = self.version
                    worker.conn.send(worker.job)
            busy = [w for w in self.workers if w.job is not None]
            timeout = 1.0
            running = [w.started for w in busy if w.started is not None]
            if hard_limit is not None and running:
                timeout = min(timeout, max(0.0, min(running) + hard_limit - time.monotonic()) + 0.05)
            mp_wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=timeout)
            for w in busy:
                self._collect(w, on_result, stats, pending, hard_limit)

    def _collect(self, w: _Worker, on_result: OnResult, stats: PoolStats, pending: deque, hard_limit: float | None):
        """Take a busy worker's news: a result, its start, its death (retry or fail) or its overrun (kill)."""
        job, result, gone = w.job, None, False
        try:
            while result is None and w.conn.poll():
                msg = w.conn.recv()
                if msg == "started":
                    w.started = time.monotonic()
                else:
                    result = msg
        except (EOFError, OSError):
            # The worker's end of the pipe is closed: it is dead or dying. A process that is still
            # being torn down (a loaded host can take seconds to reap one) must not reach the hard
            # time limit below and be reported as a timeout.
            gone = True
        if result is not None:
            w.job = None
            on_result(job, result)
        elif gone or not w.proc.is_alive() or w.conn.closed:
            self._retire(w, force=True)  # kills what is left of it and reaps it, so that its exit code is known
            code = w.proc.exitcode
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
        """Stop every worker: idle ones are asked to leave, busy ones (a call that raised) are killed at once."""
        for w in list(self.workers):
            self._retire(w, force=w.job is not None)
