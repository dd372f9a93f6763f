"""The generator's settings, one section (``generator:``) shared by every experiment's recipe.

A field's bounds are :func:`robonet.core.config.bounded`'s, which the recipe loader
(:func:`robonet.core.config.from_dict`) checks with the field's type, so a bad value is one line
naming it before any work starts.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

from robonet.core.config import bounded
from robonet.envs.design import DesignSpace
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.design_ppo import DesignPPOConfig, DesignPPOTrainer
from robonet.gflownet.policy import GraphPolicy
from robonet.gflownet.sampling import RandomSearch
from robonet.gflownet.trainer import GFlowNetTrainer


@dataclass
class BetaScheduleConfig:
    """Eq. 6's schedule: β_init, the decay d_v per ``step_size`` (d_s) iterations, after ``delay`` (d_d)."""

    beta_init: float = bounded(gt=0)
    decay: float = bounded(ge=0)
    step_size: float = bounded(1.0, gt=0)
    delay: float = bounded(0.0, ge=0)


@dataclass
class TemperatureConfig:
    """A sampling temperature ``offset + scale · β(t)`` (default 1 + β: from 2 towards 1, on-policy)."""

    schedule: BetaScheduleConfig
    offset: float = bounded(1.0, ge=0)
    scale: float = bounded(1.0, ge=0)


@dataclass
class ActiveConfig:
    """The active sampler (``sampler: active``, :class:`~robonet.gflownet.active.ActiveGFlowNet`): a score
    model fitted on every evaluation, ``steps`` generator steps a round on its acquisition, and the
    ``oversample`` × B drawn candidates' best by acquisition sent to the pool, with ``local`` × B
    one-edit neighbours of the model's best designs among them (0: the draws alone), made in
    ``climb`` rounds (each after the first edits the best by acquisition so far)."""

    model: Literal["gp", "mlp", "ridge"] = "gp"
    acquisition: Literal["ucb", "ei"] = "ucb"
    kappa: float = bounded(0.1, ge=0)
    xi: float = bounded(0.0, ge=0)
    steps: int = bounded(20, ge=1)   # 40 cost 13.5-17 % of a two-worker iteration (docs/generator.md)
    oversample: int = bounded(5, ge=1)
    local: int = bounded(5, ge=0)    # 5 beat 0 on three of the search benchmark's four pairs (docs/generator.md)
    climb: int = bounded(1, ge=1)    # rounds of those edits: up to `climb` links from the evaluated designs


@dataclass
class GeneratorConfig:
    """The GFlowNet generator: its policy network, its objective and optimiser, and its sampler.

    Args:
        sampler: ``gflownet`` (Trajectory Balance on log R), ``random`` (uniform designs, no
            learning: the random-search baseline), ``transform2act`` (PPO on the design policy,
            rewarded by the candidates' scores: the Transform2Act-style baseline, docs/baselines.md)
            or ``active`` (the GFlowNet trained between evaluations on a score model's acquisition,
            every evaluation replayed: ``active``'s settings, docs/generator.md).
        batch_size: designs sampled per iteration.
        iterations: generator iterations in all.
        lr: Adam learning rate of the policy; ``lr_log_z`` that of log Z.
        lr_decay_to: both learning rates fall along a cosine over ``iterations`` to this fraction
            of their start (1: constant).
        hidden, layers, joint_rank: the :class:`GraphPolicy`'s width, message-passing rounds and
            the rank of its factorised option head.
        temperature: a number, or a :class:`TemperatureConfig` (an annealed β schedule, Eq. 6).
        epsilon: ε-uniform mixing over legal actions while sampling.
        grad_clip: gradient-norm clip (null: none).
        loss: the objective: ``tb`` (Trajectory Balance), ``subtb`` (Sub-Trajectory Balance) or
            ``db`` (Detailed Balance); ``subtb_lambda`` is SubTB's λ.
        updates: optimiser steps per sampled batch.
        replay, replay_capacity: trajectories of the best designs seen joining each batch, and how
            many of the best distinct designs are kept for it (0: no replay).
        checkpoint_every: a checkpoint every this many iterations and after the last (0: never).
        progress: show a progress bar.
        design_ppo: the design policy's PPO settings (``sampler: transform2act`` only).
        active: the active sampler's settings (``sampler: active`` only).
    """

    sampler: Literal["gflownet", "random", "transform2act", "active"] = "gflownet"
    batch_size: int = bounded(32, ge=1)
    iterations: int = bounded(400, ge=1)
    lr: float = bounded(3e-3, gt=0)
    lr_log_z: float = bounded(0.1, gt=0)
    lr_decay_to: float = bounded(0.05, gt=0, le=1)
    hidden: int = bounded(64, ge=1)
    layers: int = bounded(3, ge=1)
    joint_rank: int = bounded(8, ge=1)
    temperature: float | TemperatureConfig = bounded(1.0, gt=0)
    epsilon: float = bounded(0.0, ge=0, le=1)
    grad_clip: float | None = bounded(10.0, gt=0)
    loss: Literal["tb", "subtb", "db"] = "tb"
    subtb_lambda: float = bounded(0.9, gt=0)
    updates: int = bounded(4, ge=1)
    replay: int = bounded(16, ge=0)
    replay_capacity: int = bounded(64, ge=1)
    checkpoint_every: int = bounded(1, ge=0)
    progress: bool = True
    design_ppo: DesignPPOConfig = field(default_factory=DesignPPOConfig)
    active: ActiveConfig = field(default_factory=ActiveConfig)

    def unread_settings(self) -> tuple[str, ...]:
        """The settings this ``sampler`` never reads: two runs that differ only in these compute the
        same designs (random search learns nothing, and samples at ε = 1 whatever the temperature;
        the Transform2Act-style PPO has no log Z, TB-family loss or replay; TB never reads
        ``design_ppo``). The network's shape is read by all three: it draws from the seeded stream."""
        learning = ("lr", "lr_log_z", "lr_decay_to", "grad_clip", "loss", "subtb_lambda", "updates", "replay",
                    "replay_capacity")
        if self.sampler == "random":
            return (*learning, "temperature", "epsilon", "design_ppo", "active")
        if self.sampler == "transform2act":
            return (*(k for k in learning if k not in ("lr", "grad_clip")), "active")
        if self.sampler == "active":   # one update a step, every evaluation replayed
            return ("design_ppo", "updates", "replay_capacity")
        return ("design_ppo", "active")

    def temperature_spec(self) -> float | dict:
        """The temperature in the form :func:`robonet.rewards.make_temperature` takes (a number or a mapping)."""
        return self.temperature if isinstance(self.temperature, float) else asdict(self.temperature)

    def make_trainer(self, space: DesignSpace, seed: int,
                     temperature: float | object) -> GFlowNetTrainer | DesignPPOTrainer | RandomSearch:
        """A seeded :class:`GraphPolicy` and its learner (:class:`GFlowNetTrainer`, or
        :class:`DesignPPOTrainer` with ``sampler: transform2act``), sampling at ``temperature``
        (this config's ``temperature`` once built, e.g. by :func:`robonet.rewards.make_temperature`)."""
        import torch

        torch.manual_seed(seed)
        env = DesignEnv(space, batch_size=self.batch_size, seed=seed)
        policy = GraphPolicy(env, hidden=self.hidden, layers=self.layers, joint_rank=self.joint_rank)
        if self.sampler == "random":
            return RandomSearch(env, policy, batch_size=self.batch_size, seed=seed)
        if self.sampler == "transform2act":
            return DesignPPOTrainer(env, policy, self.design_ppo, batch_size=self.batch_size, lr=self.lr,
                                    temperature=temperature, epsilon=self.epsilon, seed=seed, grad_clip=self.grad_clip)
        active = self.sampler == "active"
        trainer = GFlowNetTrainer(env, policy, batch_size=self.batch_size, lr=self.lr, lr_log_z=self.lr_log_z,
                                  temperature=temperature, epsilon=self.epsilon, seed=seed, grad_clip=self.grad_clip,
                                  loss=self.loss, subtb_lambda=self.subtb_lambda,
                                  # the active sampler takes steps x iterations steps: decay over those
                                  lr_decay_steps=self.iterations * (self.active.steps if active else 1),
                                  lr_decay_to=self.lr_decay_to, updates=1 if active else self.updates,
                                  replay=max(self.replay, 1) if active else self.replay,
                                  replay_capacity=self.replay_capacity, replay_kind="full" if active else "best")
        if not active:
            return trainer
        from robonet.gflownet.active import ActiveGFlowNet
        from robonet.gflownet.score_model import make_score_model

        a = self.active
        return ActiveGFlowNet(trainer, make_score_model(a.model, seed=seed), acquisition=a.acquisition, kappa=a.kappa,
                              xi=a.xi, steps=a.steps, oversample=a.oversample, local=a.local,
                              climb=a.climb)
