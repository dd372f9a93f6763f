"""Small helpers shared by the generator tests."""

import torch

from robonet.envs.design import DesignSpace, Slot


def small_space():
    """A torso with two slots, links with one: 2 lengths, every other option single."""
    return DesignSpace(max_nodes=3, kinds={"torso": (Slot(), Slot(yaw=180)), "link": (Slot(axis=(0, 1, 0)),)},
                       options={"length": (0.2, 0.4), "size": (0.05,), "gear": (30.0,), "cost": (1.0,)})


def toy_space(max_nodes=8):
    """The toy experiment's space: a fixed neck, 5 lengths x 5 sizes."""
    return DesignSpace(max_nodes=max_nodes, initial=(((0,), (4, 2, 0, 0)),),
                       options={"length": (0.2, 0.3, 0.4, 0.5, 0.6), "size": (0.04, 0.06, 0.08, 0.1, 0.12),
                                "gear": (30.0,), "cost": (1.0,)})


def scripted(actions):
    """A policy that plays per-row action lists (Stop once a row's list is used up)."""
    step = {"t": 0}

    def policy(td):
        t = step["t"]
        td.set("action", torch.tensor([a[t] if t < len(a) else 0 for a in actions]))
        step["t"] += 1
        return td

    return policy
