"""Robot designs as trees of capsule links, identified by slot paths.

A node is named by the path of slot indices that leads to it from the root torso, so two
action orders that build the same tree give the same :class:`RobotDesign`: equality, hashing
and :attr:`RobotDesign.key` depend on the paths and attributes only, never on insertion order.
That is what makes the uniform backward policy over removable leaves exact for a GFlowNet.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

ATTRIBUTES = ("length", "size", "gear", "cost")
Path = tuple[int, ...]


@dataclass(frozen=True)
class Slot:
    """An attachment site of a node, with the joint that the attached child rotates about.

    The child's frame sits at the parent's anchor (the torso centre, or the tip of a link),
    turned by ``yaw`` about z and then ``pitch`` about y (degrees; positive pitch points down),
    and moved ``offset`` along its own +x (0.25 puts a hip on the rim of the default torso).
    The link runs along the child's +x and swings about ``axis`` (child frame) within ``range``
    degrees. ``joint="fixed"``
    welds the child to its parent (no actuator), as the Ant's auxiliary hip segments are.
    """

    yaw: float = 0.0
    pitch: float = 0.0
    offset: float = 0.0
    joint: str = "hinge"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    range: tuple[float, float] = (-30.0, 30.0)
    child_kind: str = "link"

    def __post_init__(self):
        if self.joint not in ("hinge", "fixed"):
            raise ValueError(f"slot joint {self.joint!r} is not allowed; use 'hinge' or 'fixed'")
        if self.range[0] >= self.range[1]:
            raise ValueError(f"slot range {self.range} must be (low, high) with low < high")
        object.__setattr__(self, "axis", tuple(float(a) for a in self.axis))
        object.__setattr__(self, "range", tuple(float(r) for r in self.range))


@dataclass(frozen=True)
class Node:
    """One link (or the torso): its kind and one option index per attribute."""

    kind: str
    options: tuple[int, ...] = ()


def _default_kinds() -> dict[str, tuple[Slot, ...]]:
    # Torso: four hips on the rim, pointing 20° down and swinging about their own z (as Ant-v5's
    # hips swing); the tilt lets a torso on four single links stand (on flat hips the torso
    # rests on the ground, which ends the episode at once). Link: three sites at its tip, 30° down,
    # straight and 60° to each side, swinging up and down (knee-like).
    return {
        "torso": tuple(Slot(yaw=a, pitch=20.0, offset=0.25, axis=(0, 0, 1), range=(-30, 30))
                       for a in (45, 135, 225, 315)),
        "link": tuple(Slot(yaw=y, pitch=30.0, axis=(0, 1, 0), range=(-30, 30)) for y in (0.0, 60.0, -60.0)),
    }


DEFAULT_OPTIONS: dict[str, tuple[float, ...]] = {
    "length": (0.2, 0.3, 0.4, 0.5, 0.6),
    "size": (0.04, 0.06, 0.08, 0.10, 0.12),
    "gear": (30.0, 60.0, 90.0, 120.0, 150.0),
    "cost": (1.0, 2.0, 3.0, 4.0, 5.0),
}


@dataclass(frozen=True, eq=True)
class DesignSpace:
    """What may be built: node kinds with their slots, attribute options and a node limit.

    ``initial`` lists the fixed links every design starts from, as ``(path, option indices)``;
    the torso (path ``()``) is always there. ``options`` maps each attribute of
    :data:`ATTRIBUTES` to its allowed values; an attribute with a single value is not a choice.
    """

    max_nodes: int = 8
    kinds: tuple[tuple[str, tuple[Slot, ...]], ...] = field(default_factory=lambda: tuple(_default_kinds().items()))
    options: tuple[tuple[str, tuple[float, ...]], ...] = field(default_factory=lambda: tuple(DEFAULT_OPTIONS.items()))
    root_kind: str = "torso"
    torso_radius: float = 0.25
    initial: tuple[tuple[Path, tuple[int, ...]], ...] = ()

    def __post_init__(self):
        # Accept plain dicts and lists from users and YAML; store hashable tuples.
        kinds = self.kinds.items() if isinstance(self.kinds, Mapping) else self.kinds
        kinds = tuple((str(k), tuple(s if isinstance(s, Slot) else Slot(**s) for s in slots)) for k, slots in kinds)
        object.__setattr__(self, "kinds", kinds)
        opts = dict(self.options.items() if isinstance(self.options, Mapping) else self.options)
        missing = [a for a in ATTRIBUTES if a not in opts]
        unknown = [a for a in opts if a not in ATTRIBUTES]
        if missing or unknown:
            raise ValueError(f"options must give exactly {ATTRIBUTES}; missing {missing}, unknown {unknown}")
        object.__setattr__(self, "options", tuple((a, tuple(float(v) for v in opts[a])) for a in ATTRIBUTES))
        for a, values in self.options:
            if not values:
                raise ValueError(f"attribute {a!r} needs at least one option")
        object.__setattr__(
            self, "initial", tuple((tuple(int(i) for i in p), tuple(int(o) for o in opt)) for p, opt in self.initial)
        )
        if self.max_nodes < 1 + len(self.initial):
            raise ValueError(f"max_nodes={self.max_nodes} is below the {1 + len(self.initial)} initial nodes")
        kind_names = dict(kinds)
        if self.root_kind not in kind_names:
            raise ValueError(f"root_kind {self.root_kind!r} is not one of the kinds {sorted(kind_names)}")
        for name, slots in kinds:
            for s in slots:
                if s.child_kind not in kind_names:
                    raise ValueError(f"slot of kind {name!r} names unknown child_kind {s.child_kind!r}")

    # -- lookups -----------------------------------------------------------------------------
    def slots(self, kind: str) -> tuple[Slot, ...]:
        for name, slots in self.kinds:
            if name == kind:
                return slots
        raise ValueError(f"unknown node kind {kind!r}; known kinds: {[k for k, _ in self.kinds]}")

    def values(self, attribute: str) -> tuple[float, ...]:
        for name, vals in self.options:
            if name == attribute:
                return vals
        raise ValueError(f"unknown attribute {attribute!r}; allowed: {ATTRIBUTES}")

    @property
    def num_options(self) -> tuple[int, ...]:
        """Number of options of each attribute, in :data:`ATTRIBUTES` order."""
        return tuple(len(v) for _, v in self.options)

    @property
    def num_combinations(self) -> int:
        return math.prod(self.num_options)

    @property
    def max_slots(self) -> int:
        return max(len(slots) for _, slots in self.kinds)

    @property
    def kind_names(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.kinds)

    def option_index(self, attribute: str, value: float) -> int:
        vals = self.values(attribute)
        for i, v in enumerate(vals):
            if math.isclose(v, float(value), rel_tol=1e-9, abs_tol=1e-12):
                return i
        raise ValueError(f"unknown {attribute} option {value!r}; allowed: {list(vals)}")

    def initial_design(self) -> RobotDesign:
        design = RobotDesign(self, {(): Node(self.root_kind)})
        for path, opts in self.initial:
            design = design.attach_indices(path[:-1], path[-1], opts)
        return design

    # -- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "max_nodes": self.max_nodes,
            "root_kind": self.root_kind,
            "torso_radius": self.torso_radius,
            "options": {a: list(v) for a, v in self.options},
            "kinds": {k: [_slot_dict(s) for s in slots] for k, slots in self.kinds},
            "initial": [[list(p), list(o)] for p, o in self.initial],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DesignSpace:
        allowed = {"max_nodes", "root_kind", "torso_radius", "options", "kinds", "initial"}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(f"unknown design space keys {unknown}; allowed: {sorted(allowed)}")
        d = dict(d)
        if "kinds" in d:
            d["kinds"] = {k: tuple(Slot(**_slot_args(s)) for s in slots) for k, slots in d["kinds"].items()}
        return cls(**d)


def _slot_dict(s: Slot) -> dict[str, Any]:
    return {
        "yaw": s.yaw,
        "pitch": s.pitch,
        "offset": s.offset,
        "joint": s.joint,
        "axis": list(s.axis),
        "range": list(s.range),
        "child_kind": s.child_kind,
    }


def _slot_args(s: Mapping[str, Any] | Slot) -> dict[str, Any]:
    if isinstance(s, Slot):
        return _slot_dict(s)
    s = dict(s)
    for k in ("axis", "range"):
        if k in s:
            s[k] = tuple(s[k])
    return s


class RobotDesign:
    """An immutable tree of capsule links rooted at a torso.

    ``nodes`` maps each slot path to its :class:`Node`; paths sort parents before children,
    which is the canonical node order used by :attr:`key`, the MJCF builder and the tensors of
    the design env.
    """

    __slots__ = ("space", "_nodes", "_key", "_hash")

    def __init__(self, space: DesignSpace, nodes: Mapping[Path, Node]):
        self.space = space
        self._nodes: dict[Path, Node] = dict(sorted(nodes.items()))
        self._key: str | None = None
        self._hash: int | None = None

    # -- structure ---------------------------------------------------------------------------
    @property
    def nodes(self) -> Mapping[Path, Node]:
        return dict(self._nodes)

    @property
    def paths(self) -> tuple[Path, ...]:
        return tuple(self._nodes)

    @property
    def num_nodes(self) -> int:
        return len(self._nodes)

    def node(self, path: Iterable[int]) -> Node:
        path = tuple(path)
        try:
            return self._nodes[path]
        except KeyError:
            raise ValueError(f"no node at path {list(path)}; nodes: {[list(p) for p in self._nodes]}") from None

    def children(self, path: Path) -> list[Path]:
        n = len(path)
        return [p for p in self._nodes if len(p) == n + 1 and p[:n] == path]

    def free_slots(self, path: Path) -> list[int]:
        node = self.node(path)
        used = {p[-1] for p in self.children(tuple(path))}
        return [i for i in range(len(self.space.slots(node.kind))) if i not in used]

    def leaves(self) -> list[Path]:
        """Nodes without children (the torso counts when it stands alone)."""
        parents = {p[:-1] for p in self._nodes if p}
        return [p for p in self._nodes if p not in parents]

    def removable_leaves(self) -> list[Path]:
        """Leaves that are not part of the space's initial design: the parents of this state."""
        fixed = {p for p, _ in self.space.initial} | {()}
        return [p for p in self.leaves() if p not in fixed]

    def slot(self, path: Path) -> Slot:
        """The slot of its parent that the node at ``path`` hangs from."""
        if not path:
            raise ValueError("the torso hangs from no slot")
        return self.space.slots(self._nodes[path[:-1]].kind)[path[-1]]

    def value(self, path: Path, attribute: str) -> float:
        idx = ATTRIBUTES.index(attribute)
        return self.space.values(attribute)[self.node(path).options[idx]]

    # -- growth ------------------------------------------------------------------------------
    def attach_indices(self, parent: Iterable[int], slot: int, options: Iterable[int]) -> RobotDesign:
        """Attach a link with option *indices* (the hot path of the design env)."""
        parent = tuple(parent)
        node = self.node(parent)
        slots = self.space.slots(node.kind)
        if not 0 <= slot < len(slots):
            raise ValueError(f"slot {slot} does not exist on node {list(parent)} of kind {node.kind!r}; "
                             f"allowed: 0..{len(slots) - 1}")
        child = parent + (int(slot),)
        if child in self._nodes:
            raise ValueError(f"slot {slot} of node {list(parent)} is occupied; free slots: {self.free_slots(parent)}")
        if self.num_nodes >= self.space.max_nodes:
            raise ValueError(f"design already has {self.num_nodes} nodes, the limit max_nodes={self.space.max_nodes}")
        options = tuple(int(o) for o in options)
        if len(options) != len(ATTRIBUTES):
            raise ValueError(f"need one option index per attribute {ATTRIBUTES}, got {options}")
        for a, o, n in zip(ATTRIBUTES, options, self.space.num_options):
            if not 0 <= o < n:
                raise ValueError(f"unknown {a} option index {o}; allowed: 0..{n - 1}")
        nodes = dict(self._nodes)
        nodes[child] = Node(slots[slot].child_kind, options)
        return RobotDesign(self.space, nodes)

    def attach(self, parent: Iterable[int], slot: int, **values: float) -> RobotDesign:
        """Attach a link at ``slot`` of the node at ``parent`` with attribute *values*.

        An attribute with a single option may be left out.
        """
        unknown = sorted(set(values) - set(ATTRIBUTES))
        if unknown:
            raise ValueError(f"unknown attributes {unknown}; allowed: {list(ATTRIBUTES)}")
        idx = []
        for a in ATTRIBUTES:
            if a in values:
                idx.append(self.space.option_index(a, values[a]))
            elif len(self.space.values(a)) == 1:
                idx.append(0)
            else:
                raise ValueError(f"attribute {a!r} is required; allowed values: {list(self.space.values(a))}")
        return self.attach_indices(parent, slot, idx)

    def remove(self, path: Iterable[int]) -> RobotDesign:
        path = tuple(path)
        if path not in self.removable_leaves():
            raise ValueError(f"node {list(path)} is not a removable leaf; removable: "
                             f"{[list(p) for p in self.removable_leaves()]}")
        nodes = dict(self._nodes)
        del nodes[path]
        return RobotDesign(self.space, nodes)

    # -- identity ----------------------------------------------------------------------------
    @property
    def key(self) -> str:
        """Canonical text of the tree: the same for every order of attaching its links."""
        if self._key is None:
            self._key = ";".join(
                f"{'.'.join(map(str, p)) or 'r'}:{n.kind}:{','.join(map(str, n.options))}"
                for p, n in self._nodes.items()
            )
        return self._key

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RobotDesign) and self.key == other.key and self.space == other.space

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(self.key)
        return self._hash

    def __repr__(self) -> str:
        return f"RobotDesign({self.num_nodes} nodes: {self.key})"

    # -- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = []
        for p, n in self._nodes.items():
            entry: dict[str, Any] = {"path": list(p), "kind": n.kind}
            if p:
                entry.update({a: self.space.values(a)[o] for a, o in zip(ATTRIBUTES, n.options)})
            out.append(entry)
        return {"space": self.space.to_dict(), "nodes": out}

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], space: DesignSpace | None = None) -> RobotDesign:
        if space is None:
            if "space" not in d:
                raise ValueError("design JSON has no 'space' and none was given")
            space = DesignSpace.from_dict(d["space"])
        design = RobotDesign(space, {(): Node(space.root_kind)})
        # Attach in path order so that every parent exists before its children.
        for entry in sorted(d["nodes"], key=lambda e: tuple(e["path"])):
            path = tuple(entry["path"])
            if not path:
                continue
            design = design.attach(path[:-1], path[-1], **{a: entry[a] for a in ATTRIBUTES if a in entry})
        return design

    @classmethod
    def from_json(cls, text: str, space: DesignSpace | None = None) -> RobotDesign:
        return cls.from_dict(json.loads(text), space)


def random_design(space: DesignSpace, num_nodes: int, rng) -> RobotDesign:
    """A design of exactly ``num_nodes`` nodes grown by attaching random links at random free slots.

    ``rng`` is a ``numpy.random.Generator``. Not uniform over designs (that is the design env's
    job); a quick source of varied designs for tests, benchmarks and smoke checks.
    """
    if not space.initial_design().num_nodes <= num_nodes <= space.max_nodes:
        raise ValueError(f"num_nodes={num_nodes} must lie between the initial design's "
                         f"{space.initial_design().num_nodes} and max_nodes={space.max_nodes}")
    d = space.initial_design()
    while d.num_nodes < num_nodes:
        free = [(p, s) for p in d.paths for s in d.free_slots(p)]
        if not free:
            raise ValueError(f"no free slot left at {d.num_nodes} nodes; cannot grow to {num_nodes}")
        p, s = free[rng.integers(len(free))]
        d = d.attach_indices(p, s, [int(rng.integers(k)) for k in space.num_options])
    return d


def ant_v5_space() -> DesignSpace:
    """The design space in which Gymnasium's Ant-v5 is one design.

    Each Ant leg is a welded auxiliary segment, a hip link (hinge about z, ±30°) and an ankle link
    (hinge about the link's horizontal normal, 30..70°, bending down); lengths 0.2√2 and 0.4√2.
    """
    hip = Slot(yaw=0.0, axis=(0, 0, 1), range=(-30, 30), child_kind="thigh")
    ankle = Slot(yaw=0.0, axis=(0, 1, 0), range=(30, 70), child_kind="shin")
    legs = tuple(Slot(yaw=a, offset=0.0, joint="fixed", child_kind="aux") for a in (45, 135, 225, 315))
    return DesignSpace(
        max_nodes=13,
        kinds={"torso": legs, "aux": (hip,), "thigh": (ankle,), "shin": ()},
        options={
            "length": (0.2 * math.sqrt(2), 0.4 * math.sqrt(2)),
            "size": (0.08,),
            "gear": (150.0,),
            "cost": (1.0,),
        },
    )


def ant_v5_design() -> RobotDesign:
    """Gymnasium's Ant-v5 morphology as a :class:`RobotDesign` (the hand-made baseline)."""
    space = ant_v5_space()
    short, long_ = space.values("length")
    d = space.initial_design()
    for leg in range(4):
        d = d.attach((), leg, length=short).attach((leg,), 0, length=short).attach((leg, 0), 0, length=long_)
    return d
