"""What every learner of the design policy shares: sampling whole design trajectories, and its random state."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import ExplorationType, set_exploration_type

from robonet.envs.design import RobotDesign
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.policy import ExplorationHead, GraphPolicy, make_actor

__all__ = ["DesignSampler", "RandomSearch"]


class DesignSampler:
    """Samples design trajectories from a :class:`GraphPolicy`, with a temperature and ε-uniform mixing.

    The base of the generator's learners (:class:`~robonet.gflownet.trainer.GFlowNetTrainer`,
    :class:`~robonet.gflownet.design_ppo.DesignPPOTrainer`): they differ in how they learn, not in
    how they sample.

    Args:
        env: the :class:`DesignEnv` whose design space the policy builds in (other batch sizes
            than ``batch_size`` are :meth:`DesignEnv.resized` copies).
        policy: the design policy.
        batch_size: trajectories per :meth:`sample` call unless told otherwise.
        temperature: a float, or an object with a float ``.value`` (a schedule, read at each sample).
        epsilon: ε of the ε-uniform mixing over legal actions.
        seed: seeds the sampler's own random generator.
    """

    def __init__(self, env: DesignEnv, policy: GraphPolicy, *, batch_size: int = 32, temperature: float | Any = 1.0,
                 epsilon: float = 0.0, seed: int = 0):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.space, self.policy, self.batch_size = env.space, policy, batch_size
        self._env = env
        self.generator = torch.Generator().manual_seed(seed)
        self.head = ExplorationHead(temperature, epsilon)
        # The sampler keeps only its action and log-probability: learners recompute logits with grad.
        self.sampler = make_actor(policy, env, self.head, generator=self.generator).select_out_keys(
            "action", "action_log_prob")

    @property
    def temperature(self) -> float:
        """The sampling temperature now (a schedule's current value)."""
        return ExplorationHead.resolve(self.head.temperature)

    def env(self, batch_size: int | None = None) -> DesignEnv:
        """The sampler's env at ``batch_size`` (:meth:`DesignEnv.resized`)."""
        return self._env.resized(batch_size or self.batch_size)

    def sample(self, batch_size: int | None = None, *, temperature: float | Any | None = None,
               epsilon: float | None = None, uniform: bool = False) -> tuple[TensorDictBase, list[RobotDesign]]:
        """Sample ``batch_size`` whole trajectories ``[B, T]`` and their terminal designs.

        ``temperature``/``epsilon`` override the sampler's for this call; ``uniform=True`` samples
        uniformly over the legal actions (the random-search baseline).
        """
        env = self.env(batch_size or self.batch_size)
        saved = self.head.temperature, self.head.epsilon
        if temperature is not None:
            self.head.temperature = temperature
        if epsilon is not None or uniform:
            self.head.epsilon = 1.0 if uniform else epsilon
        try:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = env.grow(self.sampler)
        finally:
            self.head.temperature, self.head.epsilon = saved
        return td, env.terminal_designs(td)

    def rng_state(self) -> dict[str, Any]:
        """Every random state sampling reads (the sampler's generator, torch's, Python's, NumPy's)."""
        return {"sampler": self.generator.get_state(), "torch": torch.get_rng_state(),
                "python": random.getstate(), "numpy": np.random.get_state()}

    def load_rng_state(self, rng: dict[str, Any]) -> None:
        self.generator.set_state(rng["sampler"])
        torch.set_rng_state(rng["torch"])
        random.setstate(rng["python"])
        np.random.set_state(rng["numpy"])


class RandomSearch(DesignSampler):
    """The random-search baseline as a learner that never learns: every design is drawn uniformly.

    Uniform over the legal actions at each step of the growth (ε = 1), whatever the temperature
    asked for, so its designs depend on the seed alone. It declares ``learns_from = None``: the
    loop gives it nothing to learn from, and it logs no loss.

    Args:
        env, policy, batch_size, seed: as :class:`DesignSampler` (the policy's logits are never used).
    """

    learns_from = None

    def __init__(self, env: DesignEnv, policy: GraphPolicy, *, batch_size: int = 32, seed: int = 0, **_: Any):
        super().__init__(env, policy, batch_size=batch_size, temperature=1.0, epsilon=1.0, seed=seed)

    def sample(self, batch_size: int | None = None, *, temperature: float | Any | None = None,
               epsilon: float | None = None, uniform: bool = True) -> tuple[TensorDictBase, list[RobotDesign]]:
        return super().sample(batch_size, uniform=True)

    def train_step(self, trajectories: TensorDictBase, target: Any) -> dict[str, float]:
        raise TypeError("RandomSearch learns nothing (learns_from is None); the loop must not call train_step")

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.load_rng_state(state["rng"])

