"""The generator's learner: samples trajectories from a :class:`GraphPolicy` and takes Trajectory Balance steps.

It owns the policy, its optimiser, the sampler's random generator and the exploration head, and
nothing of the loop around it: the caller asks for a batch (:meth:`GFlowNetTrainer.sample`),
computes the log-rewards however it likes, and hands both back (:meth:`GFlowNetTrainer.train_step`).
:class:`~robonet.gflownet.run.GFlowNetRun` is such a loop, with a log and checkpoints.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from tensordict import TensorDictBase

from robonet.envs.design_env import DesignEnv
from robonet.gflownet.loss import TrajectoryBalanceLoss, first_done
from robonet.gflownet.policy import GraphPolicy, make_actor
from robonet.gflownet.sampling import DesignSampler


class GFlowNetTrainer(DesignSampler):
    """Trains a :class:`GraphPolicy` with Trajectory Balance on log-rewards of terminal designs.

    Sampling uses ``temperature`` and ε-uniform mixing; the loss always uses the model's own
    log-probabilities (off-policy TB), so the sampling temperature never biases what is learnt.
    Deterministic under ``seed`` (the policy's initialisation is the caller's to seed).

    Args:
        env: the :class:`DesignEnv` whose design space the policy builds in (its batch size is
            the default batch; other sizes get their own env on demand).
        policy: the :class:`GraphPolicy` to train; its ``log_z`` is the TB partition parameter.
        batch_size: trajectories per :meth:`sample` call unless told otherwise.
        lr: Adam learning rate of the policy's weights.
        lr_log_z: Adam learning rate of log Z (larger: it has one scalar to travel far).
        temperature: a float, or an object with a float ``.value`` (a schedule, read at each sample).
        epsilon: ε of the ε-uniform mixing over legal actions.
        seed: seeds the sampler's own random generator.
        init_log_z: ``"batch"`` sets log Z, at the first step, to the value that minimises the
            first batch's loss, so an unknown reward scale does not cost thousands of log Z steps;
            ``None`` keeps the policy's initial log Z.
        grad_clip: the gradient norm is clipped to this (``None``: no clipping).
    """

    def __init__(self, env: DesignEnv, policy: GraphPolicy, *, batch_size: int = 32, lr: float = 1e-3,
                 lr_log_z: float = 0.1, temperature: float | Any = 1.0, epsilon: float = 0.0, seed: int = 0,
                 init_log_z: str | None = "batch", grad_clip: float | None = 10.0):
        if init_log_z not in ("batch", None):
            raise ValueError(f"init_log_z must be 'batch' or None, got {init_log_z!r}")
        super().__init__(env, policy, batch_size=batch_size, temperature=temperature, epsilon=epsilon, seed=seed)
        self.grad_clip = grad_clip
        self.loss = TrajectoryBalanceLoss(make_actor(policy, env), policy.log_z)
        others = [p for p in policy.parameters() if p is not policy.log_z]
        self.optimizer = torch.optim.Adam([{"params": others, "lr": lr}, {"params": [policy.log_z], "lr": lr_log_z}])
        self._init_log_z = init_log_z == "batch"

    def train_step(self, trajectories: TensorDictBase, log_reward: torch.Tensor | Iterable[float]) -> dict[str, float]:
        """One optimiser step of Trajectory Balance on ``trajectories`` with terminal ``log_reward [B]``."""
        log_reward = torch.as_tensor(log_reward, dtype=torch.float32).reshape(-1)
        B = trajectories.shape[0]
        if log_reward.shape[0] != B:
            raise ValueError(f"log_reward has {log_reward.shape[0]} values for {B} trajectories")
        if not torch.isfinite(log_reward).all():
            raise ValueError(f"log_reward must be finite, got {log_reward[~torch.isfinite(log_reward)][:3].tolist()}")
        keys = self.loss.tensor_keys
        terminal = first_done(trajectories.get(keys.done).reshape(trajectories.shape))
        trajectories.set(keys.log_reward, torch.where(terminal, log_reward[:, None], 0.0)[..., None])
        if self._init_log_z:
            with torch.no_grad():
                self.policy.log_z.fill_(float(self.loss(trajectories)["log_z_opt"]))
            self._init_log_z = False
        out = self.loss(trajectories)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss_tb"].backward()
        metrics = {k: float(v.detach()) for k, v in out.items()}
        if self.grad_clip is not None:
            metrics["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip))
        self.optimizer.step()
        return metrics

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Policy, optimiser, the pending log Z initialisation and every random state sampling reads."""
        return {
            "init_log_z_pending": self._init_log_z,
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "rng": self.rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.load_rng_state(state["rng"])
        self._init_log_z = state["init_log_z_pending"]
