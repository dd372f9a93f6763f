"""What a design space is made of: slots, nodes and the attribute option tables.

A :class:`Slot` is an attachment site with its joint; a :class:`Node` is one link (its kind and
one option index per attribute of :data:`ATTRIBUTES`). :data:`DEFAULT_OPTIONS` and
:func:`default_kinds` are the default design space's tables; :data:`OPTION_LIMITS` bounds what
any option may be, so a sign or unit mistake is caught when the space is made, not trained.
The small checks below (numbers, index lists, pairs) are what design spaces and design JSON are
parsed with: each failure is one ValueError line that names the value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from robonet.core.validate import is_real

__all__ = ["ATTRIBUTES", "DEFAULT_OPTIONS", "OPTION_LIMITS", "Node", "Slot", "SlotPath", "check_option",
           "default_kinds"]

ATTRIBUTES = ("length", "size", "gear", "cost")
"""The attributes of a link, in the order of :attr:`Node.options`."""

SlotPath = tuple[int, ...]
"""A node's name: the slot indices that lead to it from the torso (``()`` is the torso)."""

DEFAULT_OPTIONS: dict[str, tuple[float, ...]] = {
    "length": (0.2, 0.3, 0.4, 0.5, 0.6),
    "size": (0.04, 0.06, 0.08, 0.10, 0.12),
    "gear": (30.0, 60.0, 90.0, 120.0, 150.0),
    "cost": (1.0, 2.0, 3.0, 4.0, 5.0),
}
"""The default space's options: 5 per attribute, 625 combinations per attached link."""

OPTION_LIMITS: dict[str, tuple[float, float, bool, str]] = {
    "length": (0.0, 5.0, False, "m"),
    "size": (0.0, 1.0, False, "m"),
    "gear": (0.0, 1e6, False, "N·m per unit of control"),
    "cost": (0.0, 1e6, True, "budget code"),
}
"""``attribute -> (low, high, low allowed, unit)``: every option must lie in (low, high] (or [low, high]).

Ant-v5's links are 0.28–0.57 m long and 0.08 m thick, with a gear of 150. A 5 m link or a 1 m
thick capsule is no longer this kind of robot, and a gear of 1e6 on 1 cm links already makes the
physics blow up (``tests/test_ppo.py``), so a larger one could only be a unit or typing mistake.
Lengths, sizes and gears must be positive; a cost code may be 0 (a free link).
"""


def number(value: Any, what: str) -> float:
    """``value`` as a finite float, or a ValueError naming ``what`` and the value."""
    if not is_real(value) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def check_option(attribute: str, value: Any) -> float:
    """One option value of ``attribute``, checked against :data:`OPTION_LIMITS`."""
    low, high, low_ok, unit = OPTION_LIMITS[attribute]
    v = number(value, f"{attribute} option")
    if not ((low <= v) if low_ok else (low < v)) or not v <= high:
        interval = f"{'[' if low_ok else '('}{low:g}, {high:g}]"
        raise ValueError(f"{attribute} option {value!r} is not allowed; {attribute} options must lie in "
                         f"{interval} ({unit})")
    return v


def index_path(value: Any, what: str) -> SlotPath:
    """A list of ints >= 0 (a slot path or option indices) as a tuple, or a ValueError naming ``what``."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)) or not all(
            isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in value):
        raise ValueError(f"{what} must be a list of indices (ints >= 0), got {value!r}")
    return tuple(int(i) for i in value)


def pairs_of(value: Any, what: str) -> list[tuple[Any, Any]]:
    """A mapping or a list of (key, value) pairs, as pairs; anything else is a ValueError naming ``what``."""
    if isinstance(value, Mapping):
        return list(value.items())
    if isinstance(value, (list, tuple)) and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
        return [tuple(p) for p in value]
    raise ValueError(f"{what} must be a mapping, got {value!r}")


def list_of(value: Any, what: str) -> list[Any] | tuple[Any, ...]:
    """``value`` if it is a list or tuple; anything else is a ValueError naming ``what``."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
        raise ValueError(f"{what} must be a list, got {value!r}")
    return value


@dataclass(frozen=True)
class Slot:
    """An attachment site of a node, with the joint that the attached child rotates about.

    The child's frame sits at the parent's anchor (the torso centre, or the tip of a link),
    turned by ``yaw`` about z and then ``pitch`` about y, and moved ``offset`` along its own +x.
    The link runs along the child's +x.

    Args:
        yaw: turn of the child's frame about z, in degrees.
        pitch: then about y, in degrees; positive pitch points down.
        offset: then along the child's +x, in metres (0.25 puts a hip on the rim of the default torso).
        joint: ``"hinge"`` (actuated) or ``"fixed"`` (welded to the parent, no actuator, as the
            Ant's auxiliary hip segments are).
        axis: the hinge axis, in the child's frame (a nonzero 3-vector).
        range: the hinge's ``(low, high)`` limits in degrees, ``low < high``.
        child_kind: the node kind attached here (one of the space's kinds).
    """

    yaw: float = 0.0
    pitch: float = 0.0
    offset: float = 0.0
    joint: str = "hinge"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    range: tuple[float, float] = (-30.0, 30.0)
    child_kind: str = "link"

    def __post_init__(self):
        for name in ("yaw", "pitch", "offset"):  # checked, kept as given: the design JSON (a cache key) shows them
            number(getattr(self, name), f"slot {name}")
        if self.joint not in ("hinge", "fixed"):
            raise ValueError(f"slot joint {self.joint!r} is not allowed; use 'hinge' or 'fixed'")
        if not isinstance(self.child_kind, str):
            raise ValueError(f"slot child_kind must be a kind name, got {self.child_kind!r}")
        for name, size in (("axis", 3), ("range", 2)):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or len(v) != size:
                raise ValueError(f"slot {name} must be {size} numbers, got {v!r}")
            object.__setattr__(self, name, tuple(number(x, f"slot {name}") for x in v))
        if not any(self.axis):
            raise ValueError(f"slot axis {list(self.axis)} must be a nonzero 3-vector")
        if self.range[0] >= self.range[1]:
            raise ValueError(f"slot range {self.range} must be (low, high) with low < high")


@dataclass(frozen=True)
class Node:
    """One link (or the torso).

    Args:
        kind: the node kind (the torso's is the space's ``root_kind``).
        options: one option index per attribute of :data:`ATTRIBUTES` (empty for the torso).
    """

    kind: str
    options: tuple[int, ...] = ()


_SLOT_FIELDS = tuple(f.name for f in fields(Slot))


def slot_to_dict(s: Slot) -> dict[str, Any]:
    """A slot as JSON-able values, in field order (part of the design JSON, so of the archive's key)."""
    out = {}
    for name in _SLOT_FIELDS:
        v = getattr(s, name)
        out[name] = list(v) if isinstance(v, tuple) else v
    return out


def slot_from(value: Slot | Mapping[str, Any], where: str) -> Slot:
    """A :class:`Slot` from itself or a mapping of its fields; an unknown field names ``where``."""
    if isinstance(value, Slot):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} must be a mapping of slot fields, got {value!r}")
    unknown = sorted(set(value) - set(_SLOT_FIELDS))
    if unknown:
        raise ValueError(f"{where} has unknown fields {unknown}; allowed: {', '.join(_SLOT_FIELDS)}")
    return Slot(**value)


def default_kinds() -> dict[str, tuple[Slot, ...]]:
    """The default space's node kinds: a torso with four hips, links with three sites each.

    Torso: four hips on the rim, pointing 20° down and swinging about their own z (as Ant-v5's
    hips swing); the tilt lets a torso on four single links stand (on flat hips the torso rests
    on the ground, which ends the episode at once). Link: three sites at its tip, 30° down,
    straight and 60° to each side, swinging up and down (knee-like).
    """
    return {
        "torso": tuple(Slot(yaw=a, pitch=20.0, offset=0.25, axis=(0, 0, 1), range=(-30, 30))
                       for a in (45, 135, 225, 315)),
        "link": tuple(Slot(yaw=y, pitch=30.0, axis=(0, 1, 0), range=(-30, 30)) for y in (0.0, 60.0, -60.0)),
    }
