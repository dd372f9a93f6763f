"""What a co-design run leaves behind, read back: plots, a text report, a comparison of runs.

Every file is read through :mod:`robonet.rundir.checks`, so a missing, damaged or foreign file is one
line naming it (a ``ValueError``/``FileNotFoundError``), never a traceback; nothing here writes
to a run's record (only its plots are redrawn).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

from robonet.core import config
from robonet.core.plotting import pyplot
from robonet.core.stats import format_mean_se, mean_se
from robonet.rundir import checks
from robonet.rundir.figures import plot_best_so_far
from robonet.rundir.pareto import candidate_points, front_text, plot_tradeoff
from robonet.rundir.records import read_metrics, read_summary

#: The parts of a run's spend, in the order they happen: summary.json's key, a short and a long name.
SPENT_PARTS = (("candidate_timesteps", "candidates", "candidates (the search)"),
               ("final_batch_timesteps", "final batch", "final on-policy batch"),
               ("second_look_timesteps", "second look", "second look at the finalists"),
               ("final_training_timesteps", "final training", "final trainings (K, ranking the top-k)"),
               ("quality_timesteps", "quality", "design-quality trainings"),
               ("efficiency_timesteps", "efficiency", "sample-efficiency points"),
               ("finetune_timesteps", "fine-tunes", "shared-policy fine-tunes"))


def report_text(run_dir: str | Path, tradeoff: bool = True) -> str:
    """A short human-readable report of a finished run; ``tradeoff``: with its Pareto fronts of return and
    distance against design cost (from the archive, when the run has one)."""
    if not (Path(run_dir) / "summary.json").is_file() and (Path(run_dir) / "result.json").is_file():
        raise ValueError(f"{str(run_dir)!r} holds one design's training (result.json), not a co-design run: its curve "
                         f"is curve.png, `robonet play {run_dir} -o walk.mp4` films it, `robonet compare` tabulates it")
    s = read_summary(run_dir)
    try:
        total = s["total_timesteps"]   # first: a summary without it is not a co-design run's
        parts = ", ".join(f"{short} {int(s[key]):,}" for key, short, _ in SPENT_PARTS
                          if s.get(key) or key in ("candidate_timesteps", "final_training_timesteps"))
        cut = " (budget.total ended the search)" if s.get("search_ended_by_budget") else ""
        lines = [f"run: {run_dir}", f"iterations: {s['iterations']}{cut}, total timesteps: {total:,} "
                 f"({parts}), wall: {s.get('wall_s', math.nan):.0f} s",
                 "final top designs (trained with the full budget):"]
        for i, b in enumerate(s["best"]):
            lines.append(f"  #{i + 1}: return {b['final_return']:.1f}, forward {b['final_distance']:.2f} m, "
                         f"{b['num_nodes']} nodes, budget {b['budget']:,}, candidate score {b['candidate_score']:.1f}"
                         + _quality_text(b.get("quality")))
        quality = s.get("design_quality")
        if quality and quality.get("seeds"):
            lines.append(f"design quality of #1 (mean ± s.e. over {quality['seeds']} more K-trainings that chose "
                         f"nothing; {s.get('quality_timesteps', 0):,} timesteps): return "
                         f"{format_mean_se(quality['return_mean'], _nan(quality['return_se']))}, forward "
                         f"{format_mean_se(quality['distance_mean'], _nan(quality['distance_se']), digits=2)} m")
        points = [p for p in s.get("sample_efficiency") or [] if (p.get("quality") or {}).get("seeds")]
        if points:
            lines.append("best design so far, its quality (sample efficiency): " + "; ".join(
                f"{100 * p['fraction']:.0f} % of the candidate timesteps (iteration {p['iteration']}) "
                f"{format_mean_se(p['quality']['return_mean'], _nan(p['quality']['return_se']))}" for p in points))
        if s.get("final_utilisation") is not None:
            extra = sum(len(p.get("quality", {}).get("returns", [])) for p in s.get("sample_efficiency") or [])
            lines.append(f"final stage: {s.get('final_trainings', 0) + extra} K-trainings"
                         + (f" ({s.get('final_trainings', 0)} of the finalists, {extra} of the efficiency points)"
                            if extra else "") + f", workers busy {100 * s['final_utilisation']:.0f} % of its wall time")
        if s.get("best_seen"):
            lines.append("best candidates seen over the run (by score, within their own budgets):")
            for i, b in enumerate(s["best_seen"]):
                lines.append(f"  #{i + 1}: score {b['score']:.1f}, return {b['return']:.1f}, forward "
                             f"{b['distance']:.2f} m, {b['num_nodes']} nodes, budget {b['budget']:,}, "
                             f"iteration {b['iteration']}")
    except (KeyError, TypeError, ValueError) as err:
        what = f"no {err} entry" if isinstance(err, KeyError) else " ".join(str(err).split())
        raise ValueError(f"summary {str(Path(run_dir) / 'summary.json')!r} is not a co-design run's summary "
                         f"({what})") from None
    if tradeoff and (Path(run_dir) / "archive.sqlite").is_file():
        points = candidate_points(run_dir)
        lines += [front_text(points, "ret"), front_text(points, "distance")]
    return "\n".join(lines)


def finished_brief(summary: dict, out: str | Path) -> str:
    """What a finished ``robonet run`` prints: a few lines, not its summary.json (hundreds of lines of curves).

    A co-design run gets :func:`report_text` (the best designs' return, distance and quality,
    timesteps per part, wall time); any other experiment its summary's plain numbers. Then where
    the files are, and the commands that show more.
    """
    out = Path(out)
    if summary.get("experiment") == "codesign":
        lines = [report_text(out, tradeoff=False)]
    else:
        lines = [f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items()
                 if isinstance(v, (int, float, str, bool)) or v is None]
    lines.append(f"wrote {out}/: summary.json (everything above and more), config.yaml, archive.sqlite, metrics.csv, "
                 f"plots (*.png)" + (", policies/" if (out / "policies").is_dir() else ""))
    if summary.get("experiment") == "codesign":
        lines.append(f"`robonet report {out}` writes report.html; `robonet play {out} -o best.mp4` films the best design")
    return "\n".join(lines)


# Settings that change how fast a run goes or what it shows meanwhile, not what it computes: runs
# differing only in these (and the seed) are repeats of one experiment.
_NOT_THE_EXPERIMENT = (("seed",), ("evaluation", "workers"), ("evaluation", "backend"), ("evaluation", "time_limit_s"),
                       ("generator", "progress"))


def run_figures(run_dir: str | Path) -> dict:
    """Best return and distance, timesteps and wall time of a co-design run (``summary.json``) or of
    one design's training (``result.json`` from ``robonet train-design``), and what it is a repeat of."""
    run_dir = Path(run_dir)
    if not (run_dir / "summary.json").is_file() and not (run_dir / "result.json").is_file() \
            and (run_dir / "quality.json").is_file():
        return _quality_figures(run_dir)
    codesign = (run_dir / "summary.json").is_file() or not (run_dir / "result.json").is_file()
    path = run_dir / ("summary.json" if codesign else "result.json")
    try:
        return _codesign_figures(run_dir) if codesign else _training_figures(run_dir)
    except (KeyError, TypeError, IndexError) as err:
        what = f"no {err} entry" if isinstance(err, KeyError) else " ".join(str(err).split())
        kind = "a co-design run's summary" if codesign else "a train-design result"
        raise ValueError(f"{str(path)!r} is not {kind} ({what[:160]})") from None


def _experiment_config(path: Path) -> dict:
    """A run's ``config.yaml`` resolved by this version's config classes, so that a setting added
    since the run was made counts as its default: a run recorded before ``final.candidates``
    existed repeats one recorded after it with ``candidates: batch``. A config this version cannot
    resolve (a setting since removed, a plugin not installed) is compared as it is written. The
    generator's settings its sampler never reads are left out (a random search recorded with
    another profile's generator steps repeats one recorded with these)."""
    try:
        resolved = config.resolve(path, recorded=True)
        settings = config.to_dict(resolved)
        for key in resolved.generator.unread_settings():
            settings["generator"].pop(key, None)
        return settings
    except (ValueError, TypeError, KeyError, ImportError, FileNotFoundError):
        return checks.read_yaml(path, "run config")   # a damaged file: one line naming it


def _codesign_figures(run_dir: Path) -> dict:
    s = read_summary(run_dir)
    best = s["best"][0] if s["best"] else {"final_return": math.nan, "final_distance": math.nan}
    experiment = "(no config.yaml)"
    if (run_dir / "config.yaml").is_file():
        settings = _experiment_config(run_dir / "config.yaml")
        for path in _NOT_THE_EXPERIMENT:
            section = settings
            for key in path[:-1]:
                section = section.get(key, {}) if isinstance(section, dict) else {}
            if isinstance(section, dict):
                section.pop(path[-1], None)
        experiment = json.dumps(settings, sort_keys=True)
    rows = read_metrics(run_dir) if (run_dir / "metrics.csv").is_file() else []
    medians = [r.get("score_median", math.nan) for r in rows]
    quality = s.get("design_quality") or {}
    return {"terrain": s.get("terrain"), "return": _figure(best["final_return"]), "distance": _figure(best["final_distance"]),
            "quality": _figure(quality.get("return_mean", math.nan)),
            "quality_distance": _figure(quality.get("distance_mean", math.nan)),
            "candidate": rows[-1].get("best_return_so_far", math.nan) if rows else math.nan,
            "score_first": mean_se(medians[:3])[0] if medians else math.nan,
            "score_last": mean_se(medians[-3:])[0] if medians else math.nan,
            "timesteps": s["total_timesteps"], "wall_s": s.get("wall_s", math.nan), "experiment": experiment}


def _training_figures(run_dir: Path) -> dict:
    r = checks.read_json(run_dir / "result.json", "result")
    experiment = json.dumps([r["design_key"], r["terrain"], r["budget"], r["evaluator"]])
    quality = checks.read_json(run_dir / "quality.json", "quality")["quality"] if (run_dir / "quality.json").is_file() \
        else {}
    return {"terrain": r.get("terrain"), "return": _figure(r["final_return"]), "distance": _figure(r["final_distance"]),
            "candidate": math.nan,
            "quality": _figure(quality.get("return_mean", math.nan)),
            "quality_distance": _figure(quality.get("distance_mean", math.nan)),
            "score_first": math.nan, "score_last": math.nan,
            "timesteps": r["timesteps_spent"], "wall_s": r["wall_s"], "experiment": experiment}


def _quality_figures(run_dir: Path) -> dict:
    """A ``train-design --seeds`` directory: one design's quality over its trainings (its return *is* the quality)."""
    path = run_dir / "quality.json"
    r = checks.read_json(path, "quality")
    try:
        q = r["quality"]
        experiment = json.dumps([r["design_key"], r["terrain"], r["budget"], r["evaluator"], len(r["seeds"])])
        return {"terrain": r["terrain"], "return": _figure(q["return_mean"]), "distance": _figure(q["distance_mean"]),
                "quality": _figure(q["return_mean"]), "quality_distance": _figure(q["distance_mean"]),
                "candidate": math.nan, "score_first": math.nan, "score_last": math.nan,
                "timesteps": r["timesteps_spent"], "wall_s": r["wall_s"], "experiment": experiment}
    except (KeyError, TypeError) as err:
        raise ValueError(f"{str(path)!r} is not a train-design quality record (no {err} entry)") from None


def _figure(value) -> float:
    return math.nan if value is None else float(value)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def _quality_text(quality: dict | None) -> str:
    if not quality or not quality.get("seeds"):
        return ""
    return f"; quality {format_mean_se(quality['return_mean'], _nan(quality['return_se']))} over {quality['seeds']}"


def _trend(first: float, last: float) -> str:
    return "–" if not (math.isfinite(first) and math.isfinite(last)) else f"{first:.0f} → {last:.0f}"


def _group_name(runs: Sequence[Path]) -> str:
    parents = {r.resolve().parent for r in runs}
    return str(runs[0].parent if len(runs) > 1 and len(parents) == 1 else runs[0])


def table_lines(header: Sequence[str], rows: Sequence[Sequence[str]], markdown: bool) -> list[str]:
    """A table as Markdown, or as plain text in aligned columns (the first left, the others right)."""
    if markdown:
        return [f"| {' | '.join(header)} |", "|" + "---|" * len(header)] + [f"| {' | '.join(r)} |" for r in rows]
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]
    return [" ".join(cell.ljust(w) if c == 0 else cell.rjust(w) for c, (cell, w) in enumerate(zip(r, widths)))
            for r in [header, *rows]]


def compare_runs(run_dirs: Sequence[str | Path], out: str | Path | None = None, markdown: bool = False) -> str:
    """A table of runs side by side; then runs that repeat one experiment (the same resolved config
    but the seed) pooled as mean ± standard error; with ``out``, their best-so-far curves in one plot.

    A run is a co-design run directory or a ``robonet train-design`` output directory, so a
    hand-made baseline trained with the same budget sits in the same table. "best return" and
    "distance" are the best finally trained design's; "best candidate" is the best return any
    candidate reached within its own budget during the search; "median score" is the median
    candidate score (the reward before its log) over the first and the last 3 iterations, which
    shows whether the generator moved towards what it is rewarded for. ``markdown`` writes the
    tables as Markdown, ready for a results page. Then each co-design run's cost trade-off: the
    Pareto front of its candidates' return against design cost (from its archive); with ``out``
    also ``<out>_pareto.png``, every run's candidates and front.
    """
    # A run named twice (overlapping globs) counts once.
    runs = list({Path(r).resolve(): Path(r) for r in run_dirs}.values())
    figures = [run_figures(r) for r in runs]
    rows = [[str(run), f.get("terrain") or "–", format_mean_se(f["return"]), format_mean_se(f["distance"], digits=2),
             format_mean_se(f["candidate"]), _trend(f["score_first"], f["score_last"]), f"{int(f['timesteps']):,d}",
             f"{f['wall_s']:.0f}"]
            for run, f in zip(runs, figures)]
    lines = table_lines(["run", "terrain", "best return", "distance m", "best candidate", "median score", "timesteps",
                         "wall s"], rows, markdown)
    groups: dict[str, list[int]] = {}
    for i, f in enumerate(figures):
        groups.setdefault(f["experiment"], []).append(i)
    if any(len(g) > 1 for g in groups.values()):
        pooled = []
        for members in groups.values():
            (r, r_se), (d, d_se), (c, c_se), (s0, _), (s1, _), (t, _), (w, _) = (
                mean_se([figures[i][k] for i in members])
                for k in ("return", "distance", "candidate", "score_first", "score_last", "timesteps", "wall_s"))
            pooled.append([_group_name([runs[i] for i in members]), str(len(members)), format_mean_se(r, r_se),
                           format_mean_se(d, d_se, 2), format_mean_se(c, c_se), _trend(s0, s1), f"{int(t):,d}",
                           f"{w:.0f}"])
        lines += [""] + table_lines(["repeated experiment (mean ± s.e.)", "n", "best return", "distance m",
                                     "best candidate", "median score", "timesteps", "wall s"], pooled, markdown)
    tradeoffs = [(run, candidate_points(run)) for run in runs
                 if (run / "archive.sqlite").is_file() and (run / "summary.json").is_file()]
    if tradeoffs:
        lines += ["", "cost trade-off: every candidate each run evaluated (from its archive), return against design cost"]
        lines += [f"{run}: {front_text(points)}" for run, points in tradeoffs]
    if out is not None and tradeoffs:
        _plot_tradeoffs(tradeoffs, Path(out).with_name(f"{Path(out).stem}_pareto.png"))
    if out is not None:
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(7, 4.5))
        ax.set_prop_cycle(color=plt.cm.tab20.colors)  # more runs than the default 10 colours, still distinct
        for run in runs:
            if (run / "metrics.csv").is_file():
                plot_best_so_far(ax, read_metrics(run), label=f"{run.parent.name}/{run.name}")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out, dpi=100)
        plt.close(fig)
    return "\n".join(lines)


def _plot_tradeoffs(tradeoffs: Sequence[tuple[Path, list]], out: Path) -> Path:
    """Each run's candidates (faint) and Pareto front (a step line), in its colour: return and distance panels."""
    plt = pyplot()
    fig, (ax_r, ax_d) = plt.subplots(1, 2, figsize=(12, 4.5))
    colors = plt.cm.tab20.colors
    for i, (run, points) in enumerate(tradeoffs):
        plot_tradeoff(ax_r, ax_d, points, label=f"{run.parent.name}/{run.name}", color=colors[i % len(colors)])
    ax_r.legend(fontsize=7)
    fig.suptitle("Cost trade-off: candidates and each run's Pareto front")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
