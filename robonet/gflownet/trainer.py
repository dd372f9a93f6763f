"""The generator's learner: samples trajectories from a :class:`GraphPolicy` and takes GFlowNet loss steps.

It owns the policy, its optimiser, the sampler's random generator and the exploration head, and
nothing of the loop around it: the caller asks for a batch (:meth:`GFlowNetTrainer.sample`),
computes the log-rewards however it likes, and hands both back (:meth:`GFlowNetTrainer.train_step`).
:class:`~robonet.gflownet.run.GFlowNetRun` is such a loop, with a log and checkpoints.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import torch
from tensordict import TensorDictBase

from robonet.envs.design_env import DesignEnv
from robonet.gflownet.loss import LOSSES, first_done, make_loss
from robonet.gflownet.policy import GraphPolicy, make_actor
from robonet.gflownet.replay import BestDesignReplay, FullReplay, pad_trajectories
from robonet.gflownet.sampling import DesignSampler


class GFlowNetTrainer(DesignSampler):
    """Trains a :class:`GraphPolicy` with a GFlowNet objective on log-rewards of terminal designs.

    Sampling uses ``temperature`` and ε-uniform mixing; the loss always uses the model's own
    log-probabilities (off-policy), so the sampling temperature never biases what is learnt.
    Deterministic under ``seed``, which also draws the policy's initial weights (``seed_policy``).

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
            first batch's loss (and the state flow's offset with it), so an unknown reward scale does
            not cost thousands of log Z steps;
            ``None`` keeps the policy's initial log Z.
        grad_clip: the gradient norm is clipped to this (``None``: no clipping).
        loss: the objective, one of :data:`~robonet.gflownet.loss.LOSSES`: ``"tb"`` (Trajectory
            Balance), ``"subtb"`` (Sub-Trajectory Balance) or ``"db"`` (Detailed Balance).
        subtb_lambda: λ of Sub-Trajectory Balance.
        seed_policy: re-draw the policy's initial weights from ``seed`` (``False`` keeps the
            weights it comes with, e.g. a trained policy).
        lr_decay_steps: over this many :meth:`train_step` calls both learning rates fall along a
            cosine to ``lr_decay_to`` times their start, and stay there (``None``: constant). A GFlowNet's
            last steps set the distribution it samples; smaller steps there leave less noise in it.
        lr_decay_to: the learning rates' final fraction (1: no decay).
        updates: optimiser steps per batch (the losses are off-policy, so a batch may be learnt from
            more than once; ``lr_decay_steps`` counts batches).
        replay: trajectories of the best designs seen so far added to each batch
            (:class:`~robonet.gflownet.replay.BestDesignReplay`; 0: none).
        replay_capacity: how many of the best distinct designs the replay keeps (``replay_kind="best"``).
        replay_kind: ``"best"`` (:class:`~robonet.gflownet.replay.BestDesignReplay`: the
            ``replay_capacity`` best designs, trajectories as sampled) or ``"full"``
            (:class:`~robonet.gflownet.replay.FullReplay`: every design learnt from, half of each
            draw from the top 10 %, trajectories re-drawn from P_B).
    """

    #: the entry of a scored batch :meth:`train_step` learns from (every learner declares its own)
    learns_from = "log_reward"

    def __init__(self, env: DesignEnv, policy: GraphPolicy, *, batch_size: int = 32, lr: float = 3e-3,
                 lr_log_z: float = 0.1, temperature: float | Any = 1.0, epsilon: float = 0.0, seed: int = 0,
                 init_log_z: str | None = "batch", grad_clip: float | None = 10.0, loss: str = "tb",
                 subtb_lambda: float = 0.9, seed_policy: bool = True, lr_decay_steps: int | None = None,
                 lr_decay_to: float = 0.05, updates: int = 4, replay: int = 16, replay_capacity: int = 64,
                 replay_kind: str = "best"):
        if loss not in LOSSES:
            raise ValueError(f"unknown GFlowNet loss {loss!r}; allowed: {', '.join(LOSSES)}")
        if init_log_z not in ("batch", None):
            raise ValueError(f"init_log_z must be 'batch' or None, got {init_log_z!r}")
        if seed_policy:
            policy.reset_parameters(seed)
        super().__init__(env, policy, batch_size=batch_size, temperature=temperature, epsilon=epsilon, seed=seed)
        self.grad_clip = grad_clip
        self.loss = make_loss(loss, make_actor(policy, env), policy.log_z,
                              **({"lamda": subtb_lambda} if loss == "subtb" else {}))
        others = [p for p in policy.parameters() if p is not policy.log_z]
        self.optimizer = torch.optim.Adam([{"params": others, "lr": lr}, {"params": [policy.log_z], "lr": lr_log_z}])
        if not 0 < lr_decay_to <= 1:
            raise ValueError(f"lr_decay_to must lie in (0, 1], got {lr_decay_to!r}")
        if isinstance(updates, bool) or not isinstance(updates, int) or updates < 1:
            raise ValueError(f"updates must be an int >= 1, got {updates!r}")
        self.updates = updates
        steps = (lr_decay_steps or 0) * updates

        def fraction(step: int) -> float:
            if not steps:
                return 1.0
            return lr_decay_to + (1 - lr_decay_to) * 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps))

        self.lr_schedule = torch.optim.lr_scheduler.LambdaLR(self.optimizer, fraction)
        self._init_log_z = init_log_z == "batch"
        if replay_kind not in ("best", "full"):
            raise ValueError(f"unknown replay_kind {replay_kind!r}; allowed: best, full")
        self.replay_kind = replay_kind
        self.replay = (None if not replay else FullReplay(env, replay, self.loss.in_keys) if replay_kind == "full"
                       else BestDesignReplay(replay_capacity, replay, env.max_steps, self.loss.in_keys))

    def train_step(self, trajectories: TensorDictBase, log_reward: torch.Tensor | Iterable[float], *,
                   remember: bool = True) -> dict[str, float]:
        """``updates`` optimiser steps of the loss on ``trajectories`` with terminal ``log_reward [B]``.

        ``remember=False`` learns from the batch (and the replay) without adding it to the replay:
        for log-rewards that are not real evaluations (a score model's, :mod:`robonet.gflownet.active`).
        """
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
                self.policy.set_log_z(float(self.loss(trajectories)["log_z_opt"]))
            self._init_log_z = False
        batch = trajectories
        if self.replay is not None:
            extra = self.replay.sample(self.generator)
            if remember:
                self.replay.add(trajectories, log_reward)
            if extra is not None:
                batch = torch.cat([pad_trajectories(trajectories.select(*self.replay.keys), self.replay.steps), extra])
        metrics: dict[str, float] = {}
        for _ in range(self.updates):            # the first pass's figures are the batch's
            out = self.loss(batch)
            self.optimizer.zero_grad(set_to_none=True)
            out[self.loss.loss_key].backward()
            grad_norm = (torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip)
                         if self.grad_clip is not None else None)
            if not metrics:
                metrics = {k: float(v.detach()) for k, v in out.items()}
                if grad_norm is not None:
                    metrics["grad_norm"] = float(grad_norm)
            self.optimizer.step()
            self.lr_schedule.step()
        return metrics

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Policy, optimiser, the pending log Z initialisation and every random state sampling reads."""
        return {
            "init_log_z_pending": self._init_log_z,
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "lr_schedule": self.lr_schedule.state_dict(),
            "replay": self.replay.state_dict() if self.replay is not None else None,
            "rng": self.rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.replay is not None and state.get("replay") is not None:
            self.replay.load_state_dict(state["replay"])
        if "lr_schedule" in state:              # checkpoints from before the decay have none
            self.lr_schedule.load_state_dict(state["lr_schedule"])
        self.load_rng_state(state["rng"])
        self._init_log_z = state["init_log_z_pending"]
