"""The ``codesign`` experiment: a recipe (YAML or Python) turned into Algorithm 1's components.

``recipes/flat.yaml`` and ``recipes/incline.yaml`` are configs of this module. Components are named
by registry name (terrains: :func:`robonet.envs.available_terrains`; reward transforms:
:func:`robonet.rewards.available_rewards`; budget rules: :func:`robonet.rewards.available_budgets`),
so a user's own terrain or reward transform, registered before the run, is one line of YAML away.
:func:`build` returns the parts for a Python recipe that wants to swap any of them (docs/recipes.md).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from robonet.core.config import Component, bounded, prepare_run
from robonet.core.diskwrite import write_text_atomic
from robonet.envs.design import DEFAULT_OPTIONS, DesignSpace
from robonet.envs.preflight import check_body_plan, check_terrain
from robonet.envs.terrains import make_terrain, terrain_key
from robonet.evaluation import DesignArchive, EvaluationPool, PPOConfig, PPOEvaluator
from robonet.evaluation.shared_policy import SharedPolicy, SharedPolicyConfig
from robonet.experiments.codesign import CandidateScorer, CoDesign
from robonet.experiments.final_stage import FinalStage, timesteps_at_most
from robonet.experiments.scoring import trial_batch, trial_designs
from robonet.gflownet import GeneratorConfig, GFlowNetTrainer
from robonet.rewards import REWARDS, BetaSchedule, compose_rewards, make_budget, make_temperature
from robonet.rewards.pipeline import check_chain, dry_run


class TerrainSpec(Component):
    """``terrain: {name: incline, **params}``: a registered terrain and its constructor parameters."""

    def validate(self, where: str) -> None:
        # An unknown name or parameter is one line now; so is a floor that does not hold the robot up.
        check_terrain(make_terrain(self.name, **self.params))

    @property
    def key(self) -> str:
        """How evaluation jobs and the archive name this terrain: the name, with any non-default parameters."""
        return terrain_key(self.name, self.params)


class RewardSpec(Component):
    """One entry of ``rewards:``, ``{name: rate, **params}``: a registered reward transform and its parameters."""

    def validate(self, where: str) -> None:
        # An unknown name or parameter is one line now; cost_penalty's reference comes from the budget rule at build.
        REWARDS.check(self.name, self.params, complete=False)


@dataclass
class SpaceConfig:
    """The design space (:class:`~robonet.envs.design.DesignSpace`): up to ``max_nodes`` nodes (the torso
    included), each attached link one combination of the four option lists; and, if given, the body
    plan: ``kinds`` (node kind -> its slots, each a mapping of :class:`~robonet.envs.slots.Slot` fields),
    ``root_kind``, ``torso_radius`` and the ``initial`` links as ``[path, option indices]`` (docs/extending.md)."""

    max_nodes: int = bounded(8, ge=1)
    lengths: list[float] = field(default_factory=lambda: list(DEFAULT_OPTIONS["length"]))
    sizes: list[float] = field(default_factory=lambda: list(DEFAULT_OPTIONS["size"]))
    gears: list[float] = field(default_factory=lambda: list(DEFAULT_OPTIONS["gear"]))
    costs: list[float] = field(default_factory=lambda: list(DEFAULT_OPTIONS["cost"]))
    kinds: dict[str, list[dict[str, Any]]] | None = None    # default: the torso with four hips, links with three sites
    root_kind: str = "torso"
    torso_radius: float = bounded(0.25, gt=0, le=1.0)
    initial: list[list[list[int]]] | None = None

    def __post_init__(self):
        design_space(self)   # a body plan that does not hold together is one line when the recipe is read


@dataclass
class EvaluationConfig:
    """How candidates are trained: the pool's backend and workers, the inner PPO's settings, and
    whether each candidate trains a fresh policy (``scratch``) or fine-tunes one policy shared by
    every candidate (``shared``, docs/shared_policy.md)."""

    policy: Literal["scratch", "shared"] = "scratch"
    backend: Literal["process", "ray", "serial"] = "process"
    workers: int | None = bounded(None, ge=1)    # default: one per core
    time_limit_s: float | None = bounded(None, gt=0)   # per candidate; a slower one is recorded as failed
    address: str | None = None                 # an existing Ray cluster
    ppo: PPOConfig = field(default_factory=PPOConfig)   # PPOConfig fields (docs/evaluation.md)
    shared: SharedPolicyConfig = field(default_factory=SharedPolicyConfig)   # with policy: shared


@dataclass
class BudgetConfig:
    """Timesteps per candidate. ``cost_coded``: base + per_cost·Σ cost codes (Eq. 5's cost-aware
    budget); ``per_node``: base + per_node·nodes; ``fixed``: ``cap`` for every design (the vanilla
    GFlowNet). Budgets are rounded up to ``granularity`` and never exceed ``cap``.

    ``total`` bounds the whole run: candidates, the final stage's fresh batch and second look, and
    the K-trainings with their quality trainings (the efficiency points are charged to nobody). The
    search ends at the first batch that no longer fits whole beside the most the final stage can
    spend, cut to the candidates that do (``None``: the iterations alone end it)."""

    rule: str = "cost_coded"
    base: float = bounded(150_000, ge=0)
    per_cost: float = bounded(10_000, ge=0)
    per_node: float = bounded(50_000, ge=0)
    cap: int = bounded(450_000, ge=1)
    granularity: int = bounded(1, ge=1)
    total: int | None = bounded(None, ge=1)


@dataclass
class FinalConfig:
    """The final stage (:mod:`robonet.experiments.final_stage`): which designs the search found, and how good they are.

    ``candidates: search`` (the default) draws the finalists from every candidate the run scored;
    ``batch`` from Algorithm 1's fresh on-policy batch (``--profile paper-algorithm1``). The best
    ``finalists`` by score get a second look (one rung of successive halving) when they outnumber
    ``top_k``: with ``second_look: seed`` a second seed at their candidate budget, and the ``top_k``
    by the mean of two scores are trained for K, which ranks them (``best``); with ``second_look:
    full`` every finalist is trained for K, which ranks them. The ``top_k`` best are trained
    ``quality_seeds`` times more with other seeds, which measures them (``design_quality``: never
    used to choose). ``efficiency_points`` (fractions of the candidate
    timesteps) also measure the best-so-far design's quality there, for the sample-efficiency figure.
    ``rank_by: model`` ranks the candidates at both rungs by a score model (``model``) fitted on every
    scored candidate, instead of by their own noisy scores. ``distinct: d`` makes the finalists
    differ pairwise in at least ``d`` links (a candidate that close to a better one is passed over).
    With a shared policy, ``shared_finetune`` also fine-tunes the last shared weights on the same
    designs for K (``best_finetuned``, beside ``best``).
    """

    budget: int = bounded(5_000_000, ge=0)      # K (0: report the candidates as scored, train nothing more)
    top_k: int = bounded(3, ge=1)
    finalists: int = bounded(9, ge=1)           # m: the best-scored that get a second look (<= top_k: none)
    second_look: Literal["seed", "full"] = "seed"   # a second seed at the candidate budget, or a K-training
    quality_seeds: int = bounded(3, ge=0)       # s: K-trainings per top-k design that only measure it
    batch_size: int | None = bounded(None, ge=1)   # the final on-policy batch (default: generator.batch_size)
    candidates: Literal["batch", "search"] = "search"   # finalists from the whole search, or the final batch
    efficiency_points: list[float] = field(default_factory=list)   # e.g. [0.25, 0.5]: quality of the best so far
    rank_by: Literal["score", "model"] = "score"   # finalists by their own scores, or by a score model's mean
    model: Literal["gp", "ridge", "mlp"] = "gp"     # that score model (robonet.gflownet.score_model)
    distinct: int = bounded(0, ge=0)   # the fewest links in which two finalists differ (0, 1: any two designs)
    shared_finetune: bool = True   # with evaluation.policy=shared: also fine-tune the shared weights for K
    video_frames: int = bounded(0, ge=0)   # film the best design's policy into best.mp4 (0: no video; robonet play)
    video_format: Literal["mp4", "gif"] = "mp4"   # H.264 (small, plays in report.html and any browser), or a GIF

    def __post_init__(self):
        bad = [p for p in self.efficiency_points if not (isinstance(p, (int, float)) and 0 < p < 1)]
        if bad:
            raise ValueError(f"final.efficiency_points must be fractions in (0, 1), got {bad}")


@dataclass
class Config:
    """A co-design recipe, resolved (docs/recipes.md documents every section)."""

    experiment: str = "codesign"
    imports: list[str] = field(default_factory=list)   # modules or .py files that register components (robonet.core.plugins)
    seed: int = bounded(0, ge=0)
    threads: int = bounded(1, ge=1)
    terrain: TerrainSpec = field(default_factory=lambda: TerrainSpec(name="flat"))
    space: SpaceConfig = field(default_factory=SpaceConfig)
    generator: GeneratorConfig = field(default_factory=GeneratorConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    rewards: list[RewardSpec] = field(default_factory=lambda: [RewardSpec(s) for s in (
        {"name": "rate", "mode": "projected", "full_budget": 5_000_000, "window": 0.5, "anchor": "fit"},
        {"name": "cost_penalty", "weight": 100.0},
        {"name": "log_reward", "kind": "exp", "scale": 0.01},
    )])
    final: FinalConfig = field(default_factory=FinalConfig)

    def __post_init__(self):
        # A chain in the wrong order would run without a word and train the generator on the wrong log R.
        check_chain([dict(r) for r in self.rewards])
        search_timesteps(self)   # a budget.total that leaves the search nothing: one line before any run

    def used_components(self) -> list[Any]:
        """The registered factories this config names (so that config.yaml can record where they come from)."""
        from robonet.envs.terrains import TERRAINS
        from robonet.rewards import BUDGETS

        found = [TERRAINS.get(self.terrain.name), *(REWARDS.get(r.name) for r in self.rewards)]
        return found + ([BUDGETS.get(self.budget.rule)] if self.budget.rule in BUDGETS else [])


def as_recorded(raw: dict[str, Any]) -> dict[str, Any]:
    """A run's ``config.yaml`` with the settings it predates at the values its run ran with
    (:func:`robonet.core.config.resolve` with ``recorded=True``): a run recorded before
    ``final.candidates`` existed took Algorithm 1's final batch; before ``final.finalists`` and
    ``final.quality_seeds``, no second look and no quality trainings; before ``final.second_look``, a
    second look was another seed at the candidate budget; before ``final.distinct``, finalists as close as any."""
    final = raw.get("final")
    final = dict(final) if isinstance(final, dict) else {}
    final.setdefault("candidates", "batch")
    final.setdefault("second_look", "seed")
    final.setdefault("finalists", final.get("top_k", FinalConfig.top_k))
    final.setdefault("quality_seeds", 0)
    final.setdefault("distinct", 0)
    return {**raw, "final": final}


def design_space(cfg: SpaceConfig) -> DesignSpace:
    """The recipe's ``space:`` section as a :class:`DesignSpace` (the same constructor a Python recipe calls)."""
    body = {"kinds": cfg.kinds} if cfg.kinds is not None else {}
    try:
        return DesignSpace(max_nodes=cfg.max_nodes, root_kind=cfg.root_kind, torso_radius=cfg.torso_radius,
                           initial=cfg.initial or (), **body,
                           options={"length": tuple(cfg.lengths), "size": tuple(cfg.sizes),
                                    "gear": tuple(cfg.gears), "cost": tuple(cfg.costs)})
    except (ValueError, TypeError) as err:
        raise ValueError(f"space: {' '.join(str(err).split())}") from None


@dataclass
class Parts:
    """Everything :func:`build` makes; a Python recipe may replace any part before running."""

    space: DesignSpace
    trainer: GFlowNetTrainer
    scorer: CandidateScorer
    pool: EvaluationPool
    final_pool: EvaluationPool
    archive: DesignArchive
    codesign: CoDesign


def build(cfg: Config, run_dir: str | Path) -> Parts:
    run_dir = Path(run_dir)
    terrain = cfg.terrain.key    # workers rebuild the terrain, parameters included, from this text
    space = design_space(cfg.space)
    g = cfg.generator
    budget_rule = budget_rule_of(cfg.budget, space)
    specs = reward_specs(cfg.rewards, budget_rule)
    reward = compose_rewards(specs)
    # The chain on a made-up batch now, so that a component's mistake is one line before any training.
    trial = trial_designs(space)
    dry_run(reward, [s["name"] for s in specs], trial_batch(trial, [budget_rule(d) for d in trial]))
    check_body_plan(space, terrain, cfg.evaluation.ppo.env)   # a torso that is down at once: refused before training
    for line in full_budget_warnings(cfg):
        print(f"robonet: warning: {line}", file=sys.stderr)
    temperature = make_temperature(g.temperature_spec())
    schedules = [m for m in reward.modules() if isinstance(m, BetaSchedule)]
    if not isinstance(temperature, float) and temperature.schedule not in schedules:
        schedules.append(temperature.schedule)

    archive = DesignArchive(run_dir / "archive.sqlite", run_id=f"seed{cfg.seed}")
    # The final trainings go to the same file under their own run id, so each count stays exact.
    final_archive = DesignArchive(run_dir / "archive.sqlite", run_id=f"seed{cfg.seed}-final")
    e = cfg.evaluation
    pool_args = dict(backend=e.backend, num_workers=e.workers, archive=archive, time_limit_s=e.time_limit_s,
                     address=e.address, imports=cfg.imports)
    shared = None
    if e.policy == "shared":   # candidates fine-tune one policy; the workers save their fine-tunes for merging
        shared = SharedPolicy(e.shared, e.ppo, space, weights_dir=run_dir / "shared")
    pool = EvaluationPool(shared.evaluator() if shared is not None else PPOEvaluator(e.ppo), **pool_args)
    # "run": a final training is never served from a candidate's row (its policy must be trained and
    # saved), only from the final stage's own rows when it resumes.
    # Each K-training is one seed's: a design's selection and quality trainings are distinct evaluations.
    final_args = {**pool_args, "time_limit_s": None, "archive": final_archive, "cache": "run", "seed_in_key": True}
    final_pool = EvaluationPool(PPOEvaluator(e.ppo, keep_policy=True, policy_dir=str(run_dir / "policies")),
                                **final_args)
    # With a shared policy the final stage can also fine-tune the last shared weights for K (reported beside).
    final_shared_pool = (EvaluationPool(shared.evaluator(), **final_args)
                         if shared is not None and cfg.final.shared_finetune else None)
    scorer = CandidateScorer(pool, budget_rule, reward, terrain, seed=cfg.seed)
    f = cfg.final
    final = FinalStage(scorer, final_pool, budget=f.budget, top_k=f.top_k, finalists=f.finalists,
                       quality_seeds=f.quality_seeds, candidates=f.candidates, efficiency_points=f.efficiency_points,
                       archive=archive, rank_by=f.rank_by, model=f.model, second_look=f.second_look,
                       distinct=f.distinct)
    trainer = g.make_trainer(space, cfg.seed, temperature)
    codesign = CoDesign(trainer, scorer, final, iterations=g.iterations, schedules=schedules, run_dir=run_dir,
                        archive=archive, final_batch_size=f.batch_size, shared=shared,
                        final_shared_pool=final_shared_pool, checkpoint_every=g.checkpoint_every,
                        progress=g.progress, logger=_tensorboard(run_dir),
                        search_timesteps=search_timesteps(cfg))
    return Parts(space, trainer, scorer, pool, final_pool, archive, codesign)


def reward_specs(rewards: Sequence[RewardSpec], budget_rule) -> list[dict[str, Any]]:
    """The recipe's reward entries as a run composes them: the cost penalty normalises by the budget
    rule unless the entry gives its own ``reference``."""
    specs = [dict(s) for s in rewards]
    for s in specs:
        if s.get("name") == "cost_penalty":
            s.setdefault("reference", budget_rule)
    return specs


def search_timesteps(cfg: Config) -> int | None:
    """``budget.total`` less the most the final stage can spend: what the candidates may spend."""
    total, f = cfg.budget.total, cfg.final
    if total is None:
        return None
    finetune = cfg.evaluation.policy == "shared" and f.shared_finetune
    reserved = timesteps_at_most(candidate_cap=cfg.budget.cap, batch_size=f.batch_size or cfg.generator.batch_size,
                                 candidates=f.candidates, finalists=f.finalists, top_k=f.top_k,
                                 quality_seeds=f.quality_seeds, budget=f.budget, finetune=finetune,
                                 second_look=f.second_look)
    if total <= reserved:
        tune = " + a shared-policy fine-tune" if finetune else ""
        if f.second_look == "full" and f.finalists > f.top_k:
            trainings = f"{f.finalists} + {f.top_k} x ({f.quality_seeds}{tune})"
        else:
            trainings = f"{f.top_k} x (1 + {f.quality_seeds}{tune})"
        raise ValueError(f"budget.total {total:,} leaves the search nothing: the final stage alone may spend "
                         f"{reserved:,} (a fresh batch or seed look at the cap {cfg.budget.cap:,}, and "
                         f"{trainings} trainings of K = {f.budget:,}); give more, or null for no bound")
    return total - reserved


#: ``rate.full_budget`` beyond these multiples of the final budget K, or of the candidates' cap, is warned about.
FULL_BUDGET_PER_K, FULL_BUDGET_PER_CAP = 4, 20


def full_budget_warnings(cfg: Config) -> list[str]:
    """Lines about a ``rate`` (mode ``projected``) whose ``full_budget`` a shrunken recipe left behind.

    The projection stands for "the return after a full training", which the final stage's K is. A
    profile that shrinks the budgets but keeps ``full_budget`` projects every curve far beyond
    anything the run trains: more than :data:`FULL_BUDGET_PER_K` × K (K > 0), or more than
    :data:`FULL_BUDGET_PER_CAP` × the candidates' cap (the shipped recipes stay within 4 × K = K
    and 11 × the cap). Not an error: a recipe may mean it; but it is said.
    """
    lines = []
    for spec in cfg.rewards:
        if spec.name != "rate" or spec.get("mode", "projected") != "projected" or spec.get("full_budget") is None:
            continue
        full, k, cap = float(spec["full_budget"]), cfg.final.budget, cfg.budget.cap
        if k > 0 and full > FULL_BUDGET_PER_K * k:
            lines.append(f"rewards rate.full_budget {full:g} is {full / k:.0f}x the final budget K = {k}: each "
                         f"candidate's curve is projected to {full:g} timesteps, far beyond the final training; "
                         f"--set rewards.rate.full_budget={k} matches them")
        elif full > FULL_BUDGET_PER_CAP * cap:
            lines.append(f"rewards rate.full_budget {full:g} is {full / cap:.0f}x the candidates' cap "
                         f"budget.cap = {cap}: every curve is projected {full / cap:.0f}x beyond its training")
    return lines


def budget_rule_of(cfg: BudgetConfig, space: DesignSpace):
    common = {"granularity": cfg.granularity, "cap": cfg.cap}
    if cfg.rule == "fixed":
        return make_budget("fixed", timesteps=cfg.cap)
    if cfg.rule == "cost_coded":
        return make_budget("cost_coded", base=cfg.base, per_cost=cfg.per_cost, space=space, **common)
    if cfg.rule == "per_node":
        return make_budget("per_node", base=cfg.base, per_node=cfg.per_node, space=space, **common)
    # Any other registered rule takes the common arguments (a user's own rule, registered by name).
    return make_budget(cfg.rule, **common)


def _tensorboard(run_dir: Path):
    try:
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    except (ImportError, ModuleNotFoundError):  # tensorboard is optional; metrics.csv always exists
        return None


def run(cfg: Config, out_dir: str | Path, resume: bool = False) -> dict[str, Any]:
    """Run Algorithm 1 for a config and write summary.json and the plots into ``out_dir``."""
    from robonet.rundir.figures import plot_run

    start = time.perf_counter()
    out_dir = prepare_run(cfg, out_dir)
    parts = build(cfg, out_dir)
    try:
        summary = parts.codesign.run(resume=resume)
    finally:
        parts.pool.close()
        parts.final_pool.close()
        if parts.codesign.final_shared_pool is not None:
            parts.codesign.final_shared_pool.close()
    summary.update({"experiment": "codesign", "seed": cfg.seed, "terrain": cfg.terrain.key,
                    "sampler": cfg.generator.sampler, "policy": cfg.evaluation.policy, "session_wall_s": time.perf_counter() - start})
    write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")   # whole, or not at all
    plot_run(out_dir, make_terrain(cfg.terrain.name, **cfg.terrain.params))
    if cfg.final.video_frames:
        _film_best(summary, out_dir / f"best.{cfg.final.video_format}",
                   make_terrain(cfg.terrain.name, **cfg.terrain.params), cfg.final.video_frames, cfg.generator.progress)
    parts.archive.close()
    parts.final_pool.archive.close()
    return summary


def _film_best(summary: dict[str, Any], video: Path, terrain, frames: int, progress: bool) -> None:
    """``final.video_frames``: the best design's policy walking, as ``best.mp4`` (``final.video_format: gif``:
    ``best.gif``; ``robonet play`` does the same). A machine that cannot render (no GL, no imageio-ffmpeg)
    gets one line on stderr; the run itself has succeeded."""
    import sys

    from robonet.envs.design import RobotDesign
    from robonet.evaluation.film import play
    from robonet.evaluation.networks import load_policy

    best = next((b for b in summary.get("best", []) if b.get("policy")), None)
    if best is None:
        print("robonet: no video: no finally trained design has a saved policy", file=sys.stderr)
        return
    try:
        state = load_policy(video.parent / best["policy"])
        played = play(state, RobotDesign.from_dict(best["design"]), terrain, video, frames=frames, progress=progress)
    except Exception as err:  # noqa: BLE001 - e.g. no GL context here; the run's results are all written
        print(f"robonet: no video of the best design ({type(err).__name__}: {' '.join(str(err).split())[:200]}); "
              f"`robonet play {video.parent} -o {video}` retries it", file=sys.stderr)
        return
    if progress:
        print(f"wrote {played.path} ({played.frames} frames)")
