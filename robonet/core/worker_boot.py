"""The first code a fresh evaluation worker process runs: set its signals, watch its parent, then import.

A spawned worker (:mod:`robonet.evaluation.workers`) spends seconds importing torch, TorchRL and
MuJoCo before it can train anything. Its entry point lives here, in :mod:`robonet.core`, which imports
nothing heavy (not even :mod:`robonet.evaluation`, whose package imports all of that), so that
before those seconds the worker already

- ignores SIGINT (Ctrl-C reaches the whole process group; the parent decides how a run stops),
- and watches its parent: once the parent is gone (``kill -9`` included: the worker is
  re-parented and ``os.getppid()`` changes) it exits within :data:`PARENT_POLL_S` seconds.

Then it imports the user's components (:mod:`robonet.core.plugins`: the installed plugins and the
parent's imports) before it unpickles its evaluator; a failure there fails each job with that
line instead of killing the worker.
"""

from __future__ import annotations

import os
import signal
import threading
import time

PARENT_POLL_S = 0.5


def exit_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Start a daemon thread that ends this process soon after ``parent_pid`` stops being its parent."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(0)  # nobody is left to report to; a result now would be lost anyway

    thread = threading.Thread(target=watch, name="robonet-parent-watch", daemon=True)
    thread.start()
    return thread


def worker_entry(conn, payload: bytes, threads: int, time_limit_s: float | None, tag: str, parent_pid: int,
                 imports: tuple[str, ...] = (), serve: str = "robonet.evaluation.workers:serve") -> None:
    """``multiprocessing`` target of an evaluation worker (see :class:`robonet.evaluation.workers.ProcessBackend`).

    ``serve`` names (``module:function``) the worker's life after the boot; the parent says which, so
    that this module knows nothing of the evaluation code it hands over to.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGINT was blocked while the parent spawned us (the mask is inherited): one that came in the
    # meantime is pending, and is discarded now that it is ignored.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    exit_with_parent(parent_pid)
    from robonet.core import plugins

    problem = None
    try:
        plugins.load_entry_points()
        plugins.load(imports)
    except Exception as err:  # noqa: BLE001 - reported with every job, never a dead worker
        problem = f"the evaluation worker could not import the run's components: {' '.join(str(err).split())}"
    import importlib

    module, _, function = serve.partition(":")
    getattr(importlib.import_module(module), function)(conn, payload, threads, time_limit_s, tag, problem)
