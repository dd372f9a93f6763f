"""Robot designs as trees of capsule links, identified by slot paths.

A node is named by the path of slot indices that leads to it from the root torso, so two
action orders that build the same tree give the same :class:`RobotDesign`: equality, hashing
and :attr:`RobotDesign.key` depend on the paths and attributes only, never on insertion order.
That is what makes the uniform backward policy over removable leaves exact for a GFlowNet.

Slots, nodes and the option tables are in :mod:`robonet.envs.slots`; ready-made spaces and
designs (Ant-v5, random designs) in :mod:`robonet.envs.presets`.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from robonet.envs.slots import (
    ATTRIBUTES,
    DEFAULT_OPTIONS,
    Node,
    Slot,
    SlotPath,
    check_option,
    default_kinds,
    index_path,
    list_of,
    number,
    pairs_of,
    slot_from,
    slot_to_dict,
)

__all__ = ["ATTRIBUTES", "DEFAULT_OPTIONS", "DesignSpace", "Node", "RobotDesign", "Slot", "SlotPath", "design_cost"]

_SPACE_KEYS = ("max_nodes", "root_kind", "torso_radius", "options", "kinds", "initial")
_NODE_KEYS = ("path", "kind", *ATTRIBUTES)
_MAX_TORSO_RADIUS = 1.0  # m; like a 1 m thick link, anything larger is a unit mistake
ENUMERATE_LIMIT = 100_000
"""The most designs :meth:`DesignSpace.enumerate` lists unless told otherwise."""


@dataclass(frozen=True, eq=True)
class DesignSpace:
    """What may be built: node kinds with their slots, attribute options and a node limit.

    Plain dicts and lists are accepted (from users, YAML and design JSON) and stored as hashable
    tuples; every value is checked here, so a bad space fails when it is made, with one line that
    names the value, and never reaches the physics.

    A custom body plan: a torso with two hips facing each other, thighs with one knee, shins
    with no slot; lengths and gears are choices, size and cost are fixed (left out, so they take
    the middle value of :data:`DEFAULT_OPTIONS`)::

        from robonet.envs.design import DesignSpace, Slot

        space = DesignSpace(
            max_nodes=5,
            kinds={"torso": [Slot(yaw=0, pitch=20, offset=0.25, child_kind="thigh"),
                             Slot(yaw=180, pitch=20, offset=0.25, child_kind="thigh")],
                   "thigh": [Slot(pitch=30, axis=(0, 1, 0), child_kind="shin")],
                   "shin": []},
            options={"length": [0.2, 0.4], "gear": [30.0, 90.0]},
        )
        designs = space.enumerate()          # every design of the space: here 441

    Args:
        max_nodes: the most nodes a design may have, the torso included.
        kinds: node kind name -> its slots (:class:`Slot`); default: :func:`~robonet.envs.slots.default_kinds`.
        options: attribute of :data:`ATTRIBUTES` -> its allowed values (each within
            :data:`~robonet.envs.slots.OPTION_LIMITS`); an attribute with a
            single value is not a choice, and one left out is fixed at the middle value of
            :data:`DEFAULT_OPTIONS` (0.4 m long, 0.08 m thick, gear 90, cost 3).
        root_kind: the torso's kind.
        torso_radius: the torso sphere's radius in metres, in (0, 1].
        initial: the fixed links every design starts from, as ``(path, option indices)``; the
            torso (path ``()``) is always there.
    """

    max_nodes: int = 8
    kinds: tuple[tuple[str, tuple[Slot, ...]], ...] = field(default_factory=lambda: tuple(default_kinds().items()))
    options: tuple[tuple[str, tuple[float, ...]], ...] = field(default_factory=lambda: tuple(DEFAULT_OPTIONS.items()))
    root_kind: str = "torso"
    torso_radius: float = 0.25
    initial: tuple[tuple[SlotPath, tuple[int, ...]], ...] = ()

    def __post_init__(self):
        kinds = []
        for name, slots in pairs_of(self.kinds, "design space kinds"):
            if not isinstance(name, str):
                raise ValueError(f"a node kind's name must be text, got {name!r}")
            slots = list_of(slots, f"the slots of kind {name!r}")
            kinds.append((name, tuple(slot_from(s, f"slot {i} of kind {name!r}") for i, s in enumerate(slots))))
        object.__setattr__(self, "kinds", tuple(kinds))
        opts = dict(pairs_of(self.options, "design space options"))
        unknown = [a for a in opts if a not in ATTRIBUTES]
        if unknown:
            raise ValueError(f"unknown design space options {unknown}; allowed: {', '.join(ATTRIBUTES)}")
        options = []
        for a in ATTRIBUTES:
            given = opts.get(a, (DEFAULT_OPTIONS[a][len(DEFAULT_OPTIONS[a]) // 2],))
            values = tuple(check_option(a, v) for v in list_of(given, f"the {a} options"))
            if not values:
                raise ValueError(f"attribute {a!r} needs at least one option")
            options.append((a, values))
        object.__setattr__(self, "options", tuple(options))
        initial = []
        for entry in list_of(self.initial, "design space initial"):
            if not isinstance(entry, (list, tuple)) or len(entry) != 2:
                raise ValueError(f"an initial link must be (path, option indices), got {entry!r}")
            path = index_path(entry[0], "an initial link's path")
            if not path:
                raise ValueError("an initial link's path must not be empty: the torso is always there")
            initial.append((path, index_path(entry[1], f"initial link {list(path)}'s option indices")))
        object.__setattr__(self, "initial", tuple(initial))
        if isinstance(self.max_nodes, bool) or not isinstance(self.max_nodes, int) or self.max_nodes < 1:
            raise ValueError(f"max_nodes must be an int >= 1, got {self.max_nodes!r}")
        if self.max_nodes < 1 + len(self.initial):
            raise ValueError(f"max_nodes={self.max_nodes} is below the {1 + len(self.initial)} initial nodes")
        if not 0 < number(self.torso_radius, "torso_radius") <= _MAX_TORSO_RADIUS:
            raise ValueError(f"torso_radius {self.torso_radius!r} is not allowed; it must lie in "
                             f"(0, {_MAX_TORSO_RADIUS:g}] (m)")
        kind_names = dict(kinds)
        if not isinstance(self.root_kind, str) or self.root_kind not in kind_names:
            raise ValueError(f"root_kind {self.root_kind!r} is not one of the kinds {sorted(kind_names)}")
        for name, slots in kinds:
            for s in slots:
                if s.child_kind not in kind_names:
                    raise ValueError(f"slot of kind {name!r} names unknown child_kind {s.child_kind!r}")
        try:  # the initial links must fit the kinds, slots and options
            self.initial_design()
        except ValueError as err:
            raise ValueError(f"design space initial links: {err}") from None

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
        if not isinstance(value, bool) and isinstance(value, (int, float)):
            for i, v in enumerate(vals):
                if math.isclose(v, float(value), rel_tol=1e-9, abs_tol=1e-12):
                    return i
        raise ValueError(f"unknown {attribute} option {value!r}; allowed: {list(vals)}")

    def enumerate(self, limit: int = ENUMERATE_LIMIT) -> list[RobotDesign]:
        """Every design of the space (each a possible terminal state of the generator), smallest first.

        For small spaces: the exact distribution of a sampler (:func:`robonet.gflownet.exact.terminal_distribution`)
        and the exactness checks are sums over this list. Above ``limit`` designs it stops with one
        line that says so (the count grows as (slots × combinations)^nodes).
        """
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise ValueError(f"limit must be an int >= 1, got {limit!r}")
        start = self.initial_design()
        level, found = {start.key: start}, {start.key: start}
        while level:
            nxt: dict[str, RobotDesign] = {}
            for design in level.values():
                for *_, child in design.successors():
                    if child.key not in found:
                        found[child.key] = nxt[child.key] = child
                        if len(found) > limit:
                            raise ValueError(f"the design space has more than {limit} designs, too many to enumerate; "
                                             f"allowed: at most limit={limit} (lower max_nodes or options, or raise limit)")
            level = nxt
        return list(found.values())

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
            "kinds": {k: [slot_to_dict(s) for s in slots] for k, slots in self.kinds},
            "initial": [[list(p), list(o)] for p, o in self.initial],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DesignSpace:
        """The inverse of :meth:`to_dict` (keys left out take their defaults)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"a design space must be a mapping of {', '.join(_SPACE_KEYS)}, got {d!r}")
        unknown = sorted(set(d) - set(_SPACE_KEYS))
        if unknown:
            raise ValueError(f"unknown design space keys {unknown}; allowed: {sorted(_SPACE_KEYS)}")
        return cls(**d)


class RobotDesign:
    """An immutable tree of capsule links rooted at a torso.

    ``nodes`` maps each slot path to its :class:`Node`; paths sort parents before children,
    which is the canonical node order used by :attr:`key`, the MJCF builder and the tensors of
    the design env. Designs are grown with :meth:`attach` / :meth:`attach_indices` (which check
    every step) and read from JSON with :meth:`from_json`; the constructor itself trusts ``nodes``.

    Args:
        space: the design space the tree belongs to (its options give the attribute values).
        nodes: slot path -> :class:`Node`, the torso at ``()`` included.
    """

    __slots__ = ("space", "_nodes", "_key", "_hash")

    def __init__(self, space: DesignSpace, nodes: Mapping[SlotPath, Node]):
        self.space = space
        self._nodes: dict[SlotPath, Node] = dict(sorted(nodes.items()))
        self._key: str | None = None
        self._hash: int | None = None

    # -- structure ---------------------------------------------------------------------------
    @property
    def nodes(self) -> Mapping[SlotPath, Node]:
        return dict(self._nodes)

    @property
    def paths(self) -> tuple[SlotPath, ...]:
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

    def children(self, path: SlotPath) -> list[SlotPath]:
        n = len(path)
        return [p for p in self._nodes if len(p) == n + 1 and p[:n] == path]

    def free_slots(self, path: SlotPath) -> list[int]:
        node = self.node(path)
        used = {p[-1] for p in self.children(tuple(path))}
        return [i for i in range(len(self.space.slots(node.kind))) if i not in used]

    def leaves(self) -> list[SlotPath]:
        """Nodes without children (the torso counts when it stands alone)."""
        parents = {p[:-1] for p in self._nodes if p}
        return [p for p in self._nodes if p not in parents]

    def removable_leaves(self) -> list[SlotPath]:
        """Leaves that are not part of the space's initial design: the parents of this state."""
        fixed = {p for p, _ in self.space.initial} | {()}
        return [p for p in self.leaves() if p not in fixed]

    def slot(self, path: SlotPath) -> Slot:
        """The slot of its parent that the node at ``path`` hangs from."""
        if not path:
            raise ValueError("the torso hangs from no slot")
        return self.space.slots(self._nodes[path[:-1]].kind)[path[-1]]

    def value(self, path: SlotPath, attribute: str) -> float:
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

    def successors(self) -> list[tuple[SlotPath, int, tuple[int, ...], RobotDesign]]:
        """Every design one attached link away, as ``(parent path, slot, option indices, design)``.

        Each free slot with each option combination; none at ``max_nodes``.
        """
        if self.num_nodes >= self.space.max_nodes:
            return []
        combos = list(itertools.product(*(range(n) for n in self.space.num_options)))
        return [(p, s, c, self.attach_indices(p, s, c)) for p in self._nodes for s in self.free_slots(p) for c in combos]

    def remove(self, path: Iterable[int]) -> RobotDesign:
        path = tuple(path)
        if path not in self.removable_leaves():
            raise ValueError(f"node {list(path)} is not a removable leaf; removable: "
                             f"{[list(p) for p in self.removable_leaves()]}")
        nodes = dict(self._nodes)
        del nodes[path]
        return RobotDesign(self.space, nodes)

    def links_differing(self, other: RobotDesign) -> int:
        """How many slot paths differ between the two trees: a link on one only, or on both with other
        kinds or options. 0 for the same design; an edit (a link's options drawn anew, a leaf added
        or removed) changes it by at most 1."""
        theirs = other._nodes
        return sum(self._nodes.get(p) != theirs.get(p) for p in self._nodes.keys() | theirs.keys())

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
        """The inverse of :meth:`to_dict`; ``space`` replaces the embedded one if given.

        Whatever is wrong with ``d`` is one ValueError line that names the node and the value.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"a design must be an object with 'space' and 'nodes', got {type(d).__name__}")
        if space is None:
            if "space" not in d:
                raise ValueError("design JSON has no 'space' and none was given")
            space = DesignSpace.from_dict(d["space"])
        if "nodes" not in d:
            raise ValueError("design JSON has no 'nodes' list")
        entries = {}
        for i, entry in enumerate(list_of(d["nodes"], "design 'nodes'")):
            if not isinstance(entry, Mapping):
                raise ValueError(f"design node {i} must be an object with 'path', 'kind' and attributes, got {entry!r}")
            path = index_path(entry.get("path"), f"design node {i}'s path")
            unknown = sorted(set(entry) - set(_NODE_KEYS))
            if unknown:
                raise ValueError(f"design node {list(path)} has unknown keys {unknown}; allowed: {', '.join(_NODE_KEYS)}")
            if path in entries:
                raise ValueError(f"design node {list(path)} is listed twice")
            entries[path] = entry
        design = RobotDesign(space, {(): Node(space.root_kind)})
        for path in sorted(entries):  # parents before their children
            entry = entries[path]
            if path:
                try:
                    design = design.attach(path[:-1], path[-1], **{a: entry[a] for a in ATTRIBUTES if a in entry})
                except ValueError as err:
                    raise ValueError(f"design node {list(path)}: {err}") from None
            kind = design.node(path).kind
            if entry.get("kind", kind) != kind:
                raise ValueError(f"design node {list(path)} has kind {entry['kind']!r}, but its slot holds a {kind!r}")
        return design

    @classmethod
    def from_json(cls, text: str, space: DesignSpace | None = None) -> RobotDesign:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"design JSON is not valid JSON: {err}") from None
        return cls.from_dict(data, space)


def design_cost(design: RobotDesign) -> float:
    """The sum of the cost-code values of a design's links (the torso has none)."""
    if not isinstance(design, RobotDesign):
        raise TypeError(f"design_cost needs a RobotDesign, got {type(design).__name__}")
    return float(sum(design.value(p, "cost") for p in design.paths if p))
