"""What a candidate is judged on and how it is simulated: the options of :class:`LocomotionEnv`.

:class:`LocomotionSettings` is the one place the defaults are written down (the paper's reading of
Ant-v5); the env's keyword arguments and the PPO evaluator's ``env`` settings both start from it,
and a recipe's ``evaluation.ppo.env`` section is checked against its typed fields.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import mujoco
import numpy as np

from robonet.core.validate import is_real, is_whole

__all__ = ["ANT_V5_REWARD", "INTEGRATORS", "LocomotionSettings"]

ANT_V5_REWARD = {"healthy_reward": 1.0, "forward_reward_weight": 1.0, "ctrl_cost_weight": 0.5,
                 "contact_cost_weight": 5e-4}
"""Gymnasium Ant-v5's reward weights: ``LocomotionEnv(design, **ANT_V5_REWARD)``."""

INTEGRATORS = {
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
}
"""MuJoCo integrators by the name a setting gives."""


def positive_int(name: str, value) -> int:
    if not is_whole(value) or value < 1:
        raise ValueError(f"{name}={value!r} is not allowed; it must be an integer >= 1")
    return int(value)


def _finite_float(name: str, value) -> float:
    if not is_real(value) \
            or not math.isfinite(value):
        raise ValueError(f"{name}={value!r} is not allowed; it must be a finite number")
    return float(value)


@dataclass(frozen=True)
class LocomotionSettings:
    """The task a design is judged on and how it is simulated: every option of :class:`LocomotionEnv`.

    The defaults are the paper's reading of Ant-v5: forward speed plus a healthy reward of 0.5
    per step, no control or contact cost, 1,000-step episodes, RK4. This is the one place they
    are written down; the PPO evaluator's ``env`` settings and the env's keyword arguments both
    start from here.

    Args:
        max_episode_steps: steps before an episode is truncated (bootstrapped, not a failure).
        frame_skip: MuJoCo steps of 0.01 s per env step (5: the env runs at 20 Hz, like Ant-v5).
        healthy_reward: paid every step the torso has not touched the ground.
        forward_reward_weight: weight of the torso's speed along the terrain's forward direction.
        ctrl_cost_weight: weight of the squared action norm (Ant-v5: 0.5; the paper's reading: 0).
        contact_cost_weight: weight of the squared clipped external forces (Ant-v5: 5e-4).
        integrator: one of :data:`INTEGRATORS`; RK4 is Ant-v5's (docs/evaluation.md compares).
        reset_noise_scale: half-width of the uniform noise on the spawn pose, std of the one on
            the velocities.
        include_contact_forces: append the clipped external forces of every body to the
            observation (Ant-v5's full observation).
        num_threads: threads stepping the copies (``mj_step`` releases the GIL); the result does
            not depend on it.
        max_speed: a torso faster than this (m/s) is physics diverging: the episode ends unpaid.
        node_observations: also return the robot as a padded tree of per-node tokens
            (:mod:`robonet.envs.node_observation`), the input of a policy shared by every design.
    """

    max_episode_steps: int = 1000
    frame_skip: int = 5
    healthy_reward: float = 0.5
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 0.0
    contact_cost_weight: float = 0.0
    integrator: str = "RK4"
    reset_noise_scale: float = 0.1
    include_contact_forces: bool = False
    num_threads: int = 1
    max_speed: float = 50.0
    node_observations: bool = False

    # Always written by to_dict(); the other fields only when they differ from their defaults, so
    # a configuration that leaves an option alone keeps its archive cache key when options are added.
    KEY_FIELDS: ClassVar[tuple[str, ...]] = ("max_episode_steps", "healthy_reward", "forward_reward_weight", "ctrl_cost_weight",
                  "contact_cost_weight", "integrator", "reset_noise_scale")

    def __post_init__(self):
        for name in ("max_episode_steps", "frame_skip", "num_threads"):
            object.__setattr__(self, name, positive_int(name, getattr(self, name)))
        for name in ("healthy_reward", "forward_reward_weight", "ctrl_cost_weight", "contact_cost_weight",
                     "reset_noise_scale", "max_speed"):
            object.__setattr__(self, name, _finite_float(name, getattr(self, name)))
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; allowed: {list(INTEGRATORS)}")
        if not self.reset_noise_scale >= 0:
            raise ValueError(f"reset_noise_scale={self.reset_noise_scale!r} is not allowed; it must be >= 0")
        if not self.max_speed > 0:
            raise ValueError(f"max_speed={self.max_speed!r} is not allowed; it must be > 0 (m/s)")
        if not isinstance(self.include_contact_forces, (bool, np.bool_)):
            raise ValueError(f"include_contact_forces={self.include_contact_forces!r} is not allowed; "
                             f"it must be true or false")
        object.__setattr__(self, "include_contact_forces", bool(self.include_contact_forces))
        if not isinstance(self.node_observations, (bool, np.bool_)):
            raise ValueError(f"node_observations={self.node_observations!r} is not allowed; it must be true or false")
        object.__setattr__(self, "node_observations", bool(self.node_observations))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LocomotionSettings:
        """Settings from a (partial) mapping: the keys it gives, over the defaults."""
        return cls().replace(**d)

    def replace(self, **changes: Any) -> LocomotionSettings:
        """A copy with ``changes``; an unknown name is a ValueError that lists the allowed ones."""
        names = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise ValueError(f"unknown LocomotionEnv settings {unknown}; allowed: {names}")
        return dataclasses.replace(self, **changes) if changes else self

    def to_dict(self) -> dict[str, Any]:
        """The :data:`KEY_FIELDS` and every other field that differs from its default."""
        default = LocomotionSettings()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name in self.KEY_FIELDS or getattr(self, f.name) != getattr(default, f.name)}
