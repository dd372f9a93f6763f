"""Cost-aware sampling (the paper's Eq. 5): ``score ← score − w · C``.

C is the training a design consumed, normalised by a reference (by default the budget rule's
``max_budget``), so that C lies in [0, 1] and ``w`` is in the units of the score (a return):
a costlier design is preferred only when its extra return outweighs ``w`` per unit of budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from robonet.core.validate import is_real
from robonet.rewards.base import RewardTransform, input_key, output_key, result_dtype
from robonet.rewards.registry import register_reward


@register_reward("cost_penalty")
class CostPenalty(RewardTransform):
    """Subtracts ``weight * cost / reference`` from the score, row by row (``[*B]``).

    ``cost`` is read from ``"timesteps"`` (what was actually spent, which is less than the budget
    when an evaluation failed); ``set_keys(cost="budget")`` charges the allotment instead. The
    result replaces the score unless ``penalised_score`` points elsewhere (e.g.
    ``out_keys=["score_penalised"]`` keeps the raw score next to it).

    Args:
        weight: w, in the units of the score (>= 0).
        reference: a positive number of timesteps, or an object with a positive ``max_budget``
            (a :class:`~robonet.rewards.BudgetRule`), so that the cost lies in [0, 1].
        in_keys: ``[score, cost]`` keys (see ``_AcceptedKeys``).
        out_keys: ``[penalised_score]`` key.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys of :class:`CostPenalty` (``set_keys(name=key)``).

        Attributes:
            score: the score to penalise, ``[*B]``. Defaults to ``"score"``.
            cost: the timesteps charged, ``[*B]``. Defaults to ``"timesteps"``.
            penalised_score: where the result is written. Defaults to ``"score"`` (in place).
        """

        score: NestedKey = input_key("score")
        cost: NestedKey = input_key("timesteps")
        penalised_score: NestedKey = output_key("score")

    def __init__(self, weight: float, reference: float | object, *, in_keys=None, out_keys=None):
        super().__init__(in_keys, out_keys)
        if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight >= 0):
            raise ValueError(f"CostPenalty weight={weight!r} must be a finite number >= 0")
        ref = getattr(reference, "max_budget", reference)
        if not is_real(ref) or not math.isfinite(ref) or ref <= 0:
            raise ValueError(f"CostPenalty reference={reference!r} must be timesteps > 0 or a rule with max_budget > 0 "
                             f"(a rule built without cap or space has max_budget None)")
        self.weight, self.reference = float(weight), float(ref)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        score = self._per_row(next_tensordict, keys.score)
        cost = self._per_row(next_tensordict, keys.cost)
        dtype = result_dtype(score.dtype, cost.dtype)
        penalised = score.to(dtype) - self.weight * cost.to(dtype) / self.reference
        self._write(next_tensordict, keys.penalised_score, penalised, dtype)
        return next_tensordict

    def extra_repr(self) -> str:
        return f"weight={self.weight:g}, reference={self.reference:g}"
