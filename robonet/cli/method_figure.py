"""The study's figure: per terrain, how each method's search went and what its best designs returned.

``robonet compare RUN_DIR ... --by-terrain --plot FILE.png`` draws one row per terrain with two
panels. Left: each method's best candidate return so far (the best return any candidate reached
within its own search budget), mean ± standard error over seeds at each iteration, against the
candidate timesteps spent by then (mean over seeds): how fast a search finds good candidates per
simulation sample, the paper's best-so-far figures. Right: the quantity of Table I, each seed's
best finally trained design (a dot per seed) and the method's mean ± standard error (a bar), so
the spread behind every mean is in view. A hand-made design trained with ``robonet train-design``
has no search and appears on the right only.

Where the runs measured their designs' quality (``summary.json``'s ``design_quality``), the right
panel shows it instead of the best single training. Where they also measured the best-so-far design's
quality part-way (``final.efficiency_points``), a third panel is the **sample-efficiency** figure:
the quality of the best design found so far against the candidate timesteps spent (mean ± s.e.
over seeds, the final design quality at 100 %), with a hand-made design's quality as a line.

Methods, terrains and seeds are read as :mod:`robonet.cli.method_table` reads them, so the figure and
the table always show the same runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from robonet.cli.method_table import StudyRun, read_study_run
from robonet.core.plotting import pyplot
from robonet.core.stats import mean_se
from robonet.rundir.records import read_metrics, read_summary


@dataclass(frozen=True)
class MethodCurve:
    """One method's best-so-far curve on one terrain, pooled over its seeds iteration by iteration.

    Args:
        timesteps: candidate timesteps spent by each iteration, mean over the seeds.
        mean: the best candidate return so far at each iteration, mean over the seeds.
        se: its standard error (NaN with one seed).
        seeds: how many seeds the curve pools; iterations past the shortest seed's last are left out.
    """

    timesteps: list[float]
    mean: list[float]
    se: list[float]
    seeds: int


def method_curves(runs: Sequence[StudyRun]) -> dict[tuple[str, str], MethodCurve]:
    """(terrain, method) → the pooled best-so-far curve of the runs that have a ``metrics.csv``."""
    grouped: dict[tuple[str, str], list[list[dict[str, float]]]] = {}
    for run in runs:
        if (run.path / "metrics.csv").is_file():
            grouped.setdefault((run.terrain, run.method), []).append(read_metrics(run.path))
    curves = {}
    for key, seeds in grouped.items():
        length = min(len(rows) for rows in seeds)
        steps, means, ses = [], [], []
        for i in range(length):
            steps.append(mean_se([rows[i].get("timesteps_spent", math.nan) for rows in seeds])[0])
            m, se = mean_se([rows[i].get("best_return_so_far", math.nan) for rows in seeds])
            means.append(m)
            ses.append(se)
        curves[key] = MethodCurve(steps, means, ses, len(seeds))
    return curves


def efficiency_curves(runs: Sequence[StudyRun]) -> dict[tuple[str, str], MethodCurve]:
    """(terrain, method) → the quality of the best design so far at each measured share of the search,
    pooled over the runs that measured the same shares (``sample_efficiency`` and ``design_quality``)."""
    grouped: dict[tuple[str, str], list[list[tuple[float, float]]]] = {}
    for run in runs:
        if not (run.path / "summary.json").is_file() or not math.isfinite(run.quality):
            continue
        s = read_summary(run.path)
        points = [(p["timesteps"], p["quality"]["return_mean"]) for p in s.get("sample_efficiency") or []
                  if p.get("quality", {}).get("return_mean") is not None]
        if points:
            grouped.setdefault((run.terrain, run.method), []).append(
                [*points, (float(s.get("candidate_timesteps", math.nan)), run.quality)])
    curves = {}
    for key, seeds in grouped.items():
        length = min(len(p) for p in seeds)
        steps = [mean_se([p[i][0] for p in seeds])[0] for i in range(length)]
        pooled = [mean_se([p[i][1] for p in seeds]) for i in range(length)]
        curves[key] = MethodCurve(steps, [m for m, _ in pooled], [e for _, e in pooled], len(seeds))
    return curves


def _band(ax, curve: MethodCurve, colour, label: str) -> None:
    low = [y - (s if math.isfinite(s) else 0.0) for y, s in zip(curve.mean, curve.se)]
    high = [y + (s if math.isfinite(s) else 0.0) for y, s in zip(curve.mean, curve.se)]
    ax.plot(curve.timesteps, curve.mean, color=colour, label=label, marker="o" if len(curve.mean) < 6 else None)
    ax.fill_between(curve.timesteps, low, high, color=colour, alpha=0.2, linewidth=0)


def plot_methods(run_dirs: Sequence[str | Path], out: str | Path) -> Path:
    """Draw the figure (see the module's docstring) of ``run_dirs`` to the PNG ``out``."""
    runs = [read_study_run(r) for r in {Path(r).resolve(): Path(r) for r in run_dirs}.values()]
    methods = list(dict.fromkeys(r.method for r in runs))
    terrains = list(dict.fromkeys(r.terrain for r in runs))
    curves, efficiency = method_curves(runs), efficiency_curves(runs)
    plt = pyplot()
    colour = {m: plt.cm.tab10.colors[i % 10] for i, m in enumerate(methods)}
    panels = 3 if efficiency else 2
    fig, axes = plt.subplots(len(terrains), panels, figsize=(5.5 * panels, 3.6 * len(terrains)), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 2, 3][:panels]})
    for row, terrain in zip(axes, terrains):
        search, final = row[0], row[1]
        for m in methods:
            curve = curves.get((terrain, m))
            if curve is not None:
                _band(search, curve, colour[m], f"{m} (n={curve.seeds})")
        search.set_title(f"{terrain}: the search", fontsize=10)
        search.set_xlabel("candidate timesteps spent (mean over seeds)")
        search.set_ylabel("best candidate return so far")
        if search.lines:
            search.legend(fontsize=8)
        quality = any(math.isfinite(r.quality) for r in runs if r.terrain == terrain)
        for x, m in enumerate(methods):
            cell = [r.quality if quality else r.best_return for r in runs if r.method == m and r.terrain == terrain]
            cell = [c for c in cell if math.isfinite(c)]
            if not cell:
                continue
            final.scatter([x + 0.12] * len(cell), cell, color=colour[m], s=14, zorder=3)
            mean, se = mean_se(cell)
            final.errorbar([x - 0.12], [mean], yerr=[[se if math.isfinite(se) else 0.0]] * 2, fmt="s",
                           color=colour[m], capsize=4, zorder=3)
        final.set_xticks(range(len(methods)), methods, rotation=20, fontsize=8)
        final.set_title(f"{terrain}: {'design quality' if quality else 'best design after the final training'}",
                        fontsize=10)
        final.set_ylabel("return (dots: seeds; bar: mean ± s.e.)")
        if panels == 3:
            ax = row[2]
            for m in methods:
                curve = efficiency.get((terrain, m))
                if curve is not None:
                    _band(ax, curve, colour[m], f"{m} (n={curve.seeds})")
                elif not any(r.path.joinpath("summary.json").is_file() for r in runs if r.method == m) and quality:
                    hand = [r.quality for r in runs if r.method == m and r.terrain == terrain
                            and math.isfinite(r.quality)]
                    if hand:   # a hand-made design: its quality, whatever the search spends
                        ax.axhline(mean_se(hand)[0], color=colour[m], linestyle="--", label=f"{m} (design)")
            ax.set_title(f"{terrain}: sample efficiency", fontsize=10)
            ax.set_xlabel("candidate timesteps spent (mean over seeds)")
            ax.set_ylabel("design quality of the best so far")
            if ax.lines:
                ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)
