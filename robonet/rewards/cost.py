"""Cost-aware sampling (the paper's Eq. 5): ``score ← score − w · C``.

C is the training a design consumed, normalised by a reference (by default the budget rule's
``max_budget``), so that C lies in [0, 1] and ``w`` is in the units of the score (a return):
a costlier design is preferred only when its extra return outweighs ``w`` per unit of budget.
"""

from __future__ import annotations

import math

from tensordict import TensorDictBase

from robonet.rewards.base import RewardTransform
from robonet.rewards.registry import register_reward


@register_reward("cost_penalty")
class CostPenalty(RewardTransform):
    """Subtracts ``weight * cost / reference`` from the score, row by row (``[*B]``).

    ``reference`` is a positive number of timesteps or an object with a positive ``max_budget``
    (a :class:`~robonet.rewards.BudgetRule`). ``cost`` defaults to ``"timesteps"`` (what was
    actually spent, which is less than the budget when an evaluation failed); point it at
    ``"budget"`` with ``set_keys(cost="budget")`` to charge the allotment instead.

    Keys: ``score`` = ``"score"``, ``cost`` = ``"timesteps"`` → ``score`` (in place; give
    ``out_keys=["score_penalised"]`` to keep the raw score).
    """

    in_names = ("score", "cost")
    out_names = ("score",)
    default_keys = {"score": "score", "cost": "timesteps"}

    def __init__(self, weight: float, reference: float | object, *, in_keys=None, out_keys=None):
        super().__init__(in_keys, out_keys)
        if not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight >= 0):
            raise ValueError(f"CostPenalty weight={weight!r} must be a finite number >= 0")
        ref = getattr(reference, "max_budget", reference)
        if isinstance(ref, bool) or not isinstance(ref, (int, float)) or not math.isfinite(ref) or ref <= 0:
            raise ValueError(f"CostPenalty reference={reference!r} must be timesteps > 0 or a rule with max_budget > 0 "
                             f"(a rule built without cap or space has max_budget None)")
        self.weight, self.reference = float(weight), float(ref)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        score = self._per_row(next_tensordict, "score")
        cost = self._per_row(next_tensordict, "cost").to(score.dtype)
        self._set(next_tensordict, "score", score - self.weight * cost / self.reference)
        return next_tensordict

    def extra_repr(self) -> str:
        return f"weight={self.weight:g}, reference={self.reference:g}"
