"""Ready-made design spaces and designs: Gymnasium's Ant-v5 as a design, random designs and edits.

The Ant-v5 design is the hand-made baseline every co-design run is compared against; random
designs are a quick source of varied robots for tests, benchmarks and smoke checks; a random edit
is a design's neighbour, for searches that look near the designs they know to be good.
"""

from __future__ import annotations

import math

import torch

from robonet.envs.design import DesignSpace, Node, RobotDesign
from robonet.envs.slots import Slot

__all__ = ["ant_v5_design", "ant_v5_space", "random_design", "random_edit"]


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


def random_edit(design: RobotDesign, generator: torch.Generator) -> RobotDesign:
    """``design`` after one edit drawn with ``generator``: one link given new options (all four
    drawn anew), one removable leaf removed, or a link with drawn options attached at a free slot,
    each a third of the time; an edit that cannot be made (no link to change or remove, no free
    slot, ``max_nodes`` reached) leaves the design as it is. The space's initial links stay."""
    def pick(n: int) -> int:
        return int(torch.randint(n, (1,), generator=generator))

    space = design.space
    move = pick(3)
    options = tuple(pick(n) for n in space.num_options)
    fixed = {p for p, _ in space.initial}
    links = [p for p in design.paths if p and p not in fixed]
    if move == 0 and links:
        path = links[pick(len(links))]
        nodes = dict(design.nodes)
        nodes[path] = Node(nodes[path].kind, options)
        return RobotDesign(space, nodes)
    if move == 1 and design.removable_leaves():
        leaves = design.removable_leaves()
        return design.remove(leaves[pick(len(leaves))])
    free = [(p, s) for p in design.paths for s in design.free_slots(p)]
    if move == 2 and free and design.num_nodes < space.max_nodes:
        parent, slot = free[pick(len(free))]
        return design.attach_indices(parent, slot, options)
    return design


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
