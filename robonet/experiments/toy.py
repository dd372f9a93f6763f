"""The paper's toy experiment (Section V): grow the robot with the longest chain.

Reward = ``scale`` × the longest torso-to-leaf chain; the torso ("head") and a fixed neck start
every design, up to ``max_nodes - 2`` links are added, 5 lengths × 5 sizes. The GFlowNet samples
∝ R^β (``reward.beta`` is the exponent) with an annealed sampling temperature. A run writes
``metrics.csv``, ``summary.json``, ``median_length.png`` (the paper's Fig. 2) and
``optimal_designs.png`` (Fig. 3: the distinct maximum-length designs of the last batch).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from robonet.core.config import bounded, prepare_run
from robonet.core.diskwrite import write_text_atomic
from robonet.core.plotting import pyplot
from robonet.envs.design import DesignSpace, RobotDesign
from robonet.gflownet import GeneratorConfig, RewardFunctionRun
from robonet.rewards import make_temperature
from robonet.rewards.chain import chain_length, chain_log_reward, is_max_length, max_chain_length

_R2 = math.sqrt(2.0)


@dataclass
class SpaceConfig:
    max_nodes: int = 8
    # Ant-v5's two segment lengths (0.2√2, 0.4√2) and three between: the longest chain of 7 such
    # links then has reward 10 × 7 × 0.4√2 = 39.6, the paper's figure.
    lengths: list[float] = field(default_factory=lambda: [_R2 * x for x in (0.2, 0.25, 0.3, 0.35, 0.4)])
    sizes: list[float] = field(default_factory=lambda: [0.04, 0.06, 0.08, 0.10, 0.12])
    neck: list[int] = field(default_factory=lambda: [4, 2])   # option indices (length, size) of the fixed neck


@dataclass
class RewardConfig:
    scale: float = 10.0
    beta: float = 300.0          # reward exponent: the sampler targets R^beta


def _toy_generator() -> GeneratorConfig:
    """The paper's toy settings: a smaller policy, log Z's learning rate 1, 1000 iterations of 32."""
    return GeneratorConfig(batch_size=32, iterations=1000, lr=1e-3, lr_log_z=1.0, lr_decay_to=0.05, updates=1, replay=0,
                           hidden=32, layers=2, joint_rank=8, epsilon=0.0, grad_clip=10.0, checkpoint_every=100)


@dataclass
class Config:
    """The toy recipe, resolved; ``generator`` is the same section as the co-design recipes'."""

    RENAMED: ClassVar[dict[str, str]] = {"trainer": "generator", "policy": "generator"}

    experiment: str = "toy"
    imports: list[str] = field(default_factory=list)   # modules or .py files to import first (robonet.core.plugins)
    seed: int = bounded(0, ge=0)
    threads: int = bounded(1, ge=1)   # torch threads; more only helps on an idle machine (OpenMP spins on shared cores)
    space: SpaceConfig = field(default_factory=SpaceConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    generator: GeneratorConfig = field(default_factory=_toy_generator)


def toy_space(cfg: SpaceConfig) -> DesignSpace:
    if len(cfg.neck) != 2:
        raise ValueError(f"space.neck must be [length index, size index], got {cfg.neck}")
    return DesignSpace(
        max_nodes=cfg.max_nodes,
        options={"length": tuple(cfg.lengths), "size": tuple(cfg.sizes), "gear": (30.0,), "cost": (1.0,)},
        initial=(((0,), (cfg.neck[0], cfg.neck[1], 0, 0)),),
    )


def build(cfg: Config, out_dir: str | Path | None = None) -> tuple[RewardFunctionRun, float]:
    """The run of a toy config (the generator trained on the chain reward), and the longest chain its space allows."""
    g = cfg.generator
    if g.sampler != "gflownet":
        raise ValueError(f"generator.sampler must be 'gflownet' in the toy experiment, got {g.sampler!r}")
    space = toy_space(cfg.space)
    longest = max_chain_length(space)
    temperature = make_temperature(g.temperature_spec())
    trainer = g.make_trainer(space, cfg.seed, temperature)
    run = RewardFunctionRun(
        trainer, lambda designs: chain_log_reward(designs, cfg.reward.scale, cfg.reward.beta),
        metrics=lambda designs: batch_stats(designs, longest), iterations=g.iterations,
        schedules=[] if isinstance(temperature, float) else [temperature.schedule], run_dir=out_dir,
        checkpoint_every=g.checkpoint_every if out_dir is not None else 0, progress=g.progress,
    )
    return run, longest


def batch_stats(designs: list[RobotDesign], longest: float) -> dict[str, float]:
    lengths = [chain_length(d) for d in designs]
    optimal = [d for d in designs if is_max_length(d, longest)]
    return {"median_length": statistics.median(lengths), "max_length_batch": max(lengths),
            "optimal_fraction": len(optimal) / len(designs), "distinct_optimal": len({d.key for d in optimal})}


def run(cfg: Config, out_dir: str | Path, resume: bool = False) -> dict[str, Any]:
    start = time.perf_counter()
    out_dir = prepare_run(cfg, out_dir)
    run, longest = build(cfg, out_dir)
    if resume:
        run.load_checkpoint()
    run.run()
    designs = run.last_designs
    stats = batch_stats(designs, longest)
    optimal = list({d.key: d for d in designs if is_max_length(d, longest)}.values())
    plot_median(out_dir / "metrics.csv", longest, out_dir / "median_length.png")
    plot_designs(optimal, out_dir / "optimal_designs.png", longest)
    summary = {
        "experiment": "toy", "seed": cfg.seed, "iterations": run.iteration, "batch_size": cfg.generator.batch_size,
        "max_length": longest, "max_reward": cfg.reward.scale * longest,
        "final_batch_median_length": stats["median_length"],
        "final_batch_distinct_optimal": stats["distinct_optimal"],
        "final_batch_optimal_fraction": stats["optimal_fraction"],
        "log_z": run.trainer.policy.log_z.item(), "train_wall_s": run.wall_s,
        "wall_s": time.perf_counter() - start,
    }
    write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def plot_median(metrics_csv: Path, longest: float, path: Path) -> None:
    """Fig. 2: the median chain length of each batch against the longest possible."""
    plt = pyplot()
    with metrics_csv.open(newline="") as f:
        rows = list(csv.DictReader(f))
    it = [int(float(r["iteration"])) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(it, [float(r["median_length"]) for r in rows], lw=1.2, label="median length per batch")
    ax.axhline(longest, color="red", ls=":", lw=1.5, label=f"maximum possible ({longest:.3g})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("longest chain length")
    ax.set_ylim(0, longest * 1.08)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_designs(designs: list[RobotDesign], path: Path, longest: float) -> None:
    """Fig. 3: the distinct maximum-length designs, drawn from their compiled MuJoCo kinematics."""
    if designs:
        from robonet.envs.render import render_grid

        titles = [f"#{i + 1}  tip {'.'.join(map(str, max(d.paths, key=len)))}" for i, d in enumerate(designs)]
        render_grid(designs, path, titles=titles, columns=8)
        return
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 2))
    ax.text(0.5, 0.5, f"no design of the last batch reaches length {longest:.3g}", ha="center", va="center")
    ax.axis("off")
    fig.savefig(path, dpi=90)
    plt.close(fig)
