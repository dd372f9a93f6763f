"""What a co-design run leaves behind, read back: plots, a text report, a comparison of runs."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

from robonet.envs.design import RobotDesign


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics.csv in {run_dir}")
    with path.open(newline="") as f:
        return [{k: _num(v) for k, v in row.items()} for row in csv.DictReader(f)]


def read_summary(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"no summary.json in {run_dir} (has the run finished?)")
    return json.loads(path.read_text())


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(run_dir: str | Path, terrain="flat") -> list[Path]:
    """Write reward per iteration, best-so-far against timesteps, and the top designs."""
    run_dir = Path(run_dir)
    rows = read_metrics(run_dir)
    plt = _plt()
    written = []
    it = [r["iteration"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (("score_max", "max"), ("score_median", "median"), ("score_mean", "mean")):
        if rows and key in rows[0]:
            ax.plot(it, [r[key] for r in rows], label=label)
    ax.set_xlabel("generator iteration")
    ax.set_ylabel("candidate score (reward before log)")
    ax.set_title("Reward per iteration")
    ax.legend()
    fig.tight_layout()
    written.append(run_dir / "reward_per_iteration.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    _best_so_far(ax, rows, label=None)
    ax.set_title("Best candidate return against simulation timesteps")
    fig.tight_layout()
    written.append(run_dir / "best_so_far.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)

    summary_path = run_dir / "summary.json"
    if summary_path.is_file():
        best = json.loads(summary_path.read_text())["best"]
        if best:
            from robonet.render import render, render_grid

            designs = [RobotDesign.from_dict(b["design"]) for b in best]
            titles = [f"#{i + 1}: return {b['final_return']:.0f}, {b['final_distance']:.1f} m"
                      for i, b in enumerate(best)]
            written.append(run_dir / "top_designs.png")
            render_grid(designs, written[-1], terrain, titles=titles)
            for i, d in enumerate(designs):
                written.append(run_dir / f"top_design_{i + 1}.png")
                render(d, written[-1], terrain)
    return written


def _best_so_far(ax, rows, label):
    xs = [r.get("timesteps_spent", math.nan) for r in rows]
    ys = [r.get("best_return_so_far", math.nan) for r in rows]
    ax.plot(xs, ys, label=label)
    ax.set_xlabel("timesteps spent on candidates (cache hits excluded)")
    ax.set_ylabel("best candidate return so far")


def report_text(run_dir: str | Path) -> str:
    """A short human-readable report of a finished run."""
    s = read_summary(run_dir)
    lines = [f"run: {run_dir}", f"iterations: {s['iterations']}, total timesteps: {s['total_timesteps']:,} "
             f"(candidates {s['candidate_timesteps']:,}, final training {s['final_training_timesteps']:,}), "
             f"wall: {s.get('wall_s', math.nan):.0f} s"]
    for i, b in enumerate(s["best"]):
        lines.append(f"  #{i + 1}: return {b['final_return']:.1f}, forward {b['final_distance']:.2f} m, "
                     f"{b['num_nodes']} nodes, budget {b['budget']:,}, candidate score {b['candidate_score']:.1f}")
    return "\n".join(lines)


def compare_runs(run_dirs: Sequence[str | Path], out: str | Path | None = None) -> str:
    """A table of runs side by side, and (with ``out``) their best-so-far curves in one plot."""
    header = f"{'run':40s} {'best return':>12s} {'distance m':>11s} {'timesteps':>13s} {'wall s':>8s}"
    lines = [header]
    plt = _plt() if out is not None else None
    if plt is not None:
        fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in run_dirs:
        s = read_summary(run)
        best = s["best"][0] if s["best"] else {"final_return": math.nan, "final_distance": math.nan}
        lines.append(f"{str(run)[-40:]:40s} {best['final_return']:12.1f} {best['final_distance']:11.2f} "
                     f"{s['total_timesteps']:13,d} {s.get('wall_s', math.nan):8.0f}")
        if plt is not None:
            _best_so_far(ax, read_metrics(run), label=Path(run).name)
    if plt is not None:
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out, dpi=100)
        plt.close(fig)
    return "\n".join(lines)
