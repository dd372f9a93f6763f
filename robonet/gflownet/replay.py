"""Replay of the best designs seen so far: the trainer learns from each high-reward find again.

A GFlowNet objective is off-policy: any trajectory, however it was sampled, is a valid training
example. On a sparse reward the sampler may hit a mode once in a thousand draws; learnt from once,
the gradient of one trajectory barely moves a network that generalises, and the mode is lost
again. :class:`BestDesignReplay` keeps one trajectory of each of the ``capacity`` highest-reward
distinct designs seen, and the trainer adds ``size`` of them, drawn uniformly, to every batch.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase


def pad_trajectories(trajectories: TensorDictBase, steps: int) -> TensorDictBase:
    """``[B, T]`` trajectories as ``[B, steps]``, by repeating the last frame (a finished copy the losses ignore)."""
    T = trajectories.shape[1]
    if T >= steps:
        return trajectories
    last = trajectories[:, -1:].expand(trajectories.shape[0], steps - T)
    return torch.cat([trajectories, last.clone()], 1)


class BestDesignReplay:
    """The ``capacity`` highest-reward distinct designs seen, each with one trajectory to it.

    Args:
        capacity: how many designs are kept.
        size: how many are drawn (uniformly, with replacement) to join each batch.
        steps: every trajectory is padded to this length (the env's ``max_steps``).
        keys: the entries of a trajectory to keep (what the loss reads).
    """

    def __init__(self, capacity: int, size: int, steps: int, keys: list):
        if capacity < 1 or size < 1:
            raise ValueError(f"replay needs capacity >= 1 and size >= 1, got {capacity} and {size}")
        self.capacity, self.size, self.steps, self.keys = capacity, size, steps, keys
        self.data: TensorDictBase | None = None
        self.log_reward = torch.zeros(0)
        self.ids: list[bytes] = []

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def design_ids(trajectories: TensorDictBase) -> list[bytes]:
        """An identity per trajectory's terminal design: its canonical node rows (equal trees, equal bytes)."""
        final = trajectories[:, -1].get("next")
        rows = torch.cat([final.get("path_code"), final.get("node_options").flatten(1), final.get("node_kind")], 1)
        return [r.numpy().tobytes() for r in rows]

    def add(self, trajectories: TensorDictBase, log_reward: torch.Tensor) -> None:
        """Merge a batch (its terminal ``log_reward [B]``) in: the best distinct designs stay."""
        batch = pad_trajectories(trajectories.select(*self.keys), self.steps)
        ids = self.design_ids(trajectories)
        data = batch if self.data is None else torch.cat([self.data, batch], 0)
        scores = torch.cat([self.log_reward, log_reward.detach().float()])
        all_ids = self.ids + ids
        keep, seen = [], set()
        for i in scores.argsort(descending=True, stable=True).tolist():
            if all_ids[i] not in seen:
                seen.add(all_ids[i])
                keep.append(i)
                if len(keep) == self.capacity:
                    break
        index = torch.tensor(keep)
        self.data, self.log_reward, self.ids = data[index], scores[index], [all_ids[i] for i in keep]

    def sample(self, generator: torch.Generator) -> TensorDictBase | None:
        """``size`` stored trajectories (``None`` while empty)."""
        if self.data is None:
            return None
        return self.data[torch.randint(len(self), (self.size,), generator=generator)]

    def state_dict(self) -> dict[str, Any]:
        return {"data": self.data, "log_reward": self.log_reward, "ids": list(self.ids)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.data, self.log_reward, self.ids = state["data"], state["log_reward"], list(state["ids"])
