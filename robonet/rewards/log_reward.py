"""The explicit map from a score (a return, possibly negative) to a GFlowNet log-reward.

A GFlowNet samples x with probability ∝ R(x) > 0 and Trajectory Balance consumes log R(x).
Returns of locomotion tasks can be negative, so the choice of map is a modelling decision that
changes the target distribution; it is a named, configurable component rather than a hidden
``log(max(x, eps))``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase

from robonet.rewards.base import RewardTransform
from robonet.rewards.registry import register_reward

KINDS = ("exp", "linear", "softplus")


@register_reward("log_reward")
class LogReward(RewardTransform):
    """Writes ``log_reward`` ``[*B]`` from ``score`` ``[*B]``, with ``x = scale * score + shift``:

    * ``"linear"`` (default): ``R = max(x, min_reward)``, a shift then a clamp: ``P ∝ scale·score + shift``,
      the paper's "sampled proportionally to their performances" (Eq. 5), at the price of one flat
      floor for every score below ``(min_reward - shift) / scale``.
    * ``"exp"``: ``R = exp(x)``, so ``log R = x``. Defined for any score; ``scale`` acts as an
      inverse temperature (differences of ``1/scale`` in score are a factor e in probability).
    * ``"softplus"``: ``R = max(log(1 + exp(x)), min_reward)``: ≈ x for large x, smoothly positive
      below, so poor designs stay ordered instead of sharing one floor.

    A non-finite score is refused with a ValueError (a NaN log-reward would poison the TB loss).
    Keys: ``score`` = ``"score"`` → ``log_reward`` = ``"log_reward"``.
    """

    in_names = ("score",)
    out_names = ("log_reward",)
    default_keys = {"score": "score", "log_reward": "log_reward"}

    def __init__(self, kind: str = "linear", *, scale: float = 1.0, shift: float = 0.0, min_reward: float = 1e-6,
                 in_keys=None, out_keys=None):
        super().__init__(in_keys, out_keys)
        if kind not in KINDS:
            raise ValueError(f"unknown LogReward kind {kind!r}; allowed: {list(KINDS)}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"LogReward scale={scale!r} must be finite and > 0")
        if not math.isfinite(shift):
            raise ValueError(f"LogReward shift={shift!r} must be finite")
        if not (math.isfinite(min_reward) and min_reward > 0):
            raise ValueError(f"LogReward min_reward={min_reward!r} must be finite and > 0 (log 0 is -inf)")
        self.kind, self.scale, self.shift, self.min_reward = kind, float(scale), float(shift), float(min_reward)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        score = self._per_row(next_tensordict, "score")
        if not torch.isfinite(score).all():
            rows = (~torch.isfinite(score)).nonzero().flatten().tolist()
            raise ValueError(f"LogReward: {self.key('score')!r} is not finite at rows {rows}; a score must be a number")
        x = score.double() * self.scale + self.shift
        if self.kind == "exp":
            log_r = x
        elif self.kind == "linear":
            log_r = x.clamp(min=self.min_reward).log()
        else:
            log_r = F.softplus(x).clamp(min=self.min_reward).log()
        self._set(next_tensordict, "log_reward", log_r.to(score.dtype if score.dtype.is_floating_point else torch.float32))
        return next_tensordict

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, scale={self.scale:g}, shift={self.shift:g}, min_reward={self.min_reward:g}"
