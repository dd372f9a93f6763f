"""Methods against terrains, read back from run directories: the layout of the paper's Table I.

``robonet compare RUN_DIR ... --by-terrain`` puts every method in a row and every terrain in a
column group: the best finally trained design's return and forward distance (mean ± standard
error over seeds), the number of seeds, the timesteps a run spent (mean over seeds) and the
longest run's wall time in minutes (a study's time budget is per run). With ``--reference METHOD``
a second table says, per terrain, how far the reference is from every other method: the
difference of the means, its pooled standard error ``sqrt(se_a² + se_b²)``, their ratio, and
seed-for-seed wins over the seeds both methods ran.

A run's *method* is the name of the directory that holds its seeds with the terrain's name taken
out, so ``runs/flat-robonet/seed0`` and ``runs/incline-robonet/seed3`` are both ``robonet``, and
``runs/robonet/flat/seed0`` is too (when the parent's name is only the terrain, its parent names
the method). Its terrain and seed are read from the run (``config.yaml`` of a co-design run,
``result.json`` of a ``robonet train-design`` output), never from the path.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from robonet.cli.report import run_figures, table_lines
from robonet.core.stats import format_mean_se, mean_se, welch
from robonet.envs.terrains import terrain_key, terrain_name
from robonet.rundir import checks


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: where it is, what it is, and the figures the tables pool."""

    path: Path
    method: str
    terrain: str
    seed: int
    best_return: float
    best_distance: float
    timesteps: float
    wall_s: float
    quality: float = math.nan            # the design quality (mean over K-trainings that chose nothing), if measured
    quality_distance: float = math.nan


def read_study_run(run_dir: str | Path) -> StudyRun:
    """A run directory as a :class:`StudyRun`; a directory that cannot say its terrain or seed is one
    ``ValueError`` line naming it."""
    run_dir = Path(run_dir)
    figures = run_figures(run_dir)
    if (run_dir / "summary.json").is_file():
        config_path = run_dir / "config.yaml"
        if not config_path.is_file():
            raise ValueError(f"run {str(run_dir)!r} has no config.yaml, so its terrain and seed are unknown")
        config = checks.read_yaml(config_path, "run config")
        terrain = dict(config.get("terrain") or {}) if isinstance(config, dict) else {}
        if "name" not in terrain or "seed" not in config:
            raise ValueError(f"run config {str(config_path)!r} names no terrain or no seed")
        name = terrain.pop("name")
        key, seed = terrain_key(name, terrain), config["seed"]
    else:
        name = "result.json" if (run_dir / "result.json").is_file() else "quality.json"
        result = checks.read_json(run_dir / name, name[:-5])
        key, seed = result["terrain"], result["seed"]
    return StudyRun(run_dir, method_name(run_dir, key), key, int(seed), figures["return"], figures["distance"],
                    figures["timesteps"], figures["wall_s"], figures["quality"], figures["quality_distance"])


def method_name(run_dir: Path, terrain: str) -> str:
    """The run's parent directory name without the terrain's name in it (see the module's docstring)."""
    name = terrain_name(terrain)
    for folder in (run_dir.resolve().parent, run_dir.resolve().parent.parent):
        tokens = [t for t in re.split(r"[-_]", folder.name) if t and t != name]
        if tokens:
            return "-".join(tokens)
    return run_dir.resolve().parent.name


def method_table(run_dirs: Sequence[str | Path], reference: str | None = None, markdown: bool = False) -> str:
    """The method × terrain table of ``run_dirs`` and, with ``reference``, its comparisons."""
    runs = [read_study_run(r) for r in {Path(r).resolve(): Path(r) for r in run_dirs}.values()]
    methods = list(dict.fromkeys(r.method for r in runs))
    terrains = list(dict.fromkeys(r.terrain for r in runs))
    if reference is not None and reference not in methods:
        raise ValueError(f"--reference {reference!r} is not a method of these runs; methods: {', '.join(methods)}")
    cells = {(m, t): [r for r in runs if r.method == m and r.terrain == t] for m in methods for t in terrains}
    measured = any(math.isfinite(r.quality) for r in runs)
    header = ["method"]
    for t in terrains:
        header += [f"{t}: best return", "distance m"] + (["design quality", "quality m"] if measured else []) + [
            "n", "timesteps", "longest min"]
    rows = []
    for m in methods:
        row = [m]
        for t in terrains:
            cell = cells[m, t]
            if not cell:
                row += ["–", "–"] + (["–", "–"] if measured else []) + ["0", "–", "–"]
                continue
            row += [format_mean_se(*mean_se([r.best_return for r in cell])),
                    format_mean_se(*mean_se([r.best_distance for r in cell]), digits=2)]
            if measured:
                q = [r for r in cell if math.isfinite(r.quality)]
                row += [format_mean_se(*mean_se([r.quality for r in q])) if q else "–",
                        format_mean_se(*mean_se([r.quality_distance for r in q]), digits=2) if q else "–"]
            row += [str(len(cell)),
                    f"{mean_se([r.timesteps for r in cell])[0]:,.0f}", _longest_minutes(cell)]
        rows.append(row)
    lines = table_lines(header, rows, markdown)
    if reference is not None:
        lines += [""] + table_lines(
            ["terrain", "comparison", "of", "Δ", "pooled s.e.", "Δ / s.e.", "Welch p", "Δ distance m",
             "seed-for-seed wins"],
            [_comparison(t, reference, m, cells[reference, t], cells[m, t])
             for t in terrains for m in methods if m != reference and cells[reference, t] and cells[m, t]],
            markdown)
    return "\n".join(lines)


def _longest_minutes(runs: list[StudyRun]) -> str:
    walls = [r.wall_s for r in runs if math.isfinite(r.wall_s)]
    return f"{max(walls) / 60:.1f}" if walls else "–"


def _comparison(terrain: str, a: str, b: str, runs_a: list[StudyRun], runs_b: list[StudyRun]) -> list[str]:
    """One row: ``a`` minus ``b`` on one terrain, with its pooled standard error, Welch's p and seed-for-seed wins.

    The design quality is compared where every run of both has one (it measures the found design
    apart from the luck of one training); the best design's return otherwise."""
    use_quality = all(math.isfinite(r.quality) for r in [*runs_a, *runs_b])

    def value(r: StudyRun) -> float:
        return r.quality if use_quality else r.best_return

    def distance(r: StudyRun) -> float:
        return r.quality_distance if use_quality else r.best_distance

    xa, xb = [value(r) for r in runs_a], [value(r) for r in runs_b]
    (ma, sa), (mb, sb) = mean_se(xa), mean_se(xb)
    da, db = mean_se([distance(r) for r in runs_a])[0], mean_se([distance(r) for r in runs_b])[0]
    pooled = math.sqrt(sa ** 2 + sb ** 2)
    by_seed = {r.seed: value(r) for r in runs_b}
    common = [(value(r), by_seed[r.seed]) for r in runs_a if r.seed in by_seed]
    wins = f"{sum(x > y for x, y in common)} of {len(common)}" if common else "–"
    ratio = f"{(ma - mb) / pooled:+.1f}" if math.isfinite(pooled) and pooled > 0 else "–"
    p = welch(xa, xb)[2] if len(xa) >= 2 and len(xb) >= 2 and pooled > 0 else math.nan
    return [terrain, f"{a} − {b}", "quality" if use_quality else "best return", f"{ma - mb:+.1f}",
            format_mean_se(pooled), ratio, f"{p:.2f}" if math.isfinite(p) else "–", f"{da - db:+.2f}", wins]
