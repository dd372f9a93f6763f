"""The reward transforms by name, so a recipe's ``rewards:`` list (YAML or Python) can build a ``Compose``.

Only TorchRL transforms are registered here; budget rules have their own registry
(:data:`robonet.rewards.budget.BUDGETS`) and schedules are built where they are used.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

from torchrl.envs import Compose, Transform

from robonet.core.registry import USER_COMPONENTS_HINT, Registry

#: Reward transforms by name: ``rate``, ``cost_penalty``, ``log_reward``, ``reward_exponent`` and yours.
REWARDS = Registry("reward component", returns=Transform, hint=USER_COMPONENTS_HINT)


def register_reward(name: str, factory: Callable[..., Transform] | None = None, *, overwrite: bool = False):
    """Register a reward transform (a ``Transform`` subclass, or a function returning one) under ``name``.

    Usable as ``@register_reward("name")`` or as a call ``register_reward("name", factory)``.
    """
    return REWARDS.register(name, factory, overwrite=overwrite)


def available_rewards() -> list[str]:
    """The registered reward transforms, sorted."""
    return REWARDS.names()


def make_reward(name: str, **params: Any) -> Transform:
    """Build the reward transform registered as ``name`` with ``params`` (checked against its signature)."""
    return REWARDS.make(name, **params)


def compose_rewards(specs: Iterable[Mapping[str, Any]]) -> Compose:
    """``Compose`` the transforms described by ``[{"name": ..., **params}, ...]`` (a YAML list), in order."""
    parts = []
    for spec in specs:
        spec = dict(spec)
        if "name" not in spec:
            raise ValueError(f"reward spec {spec} has no 'name'; available: {', '.join(available_rewards())}")
        parts.append(make_reward(spec.pop("name"), **spec))
    return Compose(*parts)
