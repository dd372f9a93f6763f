"""The toy reward of the paper's Section V: 10 × the length of the robot's longest chain.

A chain runs from the torso to a leaf; its length is the sum of the ``length`` values of its
links (the torso adds nothing). :func:`max_chain_length` computes the largest length the design
space allows from its initial design, so the toy's target is derived, never typed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache

import torch

from robonet.envs.design import DesignSpace, RobotDesign


def chain_lengths(design: RobotDesign) -> dict[tuple[int, ...], float]:
    """Summed link length from the torso to every node."""
    reach: dict[tuple[int, ...], float] = {}
    for p in design.paths:                     # parents come before children
        reach[p] = reach[p[:-1]] + design.value(p, "length") if p else 0.0
    return reach


def chain_length(design: RobotDesign) -> float:
    """Length of the longest torso-to-leaf chain."""
    return max(chain_lengths(design).values())


def chain_reward(design: RobotDesign, scale: float = 10.0) -> float:
    return scale * chain_length(design)


def chain_log_reward(designs: Sequence[RobotDesign], scale: float = 10.0, beta: float = 1.0) -> torch.Tensor:
    """``beta · log(scale · chain length)`` per design (a design of the torso alone gets ``-inf``)."""
    if scale <= 0:
        raise ValueError(f"chain reward scale must be > 0, got {scale}")
    r = torch.tensor([chain_reward(d, scale) for d in designs], dtype=torch.float32)
    return beta * r.log()


def max_chain_length(space: DesignSpace) -> float:
    """The longest chain any design of ``space`` can have (from its initial design, within max_nodes)."""
    start = space.initial_design()
    budget = space.max_nodes - start.num_nodes
    longest = max(space.values("length"))

    @cache
    def extend(kind: str, budget: int) -> float:
        # Longest chain that can hang below a fresh node of this kind with `budget` links left.
        if budget == 0:
            return 0.0
        best = 0.0
        for slot in space.slots(kind):
            best = max(best, longest + extend(slot.child_kind, budget - 1))
        return best

    reach = chain_lengths(start)
    best = max(reach.values())
    for p, r in reach.items():
        kind = start.node(p).kind
        for s in start.free_slots(p):
            if budget > 0:
                best = max(best, r + longest + extend(space.slots(kind)[s].child_kind, budget - 1))
    return best


def is_max_length(design: RobotDesign, max_length: float) -> bool:
    """Whether the design's longest chain is ``max_length`` (up to float rounding): an optimal toy design."""
    return math.isclose(chain_length(design), max_length, rel_tol=1e-9, abs_tol=1e-9)
