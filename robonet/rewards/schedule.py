"""Annealed exploration (the paper's Eqs. 6-7) and the two places it is hooked in.

``BetaSchedule`` is Eq. 6 as written. Its value decays towards 0, so it cannot be used as a
sampling temperature on its own (temperature 0 is the greedy argmax, which ends exploration and
the sampler's full support); :class:`ScheduledTemperature` maps it to ``offset + scale * β``,
by default from ``1 + β_init`` (explore) down to 1 (the learned policy, on-policy).
:class:`RewardExponent` applies β to the log-reward, ``log R ← β log R`` (or ``β⁻¹``, see there).
Neither advances the schedule: the training loop calls ``step()`` once per iteration on the one
object it holds, so several consumers of one schedule never double-count.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from robonet.core.validate import is_real, is_whole
from robonet.rewards.base import RewardTransform, input_key, output_key, result_dtype, scalar_of
from robonet.rewards.registry import register_reward


def _number(name: str, v, ok, allowed: str) -> float:
    if not is_real(v) or not math.isfinite(v) or not ok(v):
        raise ValueError(f"{name}={v!r} is not allowed; {allowed}")
    return float(v)


class BetaSchedule(nn.Module):
    """Eq. 6: ``β(t) = γ β_init + (1 − γ) β_init (1 − d_v)^((t − d_d)/d_s)``, with γ = 1 if t < d_d else 0 (Eq. 7).

    Arguments map to the paper's symbols: ``beta_init`` = β_init, ``decay`` = d_v (the fraction
    lost per ``step_size`` iterations), ``step_size`` = d_s, ``delay`` = d_d. The exponent is
    continuous (Eq. 6 has no floor), so β passes through ``β_init (1 − d_v)^k`` at
    ``t = d_d + k d_s``. The iteration counter is a buffer, so it is saved in ``state_dict``.

    Args:
        beta_init: β_init > 0, the value until ``delay``.
        decay: d_v in [0, 1), the fraction of β lost every ``step_size`` iterations.
        step_size: d_s > 0, iterations per ``decay``.
        delay: d_d >= 0, iterations before the decay starts.
    """

    def __init__(self, beta_init: float, decay: float, step_size: float = 1.0, delay: float = 0.0):
        super().__init__()
        self.beta_init = _number("beta_init", beta_init, lambda v: v > 0, "allowed: beta_init > 0")
        self.decay = _number("decay", decay, lambda v: 0 <= v < 1, "allowed: 0 <= decay (d_v) < 1")
        self.step_size = _number("step_size", step_size, lambda v: v > 0, "allowed: step_size (d_s) > 0")
        self.delay = _number("delay", delay, lambda v: v >= 0, "allowed: delay (d_d) >= 0")
        self.register_buffer("t", torch.zeros((), dtype=torch.int64))

    def at(self, t: float | torch.Tensor) -> float | torch.Tensor:
        """β at iteration ``t`` (a number → float, a tensor → a float64 tensor of the same shape)."""
        if isinstance(t, torch.Tensor):
            if (t < 0).any():
                raise ValueError(f"iterations must be >= 0, got {t.min().item()}")
            t = t.double()
            decayed = self.beta_init * (1.0 - self.decay) ** ((t - self.delay) / self.step_size)
            return torch.where(t < self.delay, torch.full_like(t, self.beta_init), decayed)
        t = _number("t", t, lambda v: v >= 0, "iterations must be >= 0")
        gamma = 1.0 if t < self.delay else 0.0
        return gamma * self.beta_init + (1 - gamma) * self.beta_init * (1 - self.decay) ** ((t - self.delay) / self.step_size)

    def forward(self, t: float | torch.Tensor) -> float | torch.Tensor:
        return self.at(t)

    @property
    def iteration(self) -> int:
        return int(self.t.item())

    @property
    def value(self) -> float:
        """β at the current iteration."""
        return self.at(self.iteration)

    def step(self, n: int = 1) -> BetaSchedule:
        """Advance by ``n`` iterations (the training loop calls this once per iteration)."""
        if not is_whole(n) or n < 0:
            raise ValueError(f"step(n={n!r}): n must be an int >= 0")
        self.t += n
        return self

    def as_temperature(self, offset: float = 1.0, scale: float = 1.0) -> ScheduledTemperature:
        return ScheduledTemperature(self, offset=offset, scale=scale)

    def extra_repr(self) -> str:
        return (f"beta_init={self.beta_init:g}, decay={self.decay:g}, step_size={self.step_size:g}, "
                f"delay={self.delay:g}, t={self.iteration}")


def _schedule(beta) -> object:
    """A schedule from a BetaSchedule, a number, or a mapping of BetaSchedule arguments (YAML)."""
    if isinstance(beta, Mapping):
        return BetaSchedule(**beta)
    scalar_of(beta, "beta")  # fail early on a wrong type
    return beta


class ScheduledTemperature(nn.Module):
    """A sampling temperature ``offset + scale * β(t)`` read from a shared :class:`BetaSchedule`.

    Pass it as the generator trainer's ``temperature``: the trainer reads ``.value`` and may call
    ``.step()``, which advances the shared schedule. With the defaults, temperature starts at
    ``1 + β_init`` (flatter policy: exploration) and tends to 1 (sampling the learned policy).

    Args:
        schedule: the :class:`BetaSchedule` (shared with other consumers), or its arguments.
        offset: the temperature β decays towards (>= 0).
        scale: the factor on β (>= 0; not both 0, which would be greedy sampling forever).
    """

    def __init__(self, schedule: BetaSchedule | Mapping, offset: float = 1.0, scale: float = 1.0):
        super().__init__()
        self.schedule = _schedule(schedule)
        if not isinstance(self.schedule, BetaSchedule):
            raise TypeError(f"schedule must be a BetaSchedule or its arguments, got {schedule!r}")
        self.offset = _number("offset", offset, lambda v: v >= 0, "allowed: offset >= 0")
        self.scale = _number("scale", scale, lambda v: v >= 0, "allowed: scale >= 0")
        if self.offset == 0 and self.scale == 0:
            raise ValueError("offset and scale are both 0: the temperature would be 0 (greedy) forever")

    def at(self, t: float | torch.Tensor) -> float | torch.Tensor:
        return self.offset + self.scale * self.schedule.at(t)

    def forward(self, t):
        return self.at(t)

    @property
    def value(self) -> float:
        return self.offset + self.scale * self.schedule.value

    def step(self, n: int = 1) -> ScheduledTemperature:
        self.schedule.step(n)
        return self


def make_temperature(spec: float | Mapping[str, Any]) -> float | ScheduledTemperature:
    """A recipe's sampling temperature: a number, or ``{schedule: {beta_init, decay, step_size, delay},
    offset, scale}`` (a :class:`ScheduledTemperature`), the one form both experiments' YAML use."""
    if isinstance(spec, bool) or not isinstance(spec, (numbers.Real, Mapping)):
        raise TypeError(f"temperature must be a number or {{schedule: {{...}}, offset, scale}}, got {spec!r}")
    if isinstance(spec, numbers.Real):
        return float(_number("temperature", spec, lambda v: v > 0, "allowed: temperature > 0"))
    if "schedule" not in spec:
        raise ValueError(f"temperature {dict(spec)} has no 'schedule'; write it as "
                         "{schedule: {beta_init, decay, step_size, delay}, offset, scale}")
    unknown = sorted(set(spec) - {"schedule", "offset", "scale"})
    if unknown:
        raise ValueError(f"temperature got unknown keys {unknown}; allowed: schedule, offset, scale")
    return ScheduledTemperature(**spec)


@register_reward("reward_exponent")
class RewardExponent(RewardTransform):
    """``log R ← e · log R`` with ``e = β`` (or ``1/β`` when ``invert=True``), β read at call time.

    ``beta`` is a :class:`BetaSchedule` (or its arguments, or anything with a float ``.value``,
    or a constant number). With Eq. 6's decaying β, ``e = β`` flattens R^e as training goes on
    (more exploration over time), while ``invert=True`` sharpens it (R^(1/β): from ``1/β_init``
    up, "higher β is more exploitative", the direction the paper's text asks for). The schedule
    is a submodule, so it is saved with the transform's ``state_dict``.

    Args:
        beta: the schedule, its arguments as a mapping, or a constant β.
        invert: use ``1/β`` as the exponent.
        in_keys: ``[log_reward]`` key (see ``_AcceptedKeys``).
        out_keys: ``[tempered_log_reward]`` key.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of :class:`RewardExponent` (``set_keys(name=key)``).

        Attributes:
            log_reward: log R read, ``[*B]``. Defaults to ``"log_reward"``.
            tempered_log_reward: ``e · log R`` written. Defaults to ``"log_reward"`` (in place).
        """

        log_reward: NestedKey = input_key("log_reward")
        tempered_log_reward: NestedKey = output_key("log_reward")

    def __init__(self, beta: BetaSchedule | Mapping | float = 1.0, *, invert: bool = False, in_keys=None,
                 out_keys=None):
        super().__init__(in_keys, out_keys)
        self.schedule = _schedule(beta)
        self.invert = bool(invert)

    @property
    def exponent(self) -> float:
        beta = scalar_of(self.schedule, "beta")
        if not (math.isfinite(beta) and (beta > 0 or (beta == 0 and not self.invert))):
            raise ValueError(f"RewardExponent: beta={beta!r} must be finite and > 0 (>= 0 without invert)")
        return 1.0 / beta if self.invert else beta

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        log_r = self._per_row(next_tensordict, self.tensor_keys.log_reward)
        self._write(next_tensordict, self.tensor_keys.tempered_log_reward, log_r * self.exponent,
                    result_dtype(log_r.dtype))
        return next_tensordict

    def extra_repr(self) -> str:
        return f"invert={self.invert}"
