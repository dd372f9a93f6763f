"""The outcome of evaluating one design: a plain, picklable record with a JSON form.

It crosses process boundaries (pool workers, Ray tasks), is stored row by row in the
:class:`~robonet.evaluation.archive.DesignArchive`, and is what the reward transforms turn into a
GFlowNet reward. It therefore holds lists of floats, never tensors (the optional policy weights
are the one exception, and they stay out of the JSON form).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

STATUSES = ("ok", "failed")
CURVE_FIELDS = ("timesteps", "returns", "distances", "episodes")


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _nan_if_none(x: Any) -> float:
    return float("nan") if x is None else float(x)


@dataclass
class EvaluationResult:
    """One evaluation of one design on one terrain for one budget.

    The learning curve has one point per collection batch in which at least one episode ended:
    ``timesteps`` (environment steps spent so far), ``returns`` and ``distances`` (mean return and
    mean forward distance in metres of the episodes that ended in that batch) and ``episodes``
    (how many ended). ``final_return``/``final_distance`` are NaN when the evaluation failed
    before any point was recorded. ``evaluator`` names the evaluator configuration (part of the
    cache key); ``cached`` is set on results served from the archive instead of being trained.
    """

    design_key: str
    design_json: str
    terrain: str
    budget: int
    seed: int
    timesteps: list[float] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    final_return: float = float("nan")
    final_distance: float = float("nan")
    timesteps_spent: int = 0
    wall_s: float = 0.0
    status: str = "ok"
    error: str = ""
    evaluator: str = ""
    cached: bool = False
    policy_state: dict[str, Any] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} is not allowed; use one of {STATUSES}")
        lengths = {name: len(getattr(self, name)) for name in CURVE_FIELDS}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"learning-curve lists must have equal lengths, got {lengths}")
        self.budget, self.seed, self.timesteps_spent = int(self.budget), int(self.seed), int(self.timesteps_spent)
        self.timesteps = [float(v) for v in self.timesteps]
        self.returns = [float(v) for v in self.returns]
        self.distances = [float(v) for v in self.distances]
        self.episodes = [int(v) for v in self.episodes]
        self.final_return, self.final_distance = float(self.final_return), float(self.final_distance)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    # -- failure handling ------------------------------------------------------------------
    def failed(self, error: str) -> EvaluationResult:
        """A copy marked failed (the partial curve is kept: it says how far training got)."""
        return dataclasses.replace(self, status="failed", error=str(error)[:2000] or "failed", policy_state=None)

    def check_finite(self) -> EvaluationResult:
        """Itself, or a failed copy when any curve value or final figure is not finite."""
        if not self.ok:
            return self
        values = [*self.timesteps, *self.returns, *self.distances]
        if not all(math.isfinite(v) for v in values):
            return self.failed("non-finite values in the learning curve")
        if self.returns and not (math.isfinite(self.final_return) and math.isfinite(self.final_distance)):
            return self.failed(f"non-finite final figures: return {self.final_return}, distance {self.final_distance}")
        return self

    # -- JSON form -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (NaN becomes None; the policy weights are left out)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "policy_state"}
        d["final_return"] = _finite_or_none(self.final_return)
        d["final_distance"] = _finite_or_none(self.final_distance)
        for name in ("timesteps", "returns", "distances"):
            d[name] = [_finite_or_none(v) for v in d[name]]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvaluationResult:
        names = {f.name for f in dataclasses.fields(cls)} - {"policy_state"}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown EvaluationResult fields {unknown}; allowed: {sorted(names)}")
        d = dict(d)
        for name in ("final_return", "final_distance"):
            if name in d:
                d[name] = _nan_if_none(d[name])
        for name in ("timesteps", "returns", "distances"):
            if name in d:
                d[name] = [_nan_if_none(v) for v in d[name]]
        return cls(**d)


def final_figures(timesteps: list[float], returns: list[float], distances: list[float], episodes: list[int],
                  budget: int, window: float = 0.1) -> tuple[float, float]:
    """Episode-weighted mean return and distance over the last ``window`` fraction of the budget.

    At least the last point is used, so a curve with few points still has final figures; a
    single noisy batch would make a poor summary of a policy's level.
    """
    if not timesteps:
        return float("nan"), float("nan")
    start = timesteps[-1] - window * budget
    idx = [i for i, t in enumerate(timesteps) if t >= start] or [len(timesteps) - 1]
    weights = [max(episodes[i], 1) for i in idx]
    total = sum(weights)
    ret = sum(returns[i] * w for i, w in zip(idx, weights)) / total
    dist = sum(distances[i] * w for i, w in zip(idx, weights)) / total
    return ret, dist


# -- cooperative time limits -----------------------------------------------------------------
class EvaluationTimeout(TimeoutError):
    """Raised inside an evaluation that has run past the pool's time limit."""


_DEADLINE: contextvars.ContextVar[tuple[float, float] | None] = contextvars.ContextVar("robonet_deadline",
                                                                                       default=None)


@contextlib.contextmanager
def evaluation_deadline(seconds: float | None):
    """Give the evaluations run inside this block ``seconds`` of wall time (None: no limit).

    Evaluators call :func:`check_deadline` between collection batches; the process and Ray
    backends also kill a job that overruns the limit by more than a grace period.
    """
    if seconds is not None and not seconds > 0:
        raise ValueError(f"time limit must be a positive number of seconds or None, got {seconds!r}")
    token = _DEADLINE.set(None if seconds is None else (time.monotonic() + seconds, seconds))
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def check_deadline() -> None:
    """Raise :class:`EvaluationTimeout` when the current evaluation is past its time limit."""
    deadline = _DEADLINE.get()
    if deadline is not None and time.monotonic() > deadline[0]:
        raise EvaluationTimeout(f"timeout: exceeded the time limit of {deadline[1]:g} s")
