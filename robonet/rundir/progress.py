"""Progress a user can plan by: a co-design run's plan at its start, its wall time once measured, and
the state of the iteration in flight.

A paper-scale recipe spends its first half hour inside iteration 1, where an iteration counter
alone shows no sign of life. :class:`RunProgress` follows the evaluation pool instead
(:attr:`~robonet.evaluation.pool.EvaluationPool.on_progress`): each finished evaluation updates
the bar with the evaluations done of the batch, the timesteps done of the batch's, and the ETAs
of the iteration and of the run. The throughput is measured, not guessed: timesteps per second of
evaluation wall time per worker, from every evaluation trained so far. The first one also prints
an estimate of the whole run's wall time on this machine (and the plan line before it gives the
timesteps the recipe asks for), so that nobody starts a 200-hour run by mistake.
``generator.progress: false`` silences all of it.
"""

from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:   # a type only: the command line imports this module before it needs torch
    from robonet.evaluation.backends import BatchProgress


def duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _steps(n: float) -> str:
    for unit, size in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= size:
            return f"{n / size:.3g}{unit}"
    return f"{n:.0f}"


class RunProgress:
    """The plan, the measured estimate and the in-iteration bar text of one co-design run.

    Args:
        iterations: generator iterations in all; ``done`` of them are done (a resumed run).
        batch_size: candidates per iteration.
        min_budget, max_budget: the smallest and largest candidate budget the budget rule gives
            (``max_budget`` may be ``None``: no cap known).
        final_budget: K, each final design's training (0: none); ``top_k`` of them.
        workers: evaluations that run at once.
        write: where the plan and the estimate go (one line each).
    """

    def __init__(self, *, iterations: int, batch_size: int, min_budget: int, max_budget: int | None,
                 final_budget: int, top_k: int, workers: int, done: int = 0,
                 write: Callable[[str], None] | None = None):
        self.iterations, self.batch_size, self.done = iterations, batch_size, done
        self.min_budget, self.max_budget = min_budget, max_budget
        self.final_budget, self.top_k, self.workers = final_budget, top_k, max(1, workers)
        self.write = write or (lambda line: print(line, file=sys.stderr, flush=True))
        self.trained_steps, self.trained_wall = 0, 0.0      # over fresh evaluations, for the throughput
        self.batch_steps: list[int] = []                    # timesteps each batch trained (hits excluded)
        self.estimated = False

    # -- the plan ----------------------------------------------------------------------------------
    @property
    def final_timesteps(self) -> int:
        return self.final_budget * self.top_k

    def plan_line(self) -> str:
        left = self.iterations - self.done
        evaluations = left * self.batch_size
        high = f"{_steps(evaluations * self.max_budget)}" if self.max_budget is not None else "?"
        final = f" + final {self.top_k} x {_steps(self.final_budget)} = {_steps(self.final_timesteps)}" \
            if self.final_budget else ""
        return (f"plan: {left} iterations x {self.batch_size} candidates, {_steps(self.min_budget)}-"
                f"{_steps(self.max_budget) if self.max_budget is not None else '?'} timesteps each: "
                f"{_steps(evaluations * self.min_budget)}-{high} candidate timesteps (archive hits cost none)"
                f"{final}, on {self.workers} worker{'s' if self.workers != 1 else ''}; the wall time follows "
                f"from the first evaluation")

    # -- measurements ------------------------------------------------------------------------------
    @property
    def rate(self) -> float:
        """Timesteps per second of one worker, over every evaluation trained so far (NaN before the first)."""
        return self.trained_steps / self.trained_wall if self.trained_wall > 0 else math.nan

    def _seconds(self, timesteps: float, parallel: int) -> float:
        return timesteps / (self.rate * max(1, min(self.workers, parallel)))

    def run_seconds_left(self, batch: BatchProgress | None) -> float:
        """The run's remaining wall time: this batch's rest, the iterations after it at the mean batch's
        timesteps so far (or the mid budget before any batch is done), then the final stage."""
        rest = 0.0
        if batch is not None:
            rest += self._seconds(batch.timesteps - batch.timesteps_done, batch.jobs - batch.done)
        per_batch = (sum(self.batch_steps) / len(self.batch_steps) if self.batch_steps else
                     batch.timesteps if batch is not None else self.batch_size * self.min_budget)
        later = self.iterations - self.done - (1 if batch is not None else 0)
        rest += max(0, later) * self._seconds(per_batch, self.batch_size)
        if self.final_budget:
            rest += math.ceil(self.top_k / self.workers) * self.final_budget / self.rate
        return rest

    # -- events ------------------------------------------------------------------------------------
    def __call__(self, batch: BatchProgress) -> str:
        """A pool event: record it and return the bar's text for the iteration in flight."""
        r = batch.last
        if r is not None and not r.cached and r.wall_s and r.timesteps_spent:
            self.trained_steps += r.timesteps_spent
            self.trained_wall += r.wall_s
            if not self.estimated:
                self.estimated = True
                self.write(self.estimate_line(batch))
        if batch.jobs and batch.done == batch.jobs:
            self.batch_steps.append(batch.timesteps)
        text = f"evals {batch.done}/{batch.jobs}"
        if batch.cache_hits:
            text += f" (+{batch.cache_hits} hits)"
        text += f", {_steps(batch.timesteps_done)}/{_steps(batch.timesteps)} steps"
        if math.isfinite(self.rate) and batch.done < batch.jobs:
            left = self._seconds(batch.timesteps - batch.timesteps_done, batch.jobs - batch.done)
            text += f", iteration ETA {duration(left)}"
        if math.isfinite(self.rate):
            text += f", run ETA {duration(self.run_seconds_left(batch))}"
        return text

    def iteration_done(self) -> None:
        self.done += 1

    def estimate_line(self, batch: BatchProgress) -> str:
        per_batch = batch.timesteps
        total = (self.iterations - self.done) * per_batch + self.final_timesteps
        return (f"estimate: {self.rate:,.0f} timesteps/s per worker (measured on the first evaluation); "
                f"{self.iterations - self.done} iterations at this batch's {_steps(per_batch)} timesteps"
                f"{' + the final stage' if self.final_budget else ''} = {_steps(total)} timesteps: about "
                f"{duration(self.run_seconds_left(batch))} on {self.workers} worker{'s' if self.workers != 1 else ''}")

    def final_line(self, designs: int) -> str:
        when = f": about {duration(math.ceil(designs / self.workers) * self.final_budget / self.rate)}" \
            if math.isfinite(self.rate) else ""
        return f"final stage: training {designs} design{'s' if designs != 1 else ''} for {_steps(self.final_budget)} timesteps each{when}"


class _LineTracker:
    """stderr, noting whether its last write left a line open (a progress bar's ``\\r...`` without ``\\n``)."""

    def __init__(self, stream):
        self._stream = stream
        self.open = False

    def write(self, text: str) -> int:
        if text:
            self.open = not text.endswith("\n")
        return self._stream.write(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def tracking_stderr():
    """Within: ``sys.stderr`` remembers an open line, so that :func:`end_partial_line` can close it."""
    tracker = _LineTracker(sys.stderr)
    sys.stderr = tracker
    try:
        yield tracker
    finally:
        if sys.stderr is tracker:
            sys.stderr = tracker._stream


def end_partial_line() -> None:
    """End the half line a progress bar left on stderr, so the message that follows starts a line of its own."""
    if isinstance(sys.stderr, _LineTracker) and sys.stderr.open:
        sys.stderr.write("\n")
