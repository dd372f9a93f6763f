"""The GFlowNet objectives as TorchRL :class:`~torchrl.objectives.LossModule` s.

Trajectory Balance (Malkin et al. 2022), Sub-Trajectory Balance (Madan et al. 2023) and Detailed
Balance (Bengio et al. 2021) read the same ``[B, T]`` rollout and the same keys. All three are
balance conditions along a trajectory ``s_0 → s_1 → … → x → ⊤`` with the *points*

    u_0 = log Z,   u_k = log F(s_k) (0 < k < L),   u_L = log R(x)

where ``L`` is the trajectory's number of actions (Stop included) and the last point is the
terminal design's reward. A design at the node limit (where Stop is the only legal action, so
P_F(Stop) = 1) is its own terminal point: its state flow is its reward. Between two points i < j
the residual is ``u_i + Σ_{i≤t<j} (log P_F − log P_B) − u_j``: TB uses the whole trajectory
(0, L) only and needs no state flow; DB every single transition; SubTB every pair, weighted by
λ^(j−i). With ``u_0 = log Z`` all three learn the same partition function.
"""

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


class _BalanceLoss(LossModule):
    """What the three objectives share: keys, the actor's log P_F (with gradients), the points."""

    @dataclass
    class _AcceptedKeys:
        """Configurable input keys (``loss.set_keys(name=key)``).

        Attributes:
            action: the flat design action. Defaults to ``"action"``.
            done: where a trajectory ends. Defaults to ``("next", "done")``.
            log_pb: log P_B of each transition. Defaults to ``("next", "log_pb")``.
            log_reward: per-step log-reward, summed over a trajectory. Defaults to ``("next", "reward")``.
            log_flow: the state flow log F(s) the actor writes (SubTB and DB). Defaults to ``"log_flow"``.
            site_mask: the legal sites, Stop first (a design at the node limit has Stop alone).
                Defaults to ``"site_mask"``.
        """

        action: NestedKey = "action"
        done: NestedKey = ("next", "done")
        log_pb: NestedKey = ("next", "log_pb")
        log_reward: NestedKey = ("next", "reward")
        log_flow: NestedKey = "log_flow"
        site_mask: NestedKey = "site_mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    loss_key = "loss"
    uses_flow = False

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
    def out_keys(self) -> list[str]:
        return [self.loss_key, "log_z", "log_z_opt", "log_reward_mean", "traj_len_mean", "delta_abs_mean"]

    @property
    def functional(self) -> bool:
        return False

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return list({keys.action, keys.done, keys.log_pb, keys.log_reward, keys.site_mask,
                     *self.actor_network.in_keys})

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _terms(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        """Per step ``[B, T]`` (zero past a trajectory's end): log P_F − log P_B, log F; per trajectory: L, log R."""
        keys = self.tensor_keys
        if tensordict.batch_dims != 2:
            raise ValueError(f"{type(self).__name__} needs a [B, T] rollout, got batch_size {list(tensordict.shape)}")
        done = tensordict.get(keys.done).reshape(tensordict.shape)
        if not done.any(-1).all():
            raise ValueError("every trajectory must end (a done step) before the loss: rollout until all are done")
        valid = valid_steps(done)                                             # up to and including the first done
        steps = tensordict.select(keys.action, keys.log_pb, keys.log_reward, keys.site_mask,
                                  *self.actor_network.in_keys)[valid]
        log_pf = self.actor_network.get_dist(steps).log_prob(steps.get(keys.action))   # writes log_flow into steps

        def padded(x: torch.Tensor) -> torch.Tensor:
            return torch.zeros(valid.shape, dtype=log_pf.dtype, device=log_pf.device).masked_scatter(valid, x)

        log_pb = steps.get(keys.log_pb).reshape(-1).to(log_pf.dtype)
        out = {"valid": valid, "length": valid.sum(-1), "log_pf": padded(log_pf),
               "delta": padded(log_pf - log_pb), "log_r": padded(steps.get(keys.log_reward).reshape(-1)).sum(-1)}
        out["sum_pf"], out["sum_pb"] = out["log_pf"].sum(-1), padded(log_pb).sum(-1)
        if self.uses_flow:
            out["log_flow"] = padded(steps.get(keys.log_flow).reshape(-1).to(log_pf.dtype))
            out["forced"] = padded((~steps.get(keys.site_mask)[..., 1:].any(-1)).to(log_pf.dtype)).bool()
        return out

    def _diagnostics(self, t: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        delta = self.log_z + t["sum_pf"] - t["log_r"] - t["sum_pb"]            # the whole trajectory's TB residual
        return {"log_z": self.log_z.detach(), "log_z_opt": (t["log_r"] + t["sum_pb"] - t["sum_pf"]).mean().detach(),
                "log_reward_mean": t["log_r"].mean().detach(), "traj_len_mean": t["length"].float().mean(),
                "delta_abs_mean": delta.abs().mean().detach()}

    def _residuals(self, t: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Residuals ``[B, T+1, T+1]`` of every sub-trajectory (i, j), and the mask of the pairs that exist.

        The points run 0..L, where a design at the node limit ends one step early (its forced Stop
        has P_F = P_B = 1, and its own flow is its reward).
        """
        B, T = t["valid"].shape
        last = t["length"] - 1
        forced_end = t["forced"].gather(1, last[:, None])[:, 0]
        end = t["length"] - forced_end.long()                                 # index of the point u = log R
        pos = torch.arange(T + 1, device=end.device)
        u = torch.cat([self.log_z.expand(B, 1), t["log_flow"][:, 1:], t["log_flow"].new_zeros(B, 1)], 1)
        u = torch.where(pos == end[:, None], t["log_r"][:, None], u)
        cum = torch.cat([t["delta"].new_zeros(B, 1), t["delta"].cumsum(1)], 1)   # Σ_{t<k} (log P_F − log P_B)
        res = u[:, :, None] + cum[:, None, :] - cum[:, :, None] - u[:, None, :]
        exists = (pos[:, None] < pos[None, :]) & (pos[None, None, :] <= end[:, None, None])
        return res, exists


class TrajectoryBalanceLoss(_BalanceLoss):
    """(log Z + Σ log P_F − log R − Σ log P_B)², averaged over a batch of whole trajectories.

    Input: a ``[B, T]`` rollout of :class:`~robonet.envs.design_env.DesignEnv` (as
    ``env.rollout(..., break_when_all_done=True)`` gives it). A trajectory's steps are those up to
    and including its first ``done``; later frames (copies) are ignored. log P_F is recomputed with
    gradients from ``actor_network`` (the model's own policy, whatever sampled the data, so the loss
    is off-policy-correct), log P_B is read from ``log_pb``, and log R is the sum of ``log_reward``
    over the valid steps (the trainer writes it at the terminal step, zeros elsewhere).

    Returns ``loss_tb`` and detached diagnostics: ``log_z``, ``log_z_opt`` (the log Z that would
    minimise this batch's loss for the current policy), ``log_reward_mean``, ``traj_len_mean``
    (actions per trajectory, Stop included) and ``delta_abs_mean`` (the mean absolute TB residual).

    Args:
        actor_network: the model's actor (:func:`~robonet.gflownet.policy.make_actor` without a head).
        log_z: the scalar log Z parameter (the policy's ``log_z``); ``None`` makes one at ``init_log_z``.
    """

    loss_key = "loss_tb"

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        t = self._terms(tensordict)
        delta = self.log_z + t["sum_pf"] - t["log_r"] - t["sum_pb"]
        return TensorDict({self.loss_key: self._reduce_loss(delta.pow(2)), **self._diagnostics(t)})


class SubTrajectoryBalanceLoss(_BalanceLoss):
    """Sub-Trajectory Balance: every sub-trajectory's balance, weighted by λ^length within its trajectory.

    For each trajectory, ``Σ_{i<j} λ^(j−i) (u_i + Σ_{i≤t<j}(log P_F − log P_B) − u_j)² / Σ_{i<j} λ^(j−i)``
    over its points (module docstring), averaged over the batch: the normalisation within each
    trajectory (torchgfn's ``geometric_within``) keeps long and short trajectories on one footing.
    λ → 0 weighs single transitions (DB), large λ the whole trajectory (TB). The state flows come
    from the actor's ``log_flow``. Same input and diagnostics as :class:`TrajectoryBalanceLoss`;
    the loss is ``loss_subtb``.

    Args:
        actor_network: the model's actor, writing ``log_flow`` beside the logits.
        log_z: the scalar log Z parameter: the flow of the initial state.
        lamda: λ > 0, the weight ratio of a sub-trajectory one step longer (0.9, as in Madan et al.).
    """

    loss_key = "loss_subtb"
    uses_flow = True

    def __init__(self, actor_network: ProbabilisticTensorDictSequential, log_z: nn.Parameter | None = None,
                 *, lamda: float = 0.9, init_log_z: float = 0.0):
        super().__init__(actor_network, log_z, init_log_z=init_log_z)
        if not lamda > 0:
            raise ValueError(f"SubTB needs lamda > 0, got {lamda!r}")
        self.lamda = float(lamda)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        t = self._terms(tensordict)
        res, exists = self._residuals(t)
        pos = torch.arange(res.shape[-1], device=res.device, dtype=res.dtype)
        weight = torch.where(exists, self.lamda ** (pos[None, :] - pos[:, None]), 0.0)
        per_traj = (weight * res.pow(2)).sum((1, 2)) / weight.sum((1, 2)).clamp(min=1e-30)
        return TensorDict({self.loss_key: self._reduce_loss(per_traj), **self._diagnostics(t)})


class DetailedBalanceLoss(_BalanceLoss):
    """Detailed Balance: (log F(s) + log P_F(s'|s) − log F(s') − log P_B(s|s'))² over every transition.

    The flow of the initial state is log Z and that of a terminal point its log R (module
    docstring), so a Stop transition balances F(x)·P_F(Stop|x) against R(x). Averaged over all
    transitions of the batch. Same input and diagnostics as :class:`TrajectoryBalanceLoss`; the
    loss is ``loss_db``.

    Args:
        actor_network: the model's actor, writing ``log_flow`` beside the logits.
        log_z: the scalar log Z parameter: the flow of the initial state.
    """

    loss_key = "loss_db"
    uses_flow = True

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        t = self._terms(tensordict)
        res, exists = self._residuals(t)
        one_step = exists & torch.ones_like(exists[0]).triu(1).tril(1)[None]
        loss = res.pow(2)[one_step]
        return TensorDict({self.loss_key: self._reduce_loss(loss), **self._diagnostics(t)})


LOSSES = {"tb": TrajectoryBalanceLoss, "subtb": SubTrajectoryBalanceLoss, "db": DetailedBalanceLoss}
"""The objectives by the name recipes use (``generator.loss``)."""


def make_loss(name: str, actor_network: ProbabilisticTensorDictSequential, log_z: nn.Parameter,
              **kwargs) -> _BalanceLoss:
    """The objective called ``name`` (one of :data:`LOSSES`); a bad name is one line listing the allowed ones."""
    if name not in LOSSES:
        raise ValueError(f"unknown GFlowNet loss {name!r}; allowed: {', '.join(LOSSES)}")
    return LOSSES[name](actor_network, log_z, **kwargs)
