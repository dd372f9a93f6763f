"""The explicit map from a score (a return, possibly negative) to a GFlowNet log-reward.

A GFlowNet samples x with probability ∝ R(x) > 0 and Trajectory Balance consumes log R(x).
Returns of locomotion tasks can be negative, so the choice of map is a modelling decision that
changes the target distribution; it is a named, configurable component rather than a hidden
``log(max(x, eps))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from robonet.rewards.base import RewardTransform, input_key, output_key, result_dtype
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

    Args:
        kind: ``"linear"``, ``"exp"`` or ``"softplus"`` (above).
        scale: the factor on the score (> 0).
        shift: added after scaling.
        min_reward: the floor of R for ``"linear"`` and ``"softplus"`` (> 0).
        in_keys: ``[score]`` key (see ``_AcceptedKeys``).
        out_keys: ``[log_reward]`` key; ``["reward"]`` inside a ``TransformedEnv`` makes log R the env's reward.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of :class:`LogReward` (``set_keys(name=key)``).

        Attributes:
            score: the score read, ``[*B]``. Defaults to ``"score"``.
            log_reward: log R written, ``[*B]``. Defaults to ``"log_reward"``.
        """

        score: NestedKey = input_key("score")
        log_reward: NestedKey = output_key("log_reward")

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
        score = self._per_row(next_tensordict, self.tensor_keys.score)
        if not torch.isfinite(score).all():
            rows = (~torch.isfinite(score)).nonzero().flatten().tolist()
            raise ValueError(f"LogReward: {self.tensor_keys.score!r} is not finite at rows {rows}; "
                             "a score must be a number")
        x = score.double() * self.scale + self.shift
        if self.kind == "exp":
            log_r = x
        elif self.kind == "linear":
            log_r = x.clamp(min=self.min_reward).log()
        else:
            log_r = F.softplus(x).clamp(min=self.min_reward).log()
        self._write(next_tensordict, self.tensor_keys.log_reward, log_r, result_dtype(score.dtype))
        return next_tensordict

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, scale={self.scale:g}, shift={self.shift:g}, min_reward={self.min_reward:g}"
