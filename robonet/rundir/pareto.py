"""The cost trade-off of a run: every candidate it evaluated, its return and distance against its design cost.

A design's cost (:func:`robonet.rewards.design_cost`, the sum of its links' cost codes) is what the
paper's cost-aware sampling charges for, so a run's candidates are a trade-off between cost and
what they reached: a design is on the *Pareto front* when no other candidate is at most as costly
and walks at least as well, one of the two strictly. The points come from the run's archive (the
candidate rows, ``run_id`` ``seed<N>``: each evaluated within its own candidate budget, as the search
saw it, the final on-policy batch's and the second look's included; not the final K-trainings), one per
distinct design: its mean over its rows. Read only; nothing in the run changes.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from robonet.envs.design import RobotDesign, design_cost
from robonet.evaluation.archive import read_results
from robonet.rundir.records import read_summary


@dataclass(frozen=True)
class CandidatePoint:
    """One distinct design the run evaluated as a candidate: its cost, mean return and mean forward distance."""

    key: str
    design: RobotDesign
    cost: float
    ret: float
    distance: float
    evaluations: int


def candidate_points(run_dir: str | Path) -> list[CandidatePoint]:
    """Every distinct candidate design in the run's ``archive.sqlite`` whose evaluation succeeded, cheapest first."""
    run_dir = Path(run_dir)
    path = run_dir / "archive.sqlite"
    if not path.is_file():
        raise FileNotFoundError(f"no archive.sqlite in {run_dir}: the cost trade-off needs the run's evaluations")
    seed = read_summary(run_dir).get("seed") if (run_dir / "summary.json").is_file() else None
    by_design: dict[str, list] = {}
    for run_id, r in read_results(path, status="ok", with_run_id=True):
        if _is_candidate_row(run_id, seed) and math.isfinite(r.final_return):
            by_design.setdefault(r.design_json, []).append(r)
    points = []
    for design_json, results in by_design.items():
        design = RobotDesign.from_json(design_json)
        distances = [r.final_distance for r in results if math.isfinite(r.final_distance)]
        points.append(CandidatePoint(design.key, design, design_cost(design),
                                     statistics.fmean(r.final_return for r in results),
                                     statistics.fmean(distances) if distances else math.nan, len(results)))
    return sorted(points, key=lambda p: (p.cost, -p.ret))


def _is_candidate_row(run_id: str, seed: int | None) -> bool:
    """A row evaluated at a candidate budget: the search's (``seed<N>``), the final on-policy batch's
    (``-final-batch``) and the second look's (``-second-look``); not a final K-training (``-final``)."""
    own = run_id == f"seed{seed}" or run_id.startswith(f"seed{seed}-") if seed is not None else True
    return own and not run_id.endswith("-final")


def pareto_front(points: Sequence[CandidatePoint], measure: str = "ret") -> list[CandidatePoint]:
    """The points no other point dominates (cost no higher, ``measure`` no lower, one strictly), cheapest first.

    Of designs equal in both, the first (by key) stands for them. ``measure`` is ``"ret"`` or ``"distance"``.
    """
    front, best = [], -math.inf
    for p in sorted(points, key=lambda p: (p.cost, -getattr(p, measure), p.key)):
        value = getattr(p, measure)
        if math.isfinite(value) and value > best:   # cheaper ones all did worse: p is not dominated
            front.append(p)
            best = value
    return front


def front_text(points: Sequence[CandidatePoint], measure: str = "ret") -> str:
    """One line: the front's size and its (cost, value) steps."""
    front = pareto_front(points, measure)
    unit = " m" if measure == "distance" else ""
    steps = ", ".join(f"cost {p.cost:g} → {getattr(p, measure):.{2 if unit else 1}f}{unit}" for p in front)
    what = "distance" if measure == "distance" else "return"
    return f"Pareto front of {what} against design cost: {len(front)} of {len(points)} candidates: {steps or 'none'}"


def plot_tradeoff(ax_return, ax_distance, points: Sequence[CandidatePoint], label: str | None = None,
                  color=None, faint: bool = True) -> None:
    """Every candidate (faint) and the Pareto front (a marked step line) on two axes: return and distance."""
    for ax, measure, ylabel in ((ax_return, "ret", "candidate return"),
                                (ax_distance, "distance", "candidate forward distance (m)")):
        if ax is None:
            continue
        ax.scatter([p.cost for p in points], [getattr(p, measure) for p in points], s=12, alpha=0.3 if faint else 0.6,
                   color=color or "0.5", label=None if label else "candidates")
        front = pareto_front(points, measure)
        ax.step([p.cost for p in front], [getattr(p, measure) for p in front], where="post", marker="o",
                color=color or "tab:red", label=label or "Pareto front")
        ax.set_xlabel("design cost (sum of the links' cost codes)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
