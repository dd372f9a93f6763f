"""Trajectory Balance as a TorchRL :class:`~torchrl.objectives.LossModule`."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule


def valid_steps(done: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` mask of the steps up to and including each trajectory's first ``done``."""
    d = done.long()
    return (d.cumsum(-1) - d) == 0


def first_done(done: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` mask of each trajectory's first ``done`` step: where its terminal design and log R sit."""
    return valid_steps(done) & done


class TrajectoryBalanceLoss(LossModule):
    """(log Z + Σ log P_F − log R − Σ log P_B)², averaged over a batch of whole trajectories.

    Input: a ``[B, T]`` rollout of :class:`~robonet.envs.design_env.DesignEnv` (as
    ``env.rollout(..., break_when_all_done=True)`` gives it). A trajectory's steps are those up to
    and including its first ``done``; later frames (copies) are ignored. log P_F is recomputed with
    gradients from ``actor_network`` (the model's own policy, whatever sampled the data, so the loss
    is off-policy-correct), log P_B is read from ``log_pb``, and log R is the sum of ``log_reward``
    over the valid steps (the trainer writes it at the terminal step, zeros elsewhere).

    Returns ``loss_tb`` and detached diagnostics: ``log_z``, ``log_z_opt`` (the log Z that would
    minimise this batch's loss for the current policy), ``log_reward_mean``, ``traj_len_mean``
    (actions per trajectory, Stop included) and ``delta_abs_mean``.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable input keys (``loss.set_keys(name=key)``).

        Attributes:
            action: the flat design action. Defaults to ``"action"``.
            done: where a trajectory ends. Defaults to ``("next", "done")``.
            log_pb: log P_B of each transition. Defaults to ``("next", "log_pb")``.
            log_reward: per-step log-reward, summed over a trajectory. Defaults to ``("next", "reward")``.
        """

        action: NestedKey = "action"
        done: NestedKey = ("next", "done")
        log_pb: NestedKey = ("next", "log_pb")
        log_reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_tb", "log_z", "log_z_opt", "log_reward_mean", "traj_len_mean", "delta_abs_mean"]

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, log_z: nn.Parameter | None = None,
                 *, init_log_z: float = 0.0):
        super().__init__()
        self.actor_network = actor_network
        if log_z is None:
            log_z = nn.Parameter(torch.tensor(float(init_log_z)))
        if not isinstance(log_z, nn.Parameter) or log_z.dim() != 0:
            raise TypeError(f"log_z must be a scalar nn.Parameter, got {type(log_z).__name__}")
        self.log_z = log_z
        self.reduction = "mean"

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return list({keys.action, keys.done, keys.log_pb, keys.log_reward, *self.actor_network.in_keys})

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        if tensordict.batch_dims != 2:
            raise ValueError(f"TrajectoryBalanceLoss needs a [B, T] rollout, got batch_size {list(tensordict.shape)}")
        done = tensordict.get(keys.done).reshape(tensordict.shape)
        if not done.any(-1).all():
            raise ValueError("every trajectory must end (a done step) before the loss: rollout until all are done")
        valid = valid_steps(done)                                             # up to and including the first done
        B = tensordict.shape[0]
        traj = torch.arange(B, device=done.device)[:, None].expand_as(valid)[valid]
        steps = tensordict.select(keys.action, keys.log_pb, keys.log_reward, *self.actor_network.in_keys)[valid]
        log_pf = self.actor_network.get_dist(steps).log_prob(steps.get(keys.action))

        def per_traj(x: torch.Tensor) -> torch.Tensor:
            return torch.zeros(B, dtype=x.dtype, device=x.device).index_add(0, traj, x)

        sum_pf = per_traj(log_pf)
        sum_pb = per_traj(steps.get(keys.log_pb).reshape(-1).to(log_pf.dtype))
        log_r = per_traj(steps.get(keys.log_reward).reshape(-1).to(log_pf.dtype))
        delta = self.log_z + sum_pf - log_r - sum_pb
        return TensorDict(
            loss_tb=self._reduce_loss(delta.pow(2)),
            log_z=self.log_z.detach(),
            log_z_opt=(log_r + sum_pb - sum_pf).mean().detach(),
            log_reward_mean=log_r.mean().detach(),
            traj_len_mean=valid.sum(-1).float().mean(),
            delta_abs_mean=delta.abs().mean().detach(),
        )
