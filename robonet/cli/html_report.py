"""``report.html``: one self-contained page of a finished co-design run, beside its PNGs.

The page is one file that opens from disk in any browser, with no server and no network: every
picture and the film are inlined as base64 ``data:`` URIs, the style is in the page, and there is no
script. It holds the resolved config, the plan (rebuilt from the config, as the run printed it) and
what was spent (timesteps per part from ``summary.json``), the search curves, the best designs
drawn with their returns, distances, costs and design quality, the film of the best design when the
run made one (``final.video_frames``) or ``robonet play`` wrote ``best.mp4``/``best.gif`` beside it,
and the cost trade-off (every candidate's return and distance against its design cost, the Pareto
front marked: :mod:`robonet.rundir.pareto`). It is written from the run directory alone, by
``robonet report`` after the PNGs it inlines.
"""

from __future__ import annotations

import base64
import html
import math
import os
from pathlib import Path

from robonet.cli.report import SPENT_PARTS
from robonet.core.diskwrite import write_text_atomic
from robonet.core.stats import format_mean_se
from robonet.envs.design import design_cost
from robonet.rundir import checks
from robonet.rundir.pareto import candidate_points, pareto_front
from robonet.rundir.records import read_best, read_summary

REPORT = "report.html"

_MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}
_STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; } td, th { padding: 3px 10px; border-bottom: 1px solid #eee; }
th { text-align: left; background: #f4f4f4; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
img, video { max-width: 100%; } figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figcaption { font-size: 0.9em; color: #555; } pre { background: #f7f7f7; padding: 1em; overflow: auto; font-size: 12px; }
"""


def data_uri(path: Path) -> str:
    """The file as a ``data:`` URI (base64), so the page needs nothing beside it."""
    return f"data:{_MIME[path.suffix.lower()]};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _img(path: Path, alt: str) -> str:
    if not path.is_file():
        return f"<p><em>({html.escape(path.name)} was not drawn)</em></p>"
    return f'<img src="{data_uri(path)}" alt="{html.escape(alt)}">'


def _num(value, digits: int = 1) -> str:
    return "–" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:,.{digits}f}"


def _table(header: list[str], rows: list[list[str]], numeric_from: int = 1) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f'<td{" class=n" if i >= numeric_from else ""}>{c}</td>' for i, c in enumerate(r))
                   + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def plan_line(run_dir: Path) -> str:
    """The plan the run printed when it started, rebuilt from its config.yaml (or why it cannot be)."""
    from robonet.core import config
    from robonet.experiments.final_stage import planned_trainings
    from robonet.experiments.recipe import budget_rule_of, design_space
    from robonet.rundir.progress import RunProgress

    try:
        cfg = config.resolve(run_dir / "config.yaml", recorded=True)
        space = design_space(cfg.space)
        rule = budget_rule_of(cfg.budget, space)
        f, e = cfg.final, cfg.evaluation
        # workers: None was one per core of the machine it ran on; this machine's count stands in for it
        workers = 1 if e.backend == "serial" else e.workers or len(os.sched_getaffinity(0))
        return RunProgress(iterations=cfg.generator.iterations, batch_size=cfg.generator.batch_size,
                           min_budget=int(rule(space.initial_design())), max_budget=getattr(rule, "max_budget", None),
                           final_budget=f.budget,
                           top_k=planned_trainings(f.top_k, f.quality_seeds, f.efficiency_points, finalists=f.finalists,
                                                   second_look=f.second_look) if f.budget else 0,
                           workers=workers, write=lambda line: None).plan_line()
    except (ValueError, TypeError, KeyError, AttributeError, FileNotFoundError) as err:
        return f"(the plan cannot be rebuilt from config.yaml: {' '.join(str(err).split())[:160]})"


def _spent(s: dict) -> str:
    rows = [[html.escape(label), f"{int(s[key]):,}"] for key, _, label in SPENT_PARTS if s.get(key)]
    rows.append(["<b>total</b>", f"<b>{int(s.get('total_timesteps', 0)):,}</b>"])
    walls = [("generator_wall_s", "search"), ("final_wall_s", "final stage"), ("wall_s", "in all")]
    wall = ", ".join(f"{label} {s[key]:,.0f} s" for key, label in walls if isinstance(s.get(key), (int, float)))
    return _table(["part", "timesteps"], rows) + f"<p>{s.get('iterations', '?')} generator iterations; wall time: " \
                                                 f"{wall or 'not recorded'}.</p>"


def _quality(q: dict | None) -> str:
    if not q or not q.get("seeds"):
        return "–"
    se = math.nan if q.get("return_se") is None else q["return_se"]
    return f"{html.escape(format_mean_se(q['return_mean'], se))} (over {q['seeds']})"


def _best(run_dir: Path, s: dict) -> str:
    pairs = read_best(run_dir)
    if not pairs:
        return "<p>No design was finally trained (final.budget 0).</p>"
    rows = []
    for i, (b, design) in enumerate(pairs, 1):
        rows.append([f"#{i}", _num(b["final_return"]), _num(b["final_distance"], 2), _quality(b.get("quality")),
                     f"{design_cost(design):g}", str(design.num_nodes), f"{int(b.get('budget', 0)):,}",
                     _num(b.get("candidate_score"))])
    table = _table(["design", "return", "forward m", "design quality (return, mean ± s.e.)", "design cost", "nodes",
                    "budget K", "candidate score"], rows)
    figures = "".join(f"<figure>{_img(run_dir / f'top_design_{i}.png', f'design #{i}')}<figcaption>#{i}: return "
                      f"{_num(b['final_return'])}, {_num(b['final_distance'], 2)} m, cost {design_cost(d):g}"
                      f"</figcaption></figure>" for i, (b, d) in enumerate(pairs, 1))
    seen = s.get("best_seen") or []
    seen_table = "" if not seen else "<h3>Best candidates seen over the search (by score, within their own budgets)</h3>" \
        + _table(["", "score", "return", "forward m", "nodes", "budget", "iteration"],
                 [[f"#{i}", _num(e["score"]), _num(e["return"]), _num(e["distance"], 2), str(e["num_nodes"]),
                   f"{int(e['budget']):,}", str(e["iteration"])] for i, e in enumerate(seen, 1)])
    return table + figures + seen_table


def _film(run_dir: Path) -> str:
    for name in ("best.mp4", "best.gif"):
        path = run_dir / name
        if path.is_file():
            if path.suffix == ".mp4":
                return (f'<video controls autoplay muted loop playsinline src="{data_uri(path)}"></video>'
                        f"<p>{name}: the best design's policy, filmed.</p>")
            return f"{_img(path, 'the best design walking')}<p>{name}: the best design's policy, filmed.</p>"
    return (f"<p>No film: the run had <code>final.video_frames</code> off. <code>robonet play {html.escape(str(run_dir))} "
            f"-o {html.escape(str(run_dir / 'best.mp4'))}</code> films it, and the next report shows it.</p>")


def _pareto(run_dir: Path) -> str:
    if not (run_dir / "archive.sqlite").is_file():
        return "<p>No archive.sqlite: no candidates to show.</p>"
    points = candidate_points(run_dir)
    front = pareto_front(points)
    rows = [[f"{p.cost:g}", _num(p.ret), _num(p.distance, 2), str(p.design.num_nodes), str(p.evaluations)]
            for p in front]
    return (f"<p>{len(points)} distinct candidate designs the run evaluated, each within its own candidate budget; "
            f"{len(front)} on the Pareto front of return against design cost (none cheaper walks as well). "
            f"<code>robonet export {html.escape(str(run_dir))} --pareto</code> writes them out.</p>"
            + _img(run_dir / "pareto.png", "return and distance against design cost")
            + _table(["design cost", "return", "forward m", "nodes", "evaluations"], rows, numeric_from=0))


def write_html_report(run_dir: str | Path) -> Path:
    """Write ``RUN_DIR/report.html`` from the run's files (its PNGs drawn first, by :func:`plot_run`)."""
    run_dir = Path(run_dir)
    s = read_summary(run_dir)
    config_text = checks.read_text(run_dir / "config.yaml", "run config") if (run_dir / "config.yaml").is_file() \
        else "(no config.yaml)"
    title = f"robonet run {run_dir.resolve().parent.name}/{run_dir.name}"
    sections = [
        ("Plan and spend", f"<p><code>{html.escape(plan_line(run_dir))}</code></p>" + _spent(s)),
        ("Search curves", _img(run_dir / "reward_per_iteration.png", "reward per iteration")
         + _img(run_dir / "best_so_far.png", "best so far against timesteps")),
        ("Best designs (trained with the full budget K)", _best(run_dir, s)),
        ("The best design walking", _film(run_dir)),
        ("Cost trade-off", _pareto(run_dir)),
        ("Resolved config (config.yaml)", f"<pre>{html.escape(config_text)}</pre>"),
    ]
    terrain = html.escape(str(s.get("terrain", "?")))
    body = "".join(f"<h2>{html.escape(h)}</h2>{content}" for h, content in sections)
    page = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>"
            f"<p>{html.escape(str(run_dir))}: experiment {html.escape(str(s.get('experiment', 'codesign')))}, "
            f"terrain {terrain}, seed {html.escape(str(s.get('seed', '?')))}, sampler "
            f"{html.escape(str(s.get('sampler', '?')))}.</p>{body}</body></html>\n")
    return write_text_atomic(run_dir / REPORT, page)
