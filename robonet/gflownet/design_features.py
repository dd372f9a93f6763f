"""A design as a fixed-length vector of named feature groups: what the score models read.

A design is a tree of links on a torso, so two designs rarely share a node-by-node layout; what a
candidate's score depends on is better read from summaries: how many links and legs, how far each
leg reaches, its mean size and gear, its cost, and the body's shape. The groups are kept apart
(:attr:`DesignFeaturiser.groups`) so that a model can give each its own kernel or leave it out
(:class:`~robonet.gflownet.score_model.GPScoreModel` reads :data:`SUMMARY_GROUPS`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from robonet.envs.design import ATTRIBUTES, DesignSpace, RobotDesign

__all__ = ["LEG_FEATURES", "SHAPE_FEATURES", "SUMMARY_GROUPS", "DesignFeaturiser"]

LEG_FEATURES = ("links", "reach", "length", "size", "gear", "cost")
SUMMARY_GROUPS = ("global", "sorted_legs", "shape", "leg_count")
"""The groups :class:`GPScoreModel` reads by default: every summary that does not depend on which
torso slot a leg hangs from."""
SHAPE_FEATURES = ("total_reach", "max_reach", "min_reach", "reach_spread", "max_leg_links", "min_leg_links",
                  "leaves_per_leg")


class DesignFeaturiser:
    """A design as a float vector whose entries fall in named groups (:attr:`groups`).

    Groups: ``global`` (links, total cost, total length, mean size, mean gear, leaves, max depth,
    legs), ``legs`` (:data:`LEG_FEATURES` for each torso slot, zeros where it is empty),
    ``balance`` (the std over the torso slots of links, reach and length: symmetric bodies have
    0), ``options`` (per depth 1, 2 and ≥ 3, the count of each option of each attribute that has a
    choice), ``slots`` (nodes per (kind, slot) they hang from), ``sorted_legs`` (the ``legs``
    summaries sorted, largest first: the same whichever slot each leg is on), ``shape``
    (:data:`SHAPE_FEATURES`, over the legs present) and ``leg_count`` (the number of legs,
    one-hot). Values are physical (metres, gear, cost codes); the models standardise them.

    Args:
        space: the design space whose designs are featurised.
        depth_buckets: option counts are kept per depth 1 .. depth_buckets (the last bucket holds
            every deeper node).
    """

    def __init__(self, space: DesignSpace, depth_buckets: int = 3):
        if depth_buckets < 1:
            raise ValueError(f"depth_buckets must be >= 1, got {depth_buckets!r}")
        self.space, self.depth_buckets = space, depth_buckets
        self.root_slots = len(space.slots(space.root_kind))
        self.choices = [a for a, n in zip(ATTRIBUTES, space.num_options) if n > 1]
        self.slot_index = {}
        for kind, slots in space.kinds:
            for s in range(len(slots)):
                self.slot_index[(kind, s)] = len(self.slot_index)
        sizes = {"global": 8, "legs": self.root_slots * len(LEG_FEATURES), "balance": 3,
                 "options": depth_buckets * sum(len(space.values(a)) for a in self.choices),
                 "slots": len(self.slot_index), "sorted_legs": self.root_slots * len(LEG_FEATURES),
                 "shape": len(SHAPE_FEATURES), "leg_count": self.root_slots + 1}
        self.groups: dict[str, slice] = {}
        start = 0
        for name, n in sizes.items():
            self.groups[name] = slice(start, start + n)
            start += n
        self.dim = start
        self._option_offset = {}
        off = 0
        for a in self.choices:
            self._option_offset[a] = off
            off += len(space.values(a))
        self._options_per_depth = off

    def __call__(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        """``[len(designs), dim]`` features (float64)."""
        return torch.tensor([self.one(d) for d in designs], dtype=torch.float64).reshape(len(designs), self.dim)

    def one(self, design: RobotDesign) -> list[float]:
        if design.space != self.space:
            raise ValueError(f"design {design.key!r} belongs to another design space than the featuriser's")
        links = [p for p in design.paths if p]
        value = {p: {a: design.value(p, a) for a in ATTRIBUTES} for p in links}
        reach: dict[tuple, float] = {(): 0.0}
        for p in links:                          # parents come before their children
            reach[p] = reach[p[:-1]] + value[p]["length"]
        leaves = design.leaves()
        legs = []
        for s in range(self.root_slots):
            members = [p for p in links if p[0] == s]
            n = len(members)
            legs.append([n, max((reach[p] for p in members), default=0.0),
                         sum(value[p]["length"] for p in members),
                         sum(value[p]["size"] for p in members) / n if n else 0.0,
                         sum(value[p]["gear"] for p in members) / n if n else 0.0,
                         sum(value[p]["cost"] for p in members)])
        n = len(links)
        total = [n, sum(v["cost"] for v in value.values()), sum(v["length"] for v in value.values()),
                 sum(v["size"] for v in value.values()) / n if n else 0.0,
                 sum(v["gear"] for v in value.values()) / n if n else 0.0,
                 len(leaves), max((len(p) for p in links), default=0), sum(1 for leg in legs if leg[0])]
        balance = [_std([leg[i] for leg in legs]) for i in range(3)]
        options = [0.0] * (self.depth_buckets * self._options_per_depth)
        slots = [0.0] * len(self.slot_index)
        for p in links:
            base = (min(len(p), self.depth_buckets) - 1) * self._options_per_depth
            opts = design.node(p).options
            for a in self.choices:
                options[base + self._option_offset[a] + opts[ATTRIBUTES.index(a)]] += 1.0
            slots[self.slot_index[(design.node(p[:-1]).kind, p[-1])]] += 1.0
        present = [leg for leg in legs if leg[0]]
        reaches = [leg[1] for leg in present] or [0.0]
        counts = [leg[0] for leg in present] or [0]
        shape = [sum(reaches), max(reaches), min(reaches), max(reaches) - min(reaches), max(counts), min(counts),
                 len(leaves) / len(present) if present else 0.0]
        ordered = sorted(legs, reverse=True)        # the same whichever torso slot each leg hangs from
        return [*total, *(x for leg in legs for x in leg), *balance, *options, *slots,
                *(x for leg in ordered for x in leg), *shape,
                *(float(len(present) == k) for k in range(self.root_slots + 1))]


def _std(xs: list[float]) -> float:
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))
