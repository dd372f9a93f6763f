"""A found design as a Gymnasium environment: ``make_gym(design)`` or ``gymnasium.make("robonet/Design-v0", ...)``.

:class:`DesignGymEnv` is a ``gymnasium.Env`` around a one-copy :class:`LocomotionEnv`, so its
physics, reward, termination (the torso touching the ground, or the physics blowing up) and
truncation (``max_episode_steps``) are the ones a candidate was judged and trained on, step for
step: the same seed and actions give the same observations and rewards
(``tests/test_gym_env.py``). It passes ``gymnasium.utils.env_checker.check_env``. Any Gymnasium
learner (Stable-Baselines3, CleanRL's scripts, a plain loop) trains a design with it::

    import gymnasium as gym
    import robonet.envs                       # registers robonet/Design-v0
    env = gym.make("robonet/Design-v0", design="runs/flat-quick/seed0/export/design_1.json", terrain="flat")

The episode is truncated inside the env (``info`` has no ``TimeLimit.truncated``; the
registration sets no ``max_episode_steps``). ``info`` carries ``forward_distance`` (m since the
reset, along the terrain's forward direction) and ``forward_speed`` (m/s over the last step).
``render_mode="rgb_array"`` returns frames of a camera that follows the robot
(:class:`~robonet.envs.camera.FrameRenderer`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from robonet.envs.design import RobotDesign
from robonet.envs.gym_registration import GYM_ID, register_gym
from robonet.envs.locomotion import LocomotionEnv
from robonet.envs.locomotion_settings import LocomotionSettings
from robonet.envs.terrains import Terrain

__all__ = ["DesignGymEnv", "GYM_ID", "make_gym", "register_gym"]


def _design(design: RobotDesign | str | Path) -> RobotDesign:
    if isinstance(design, RobotDesign):
        return design
    if isinstance(design, Path) or (isinstance(design, str) and not design.lstrip().startswith("{")):
        path = Path(design)
        if not path.is_file():
            raise FileNotFoundError(f"design file {str(design)!r} does not exist")
        design = path.read_text()
    if isinstance(design, str):
        return RobotDesign.from_json(design)
    raise TypeError(f"design must be a RobotDesign, its JSON or a path to a design JSON file, got {design!r}")


class DesignGymEnv(gymnasium.Env):
    """One design walking on one terrain, as a Gymnasium env: LocomotionEnv's task, one copy.

    Observations are float32 vectors of ``LocomotionEnv.obs_dim``; actions float32 vectors in
    [-1, 1] of one entry per actuator. ``reset(seed=s)`` draws the spawn noise from the same
    generator a ``LocomotionEnv(..., seed=s)`` would, so both start in the same state.

    Args:
        design: the robot: a :class:`RobotDesign`, its JSON text, or the path of a design JSON file
            (``robonet export`` writes ``design_<i>.json``).
        terrain: a registered terrain name, a :class:`Terrain`, or ``{"name": ..., **params}``.
        render_mode: ``None`` or ``"rgb_array"`` (frames of a camera that follows the robot).
        width, height: the frame size of ``render()``.
        settings: the task's options (:class:`LocomotionSettings`); a policy trained by robonet
            records its own (``load_policy(path)["config"]["env"]``).
        **overrides: :class:`LocomotionSettings` fields, e.g. ``max_episode_steps=500`` or
            ``**ANT_V5_REWARD`` for Gymnasium Ant-v5's reward weights.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, design: RobotDesign | str | Path, terrain: str | Terrain | dict = "flat", *,
                 render_mode: str | None = None, width: int = 480, height: int = 360,
                 settings: LocomotionSettings | None = None, **overrides: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not allowed; use None or 'rgb_array'")
        self.locomotion = LocomotionEnv(_design(design), terrain, num_envs=1, settings=settings, **overrides)
        env = self.locomotion
        self.metadata = {**self.metadata, "render_fps": round(1.0 / env.dt)}
        self.observation_space = spaces.Box(-np.inf, np.inf, (env.obs_dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (env.action_dim,), dtype=np.float32)
        self.render_mode, self.width, self.height = render_mode, int(width), int(height)
        self._renderer = None

    @property
    def design(self) -> RobotDesign:
        return self.locomotion.design

    @property
    def terrain(self) -> Terrain:
        return self.locomotion.terrain

    @property
    def data(self):
        """The ``MjData`` being stepped (for inspection or rendering; do not step it yourself)."""
        return self.locomotion.data(0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.locomotion.set_generator(self.np_random)   # the spawn noise comes from Gymnasium's generator
        out = self.locomotion.reset()
        return out["observation"][0].numpy().copy(), self._info(out)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        td = TensorDict({"action": torch.from_numpy(action.copy())[None]}, batch_size=[1])
        out = self.locomotion.step(td)["next"]
        return (out["observation"][0].numpy().copy(), float(out["reward"][0, 0]), bool(out["terminated"][0, 0]),
                bool(out["truncated"][0, 0]), self._info(out))

    @staticmethod
    def _info(out: TensorDict) -> dict[str, float]:
        return {"forward_distance": float(out["forward_distance"][0, 0]),
                "forward_speed": float(out["forward_speed"][0, 0])}

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() was called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self._renderer is None:
            from robonet.envs.camera import FrameRenderer

            self._renderer = FrameRenderer(self.locomotion.model, self.locomotion.forward_direction,
                                           self.width, self.height, track=True)
        return self._renderer(self.data)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if not self.locomotion.is_closed:
            self.locomotion.close()


def make_gym(design: RobotDesign | str | Path, terrain: str | Terrain | dict = "flat", **kwargs: Any) -> DesignGymEnv:
    """A :class:`DesignGymEnv` (the keyword arguments are its own)."""
    return DesignGymEnv(design, terrain, **kwargs)
