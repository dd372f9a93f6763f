"""A run's figures, drawn from its directory alone: reward per iteration, best so far, the cost trade-off
(every candidate's return and distance against its design cost, the Pareto front marked), the top designs."""

from __future__ import annotations

import math
from pathlib import Path

from robonet.core.plotting import pyplot
from robonet.rundir.pareto import candidate_points, plot_tradeoff
from robonet.rundir.records import read_best, read_metrics


def plot_run(run_dir: str | Path, terrain="flat") -> list[Path]:
    """Write reward per iteration, best-so-far against timesteps, and the top designs."""
    run_dir = Path(run_dir)
    rows = read_metrics(run_dir)
    plt = pyplot()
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

    scored = bool(rows) and "best_score_so_far" in rows[0]
    fig, axes = plt.subplots(1, 2 if scored else 1, figsize=(11 if scored else 6, 4), squeeze=False)
    if scored:   # what the run optimises first, the return (what a user reads) beside it
        plot_best_so_far(axes[0][0], rows, label=None, column="best_score_so_far")
        axes[0][0].set_title("Best candidate score (the reward before its log)")
    plot_best_so_far(axes[0][-1], rows, label=None)
    axes[0][-1].set_title("Best candidate return")
    fig.suptitle("Best so far against simulation timesteps")
    fig.tight_layout()
    written.append(run_dir / "best_so_far.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)

    if (run_dir / "archive.sqlite").is_file():
        points = candidate_points(run_dir)
        if points:
            fig, (ax_r, ax_d) = plt.subplots(1, 2, figsize=(11, 4))
            plot_tradeoff(ax_r, ax_d, points)
            ax_r.legend(fontsize=8)
            fig.suptitle(f"Cost trade-off: {len(points)} candidate designs, each within its own budget")
            fig.tight_layout()
            written.append(run_dir / "pareto.png")
            fig.savefig(written[-1], dpi=100)
            plt.close(fig)

    if (run_dir / "summary.json").is_file():
        pairs = read_best(run_dir)
        if pairs:
            from robonet.envs.render import render, render_grid

            best, designs = [b for b, _ in pairs], [d for _, d in pairs]
            titles = [f"#{i + 1}: return {b['final_return']:.0f}, {b['final_distance']:.1f} m"
                      for i, b in enumerate(best)]
            written.append(run_dir / "top_designs.png")
            render_grid(designs, written[-1], terrain, titles=titles)
            for i, d in enumerate(designs):
                written.append(run_dir / f"top_design_{i + 1}.png")
                render(d, written[-1], terrain)
    return written


def plot_best_so_far(ax, rows, label, column="best_return_so_far"):
    xs = [r.get("timesteps_spent", math.nan) for r in rows]
    ys = [r.get(column, math.nan) for r in rows]
    ax.plot(xs, ys, label=label)
    ax.set_xlabel("timesteps spent on candidates (cache hits excluded)")
    ax.set_ylabel(f"best candidate {'score' if column == 'best_score_so_far' else 'return'} so far")
