"""Rate-based prioritisation (the paper's Eq. 4): score a design by where its learning curve is heading.

A partially trained controller's last return says little about the design under full training;
the slope of the curve just before the cut-off says whether it is still improving. The default
score projects the last return along that slope to the full budget K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from robonet.core.validate import is_whole
from robonet.rewards.base import RewardTransform, input_key, output_key, result_dtype
from robonet.rewards.registry import register_reward

MODES = ("projected", "slope", "final", "window_mean")
ANCHORS = ("last", "fit")


@register_reward("rate")
class RateReward(RewardTransform):
    """Writes ``score`` ``[*B]`` from padded learning curves ``[*B, L]``.

    The slope is the least-squares fit of return against timesteps over the points of the last
    window: those with ``t >= t_last - W``, where ``W = window * t_last`` (the last fraction of the
    training the design actually got, so designs with larger budgets get proportionally wider
    windows) or ``W = window_timesteps``. A window holding fewer than ``min_points`` valid points
    is widened to the last ``min_points`` valid points.

    Modes:
        ``"projected"``: ``anchor + slope * max(K - t_last, 0)`` with ``K = full_budget``; the
        anchor is the last return (``anchor="last"``) or the fitted line at ``t_last`` (``"fit"``,
        less noisy).
        ``"slope"``: ``slope * slope_unit`` (e.g. ``slope_unit=1000`` for return per 1k timesteps).
        ``"final"``: the last valid return, the vanilla GFlowNet's reward.
        ``"window_mean"``: the mean return over the window's points: where the curve stands at the
        end of the budget, with the noise of one batch's episodes averaged out over several.

    A point is valid where the mask is True and both its timestep and return are finite; valid
    timesteps must be non-decreasing along ``L``. A curve with one valid point has slope 0; a
    curve with none (a failed evaluation) scores ``empty_score``. The score is never NaN.

    Args:
        mode: ``"projected"``, ``"slope"``, ``"final"`` or ``"window_mean"`` (above).
        full_budget: K, the timesteps of a full training; required by ``"projected"``.
        window: the window's width as a fraction of the design's own training, in (0, 1].
        window_timesteps: a fixed width in timesteps instead (overrides ``window``).
        min_points: the fewest points a slope is fitted to (>= 2).
        anchor: where ``"projected"`` starts: ``"last"`` return or the ``"fit"`` line at ``t_last``.
        slope_unit: the factor of ``"slope"`` (e.g. 1000 for return per 1k timesteps).
        empty_score: the score of a curve without any valid point.
        in_keys: ``[timesteps, returns, mask]`` keys (see ``_AcceptedKeys``).
        out_keys: ``[score]`` key.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of :class:`RateReward` (``set_keys(name=key)``).

        Attributes:
            timesteps: the curve's timesteps, float ``[*B, L]``. Defaults to ``"curve_timesteps"``.
            returns: the curve's returns, float ``[*B, L]``. Defaults to ``"curve_return"``.
            mask: True on the curve's real points, bool ``[*B, L]``. Defaults to ``"curve_mask"``.
            score: the score written, ``[*B]``. Defaults to ``"score"``.
        """

        timesteps: NestedKey = input_key("curve_timesteps")
        returns: NestedKey = input_key("curve_return")
        mask: NestedKey = input_key("curve_mask")
        score: NestedKey = output_key("score")

    def __init__(
        self,
        mode: str = "projected",
        *,
        full_budget: float | None = None,
        window: float = 0.5,
        window_timesteps: float | None = None,
        min_points: int = 2,
        anchor: str = "last",
        slope_unit: float = 1.0,
        empty_score: float = 0.0,
        in_keys=None,
        out_keys=None,
    ):
        super().__init__(in_keys, out_keys)
        if mode not in MODES:
            raise ValueError(f"unknown RateReward mode {mode!r}; allowed: {list(MODES)}")
        if anchor not in ANCHORS:
            raise ValueError(f"unknown RateReward anchor {anchor!r}; allowed: {list(ANCHORS)}")
        if mode == "projected" and (full_budget is None or not float(full_budget) > 0):
            raise ValueError(f"RateReward(mode='projected') needs full_budget K > 0 (timesteps), got {full_budget!r}")
        if not 0 < float(window) <= 1:
            raise ValueError(f"window={window!r} is a fraction of the training; allowed: 0 < window <= 1")
        if window_timesteps is not None and not float(window_timesteps) > 0:
            raise ValueError(f"window_timesteps={window_timesteps!r} must be > 0 (or None to use window)")
        if not is_whole(min_points) or min_points < 2:
            raise ValueError(f"min_points={min_points!r} must be an int >= 2 (a slope needs two points)")
        for name, v in (("slope_unit", slope_unit), ("empty_score", empty_score)):
            if not math.isfinite(float(v)):
                raise ValueError(f"{name}={v!r} must be a finite number")
        self.mode, self.anchor = mode, anchor
        self.full_budget = None if full_budget is None else float(full_budget)
        self.window = float(window)
        self.window_timesteps = None if window_timesteps is None else float(window_timesteps)
        self.min_points = min_points
        self.slope_unit = float(slope_unit)
        self.empty_score = float(empty_score)

    def _curves(self, td: TensorDictBase):
        t, r, m = (self._get(td, key) for key in self.in_keys)
        want = tuple(td.batch_size)
        if m.dtype != torch.bool:
            raise TypeError(f"RateReward: {self.tensor_keys.mask!r} must be bool, got {m.dtype}")
        for key, x in zip(self.in_keys, (t, r, m), strict=True):
            if x.dim() != len(want) + 1 or tuple(x.shape[:-1]) != want or x.shape != t.shape:
                raise ValueError(
                    f"RateReward: {key!r} has shape {list(x.shape)}; allowed: {list(want) + ['L']} "
                    f"with the same L for timesteps, returns and mask"
                )
        t64, r64 = t.double(), r.double()
        valid = m & torch.isfinite(t64) & torch.isfinite(r64)
        # Zero the invalid entries so that no inf/NaN leaks into sums (inf * 0 is NaN).
        return torch.where(valid, t64, 0.0), torch.where(valid, r64, 0.0), valid, result_dtype(t.dtype, r.dtype)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        t, r, valid, dtype = self._curves(next_tensordict)
        n_valid = valid.sum(-1)
        t_masked = torch.where(valid, t, -math.inf)
        bad = valid & (t_masked < torch.cummax(t_masked, -1).values)
        if bad.any():
            raise ValueError("RateReward: valid curve timesteps must be non-decreasing along the curve; "
                             f"rows {bad.any(-1).nonzero().flatten().tolist()} are not")
        # Valid timesteps are sorted, so the last valid point is the one with the largest index.
        idx = torch.arange(t.shape[-1], device=t.device)
        i_last = torch.where(valid, idx, -1).max(-1).values.clamp(min=0)
        t_last = t.gather(-1, i_last.unsqueeze(-1)).squeeze(-1)
        r_last = r.gather(-1, i_last.unsqueeze(-1)).squeeze(-1)

        width = self.window * t_last if self.window_timesteps is None else torch.full_like(t_last, self.window_timesteps)
        from_end = valid.flip(-1).cumsum(-1).flip(-1)  # valid points at or after each index
        window = valid & ((t >= (t_last - width).unsqueeze(-1)) | (from_end <= self.min_points))
        w = window.double()
        n = w.sum(-1).clamp(min=1)
        t_mean, r_mean = (w * t).sum(-1) / n, (w * r).sum(-1) / n
        dt = torch.where(window, t - t_mean.unsqueeze(-1), 0.0)
        dr = torch.where(window, r - r_mean.unsqueeze(-1), 0.0)
        sxx, sxy = (dt * dt).sum(-1), (dt * dr).sum(-1)
        slope = torch.where(sxx > 0, sxy / torch.where(sxx > 0, sxx, 1.0), 0.0)

        if self.mode == "final":
            score = r_last
        elif self.mode == "window_mean":
            score = r_mean
        elif self.mode == "slope":
            score = slope * self.slope_unit
        else:
            start = r_last if self.anchor == "last" else r_mean + slope * (t_last - t_mean)
            score = start + slope * (self.full_budget - t_last).clamp(min=0)
        score = torch.where(n_valid > 0, score, self.empty_score)
        self._write(next_tensordict, self.tensor_keys.score, score, dtype)
        return next_tensordict

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, full_budget={self.full_budget}, window={self.window_timesteps or self.window}"
