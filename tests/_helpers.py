"""Small helpers shared by the generator tests."""

import torch


def scripted(actions):
    """A policy that plays per-row action lists (Stop once a row's list is used up)."""
    step = {"t": 0}

    def policy(td):
        t = step["t"]
        td.set("action", torch.tensor([a[t] if t < len(a) else 0 for a in actions]))
        step["t"] += 1
        return td

    return policy
