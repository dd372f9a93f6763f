"""Budget rules: how many training timesteps the evaluation stage gives each design.

The paper's cost-aware sampling (Eq. 5) gives a complex design the resources it needs to reach a
maturity comparable with a simple one, and :class:`~robonet.rewards.CostPenalty` makes it pay
for them. A rule is a plain callable ``rule(design) -> int`` so that it can be shipped to
evaluation workers; ``max_budget`` is the reference that normalises the penalty.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from robonet.core.registry import USER_COMPONENTS_HINT, Registry
from robonet.core.validate import is_whole
from robonet.envs.design import DesignSpace, RobotDesign, design_cost

#: Budget rules by name: ``cost_coded``, ``per_node``, ``fixed`` and yours (any ``rule(design) -> int``).
BUDGETS = Registry("budget rule", hint=USER_COMPONENTS_HINT)


def register_budget(name: str, factory: Callable[..., Any] | None = None, *, overwrite: bool = False):
    """Register a budget rule (a class or a function building one) under ``name``; usable as a decorator."""
    return BUDGETS.register(name, factory, overwrite=overwrite)


def available_budgets() -> list[str]:
    """The registered budget rules, sorted."""
    return BUDGETS.names()


def make_budget(name: str, **params: Any) -> Callable[[RobotDesign], int]:
    """Build the budget rule registered as ``name`` with ``params`` (checked against its signature)."""
    rule = BUDGETS.make(name, **params)
    if not callable(rule):
        raise TypeError(f"budget rule {name!r} built {type(rule).__name__}, which is not callable as rule(design)")
    return rule


class BudgetRule:
    """Base of the rules: ``raw(design)`` timesteps, rounded up to ``granularity``, within ``[minimum, cap]``.

    ``granularity`` is typically the PPO batch (frames per batch), so a budget is a whole number
    of batches. ``max_budget`` is ``cap`` or, given a ``space``, the largest budget a design of
    that space can get, whichever is smaller; it is ``None`` when neither is known.

    Args:
        granularity: budgets are rounded up to a multiple of this (timesteps, >= 1).
        minimum: the smallest budget (timesteps, >= 1).
        cap: the largest budget, or None.
        space: the design space, so that ``max_budget`` is known without a cap.
    """

    def __init__(self, *, granularity: int = 1, minimum: int = 1, cap: int | None = None,
                 space: DesignSpace | None = None):
        for name, v in (("granularity", granularity), ("minimum", minimum)):
            if not is_whole(v) or v < 1:
                raise ValueError(f"{name}={v!r} must be an int >= 1 (timesteps)")
        if cap is not None and (not is_whole(cap) or cap < minimum):
            raise ValueError(f"cap={cap!r} must be an int >= minimum={minimum} (timesteps), or None")
        if space is not None and not isinstance(space, DesignSpace):
            raise TypeError(f"space must be a DesignSpace or None, got {type(space).__name__}")
        self.granularity, self.minimum, self.cap, self.space = granularity, minimum, cap, space

    def raw(self, design: RobotDesign) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def raw_max(self, space: DesignSpace) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _finish(self, x: float) -> int:
        b = max(self.minimum, math.ceil(x / self.granularity - 1e-9) * self.granularity)
        return b if self.cap is None else min(b, self.cap)

    def __call__(self, design: RobotDesign) -> int:
        if not isinstance(design, RobotDesign):
            raise TypeError(f"{type(self).__name__} needs a RobotDesign, got {type(design).__name__}")
        return self._finish(self.raw(design))

    @property
    def max_budget(self) -> int | None:
        if self.space is not None:
            return self._finish(self.raw_max(self.space))
        return self.cap


@register_budget("fixed")
class FixedBudget(BudgetRule):
    """The same ``timesteps`` for every design (the vanilla GFlowNet's evaluation).

    Args:
        timesteps: every design's budget (>= 1); also its ``max_budget``.
    """

    def __init__(self, timesteps: int):
        if not is_whole(timesteps) or timesteps < 1:
            raise ValueError(f"timesteps={timesteps!r} must be an int >= 1")
        super().__init__(cap=timesteps)
        self.timesteps = timesteps

    def raw(self, design: RobotDesign) -> float:
        return self.timesteps

    def __repr__(self) -> str:
        return f"FixedBudget({self.timesteps})"


@register_budget("cost_coded")
class CostCodedBudget(BudgetRule):
    """``base + per_cost * (sum of the design's cost codes)``: costlier links buy longer training.

    Args:
        base: timesteps every design gets (>= 0).
        per_cost: timesteps per unit of cost code (>= 0).
        granularity, minimum, cap, space: as in :class:`BudgetRule`.
    """

    def __init__(self, base: float, per_cost: float, *, granularity: int = 1, minimum: int = 1,
                 cap: int | None = None, space: DesignSpace | None = None):
        if not (math.isfinite(base) and base >= 0 and math.isfinite(per_cost) and per_cost >= 0):
            raise ValueError(f"base={base!r} and per_cost={per_cost!r} must be finite and >= 0 (timesteps)")
        super().__init__(granularity=granularity, minimum=minimum, cap=cap, space=space)
        self.base, self.per_cost = float(base), float(per_cost)

    def raw(self, design: RobotDesign) -> float:
        return self.base + self.per_cost * design_cost(design)

    def raw_max(self, space: DesignSpace) -> float:
        return self.base + self.per_cost * (space.max_nodes - 1) * max(space.values("cost"))

    def __repr__(self) -> str:
        return f"CostCodedBudget(base={self.base:g}, per_cost={self.per_cost:g}, cap={self.cap})"


@register_budget("per_node")
class PerNodeBudget(BudgetRule):
    """``base + per_node * design.num_nodes`` (the torso counts): bigger bodies get longer training.

    Args:
        per_node: timesteps per node (>= 0).
        base: timesteps every design gets (>= 0).
        granularity, minimum, cap, space: as in :class:`BudgetRule`.
    """

    def __init__(self, per_node: float, base: float = 0.0, *, granularity: int = 1, minimum: int = 1,
                 cap: int | None = None, space: DesignSpace | None = None):
        if not (math.isfinite(base) and base >= 0 and math.isfinite(per_node) and per_node >= 0):
            raise ValueError(f"base={base!r} and per_node={per_node!r} must be finite and >= 0 (timesteps)")
        super().__init__(granularity=granularity, minimum=minimum, cap=cap, space=space)
        self.base, self.per_node = float(base), float(per_node)

    def raw(self, design: RobotDesign) -> float:
        return self.base + self.per_node * design.num_nodes

    def raw_max(self, space: DesignSpace) -> float:
        return self.base + self.per_node * space.max_nodes

    def __repr__(self) -> str:
        return f"PerNodeBudget(per_node={self.per_node:g}, base={self.base:g}, cap={self.cap})"
