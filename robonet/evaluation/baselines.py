"""The floor a trained policy must clear: episodes of trivial policies on the same task."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch

from robonet.envs.design import RobotDesign
from robonet.envs.locomotion import LocomotionEnv, LocomotionSettings

__all__ = ["baseline_figures"]


def baseline_figures(design: RobotDesign, terrain: str = "flat", policy: str = "random", episodes: int = 64,
                     seed: int = 0, num_envs: int = 16,
                     env: LocomotionSettings | Mapping[str, Any] | None = None) -> dict[str, float]:
    """Mean return, forward distance (with its standard error) and length of ``episodes`` episodes of a
    trivial policy: ``"random"`` (uniform actions in [-1, 1]) or ``"zero"`` (stand still).

    ``env`` is the task: :class:`LocomotionSettings` or a partial mapping over its defaults (the
    same defaults the PPO evaluator trains on).
    """
    if policy not in ("random", "zero"):
        raise ValueError(f"baseline policy {policy!r} is not allowed; use 'random' or 'zero'")
    settings = env if isinstance(env, LocomotionSettings) else LocomotionSettings.from_dict(env or {})
    e = LocomotionEnv(design, terrain, num_envs, seed=seed, settings=settings)
    gen = torch.Generator().manual_seed(seed)
    td, ret, length = e.reset(), torch.zeros(num_envs, dtype=torch.float64), torch.zeros(num_envs)
    rets, dists, lengths = [], [], []
    while len(rets) < episodes:
        action = torch.zeros(num_envs, e.action_dim)
        if policy == "random":
            action = torch.rand(num_envs, e.action_dim, generator=gen) * 2 - 1
        td.set("action", action)
        out, td = e.step_and_maybe_reset(td)
        done = out["next", "done"].reshape(num_envs)
        ret += out["next", "reward"].reshape(num_envs).double()
        length += 1
        rets += ret[done].tolist()
        dists += out["next", "forward_distance"].reshape(num_envs)[done].double().tolist()
        lengths += length[done].tolist()
        ret[done], length[done] = 0.0, 0.0
    e.close()
    n = len(dists)
    mean_d = sum(dists) / n
    se_d = math.sqrt(sum((d - mean_d) ** 2 for d in dists) / max(n - 1, 1) / n)
    return {"episodes": n, "return": sum(rets) / n, "distance": mean_d, "distance_se": se_d,
            "length": sum(lengths) / n}
