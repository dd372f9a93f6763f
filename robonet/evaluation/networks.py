"""The inner PPO's networks and normalisers, and the policy file that carries them.

A trained policy is a :class:`GaussianPolicy` behind a :class:`RunningNorm` of the observations;
:func:`policy_from_state` rebuilds it as a :class:`DeterministicPolicy` (the mean action) from the
state an evaluation returns, and :func:`save_policy` / :func:`load_policy` write and read that
state as one file, the only format in which robonet stores policies.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchrl.modules import MLP

from robonet.core import plugins
from robonet.evaluation.result import EvaluationResult

__all__ = ["DeterministicPolicy", "GaussianPolicy", "ReturnScale", "RunningNorm", "critic_net", "load_policy",
           "policy_from_state", "save_policy"]


class RunningNorm(nn.Module):
    """Observation standardisation with running statistics (Chan's parallel update, float64 buffers).

    It lives inside the policy module, so the saved weights carry the statistics they were trained with.

    Args:
        dim: size of the last axis of the observations.
        clip: standardised values are clipped to ``[-clip, clip]``.
        eps: added to the variance before the square root.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = x.shape[0]
        mean, var = x.mean(0), x.var(0, unbiased=False)
        delta, total = mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + var * n + delta.square() * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.eps)
        return z.clamp(-self.clip, self.clip)


class GaussianPolicy(nn.Module):
    """``obs -> (loc, scale)``: an MLP mean and a state-independent log standard deviation.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        hidden: widths of the tanh hidden layers.
        init_log_std: the log standard deviation the policy starts from.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], init_log_std: float):
        super().__init__()
        self.mean = MLP(in_features=obs_dim, out_features=action_dim, num_cells=list(hidden), activation_class=nn.Tanh)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(init_log_std)))
        last = self.mean[-1]
        nn.init.orthogonal_(last.weight, 0.01)  # near-zero initial actions: the robot starts by standing
        nn.init.zeros_(last.bias)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(obs)
        return loc, self.log_std.exp().expand_as(loc)


class DeterministicPolicy(nn.Module):
    """``raw observation -> action in [-1, 1]``: the trained mean, for replay, rendering and evaluation.

    Args:
        policy: the trained Gaussian policy; its mean is the action.
        norm: the observation normaliser it was trained behind, or ``None``.
    """

    def __init__(self, policy: GaussianPolicy, norm: RunningNorm | None):
        super().__init__()
        self.policy, self.norm = policy, norm

    @torch.no_grad()
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        loc, _ = self.policy(obs if self.norm is None else self.norm(obs))
        return loc.clamp(-1.0, 1.0)


def critic_net(obs_dim: int, hidden: tuple[int, ...]) -> nn.Module:
    """``obs -> value``: a tanh MLP of the policy's widths, its last layer orthogonal with gain 1."""
    net = MLP(in_features=obs_dim, out_features=1, num_cells=list(hidden), activation_class=nn.Tanh)
    nn.init.orthogonal_(net[-1].weight, 1.0)
    nn.init.zeros_(net[-1].bias)
    return net


class ReturnScale:
    """Divides rewards by a running std of the discounted return (what gym's NormalizeReward does).

    Args:
        num_envs: parallel envs, each with its own running return.
        gamma: the discount of that return.
    """

    def __init__(self, num_envs: int, gamma: float):
        self.gamma, self.ret = gamma, torch.zeros(num_envs, dtype=torch.float64)
        self.stats = RunningNorm(1)

    def __call__(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        self.ret = self.ret * self.gamma + reward.to(torch.float64)
        self.stats.update(self.ret.unsqueeze(-1))
        self.ret = torch.where(done, torch.zeros_like(self.ret), self.ret)
        return reward / math.sqrt(float(self.stats.var) + 1e-8)


_STATE_KEYS = {"policy", "obs_norm", "obs_dim", "action_dim", "config"}
_NET_KEYS = ("hidden", "init_log_std", "obs_clip")  # the config fields that shape the networks


def policy_from_state(state: dict[str, Any]) -> DeterministicPolicy:
    """Rebuild the trained policy from ``EvaluationResult.policy_state`` (or :func:`load_policy`)."""
    missing = sorted(_STATE_KEYS - set(state))
    if missing:
        raise ValueError(f"policy state lacks {missing}; expected the policy_state of a PPOEvaluator result")
    cfg = state["config"]
    missing = [k for k in _NET_KEYS if k not in cfg]
    if missing:
        raise ValueError(f"policy state's config lacks {missing}; expected a PPOConfig.to_dict()")
    policy = GaussianPolicy(state["obs_dim"], state["action_dim"], tuple(cfg["hidden"]), cfg["init_log_std"])
    policy.load_state_dict(state["policy"])
    norm = None
    if state["obs_norm"] is not None:
        norm = RunningNorm(state["obs_dim"], cfg["obs_clip"])
        norm.load_state_dict(state["obs_norm"])
    return DeterministicPolicy(policy, norm).eval()


def save_policy(path: str | Path, state: dict[str, Any], result: EvaluationResult) -> Path:
    """Write a policy file: ``state`` (weights, normaliser, dims, config) and what it was trained on.

    The file also holds ``design_json``, ``terrain``, ``seed`` and ``timesteps`` (spent) from
    ``result``, and ``imports``: the user modules this process loaded (:func:`robonet.core.plugins.loaded`). It is written to a temporary file in the same folder and renamed into place, so a
    reader (or a crash) never sees half a file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The imports that registered its components (a user's terrain), so `robonet play POLICY.pt` needs no --import.
    payload = {**state, "design_json": result.design_json, "terrain": result.terrain, "seed": result.seed,
               "timesteps": result.timesteps_spent, "imports": plugins.loaded()}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_policy(path: str | Path) -> dict[str, Any]:
    """Read a file written by :func:`save_policy`; ``policy_from_state(load_policy(p))`` runs it.

    Only tensors and plain values are unpickled (``weights_only=True``), so loading a file from
    elsewhere cannot run code.
    """
    state = torch.load(Path(path), weights_only=True)
    if not isinstance(state, dict) or not _STATE_KEYS <= set(state):
        raise ValueError(f"{str(path)!r} is not a robonet policy file (written by save_policy)")
    return state
