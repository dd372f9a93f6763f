"""A name → factory registry so recipes (Python or YAML) can name reward components and budget rules."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from torchrl.envs import Compose, Transform

_REGISTRY: dict[str, Callable[..., Any]] = {}


def register_reward(name: str, factory: Callable[..., Any] | None = None):
    """Register ``factory`` (a class or function) under ``name``; usable as ``@register_reward("name")``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"reward name must be a non-empty string, got {name!r}")

    def add(f: Callable[..., Any]) -> Callable[..., Any]:
        if name in _REGISTRY and _REGISTRY[name] is not f:
            raise ValueError(f"reward name {name!r} is already registered to {_REGISTRY[name]!r}")
        _REGISTRY[name] = f
        return f

    return add if factory is None else add(factory)


def available_rewards() -> list[str]:
    """The registered names, sorted."""
    return sorted(_REGISTRY)


def make_reward(name: str, **params: Any) -> Any:
    """Build the component registered as ``name`` with ``params`` (checked against its signature)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown reward component {name!r}; known: {available_rewards()}")
    factory = _REGISTRY[name]
    try:
        inspect.signature(factory).bind(**params)
    except TypeError as err:
        allowed = [p for p in inspect.signature(factory).parameters if p not in ("self", "args", "kwargs")]
        raise TypeError(f"reward component {name!r}: {err}; parameters: {allowed}") from None
    return factory(**params)


def compose_rewards(specs: Iterable[Mapping[str, Any]]) -> Compose:
    """``Compose`` the transforms described by ``[{"name": ..., **params}, ...]`` (a YAML list), in order."""
    parts = []
    for spec in specs:
        spec = dict(spec)
        if "name" not in spec:
            raise ValueError(f"reward spec {spec} has no 'name'; known names: {available_rewards()}")
        part = make_reward(spec.pop("name"), **spec)
        if not isinstance(part, Transform):
            raise TypeError(f"{type(part).__name__} is not a reward transform and cannot go into a Compose")
        parts.append(part)
    return Compose(*parts)
