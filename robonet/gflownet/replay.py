"""Replay of the best designs seen so far: the trainer learns from each high-reward find again.

A GFlowNet objective is off-policy: any trajectory, however it was sampled, is a valid training
example. On a sparse reward the sampler may hit a mode once in a thousand draws; learnt from once,
the gradient of one trajectory barely moves a network that generalises, and the mode is lost
again. :class:`BestDesignReplay` keeps one trajectory of each of the ``capacity`` highest-reward
distinct designs seen, and the trainer adds ``size`` of them, drawn uniformly, to every batch.
:class:`FullReplay` keeps every design evaluated instead, and draws half of each batch from its top 10 %.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase

from robonet.envs.design import Node, RobotDesign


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


class FullReplay:
    """Every evaluated design with its log R; each batch draws half from the top 10 % and half from the rest.

    :class:`BestDesignReplay` forgets all but the best few designs; with a few hundred reward
    calls in a whole run, every evaluation is worth learning from again, the poor ones too (they
    tell the generator where not to go). This replay keeps each distinct design once, with the
    mean of the log-rewards it was given, and draws ``size`` of them per batch: a ``top_share``
    from the best ``top_fraction`` by log R and the rest from the others (uniformly within each
    part, with replacement), as in Shen et al. (ICML 2023).

    Its trajectories are drawn afresh at every draw from the backward policy P_B: the env's P_B
    is the uniform choice among a design's removable leaves (``log_pb`` in
    :class:`~robonet.envs.design_env.DesignEnv`, not learnt), so removing leaves uniformly at
    random from the terminal design back to the initial one samples P_B exactly, and the forward
    replay of that path through the env gives a trajectory the losses read like a sampled one
    (same tensors, ``log_pb`` included). Each design is thus learnt along many orders of
    construction rather than the one it was first sampled by, and only designs are stored.

    Args:
        env: the trainer's :class:`DesignEnv` (trajectories are rebuilt in it).
        size: designs drawn per batch.
        keys: the entries of a trajectory to keep (what the loss reads).
        top_fraction: the share of the stored designs, by log R, that counts as the top.
        top_share: the share of each draw taken from the top.
    """

    def __init__(self, env, size: int, keys: list, *, top_fraction: float = 0.1, top_share: float = 0.5):
        if size < 1:
            raise ValueError(f"replay needs size >= 1, got {size}")
        if not 0 < top_fraction <= 1 or not 0 <= top_share <= 1:
            raise ValueError(f"top_fraction must lie in (0, 1] and top_share in [0, 1], got {top_fraction} "
                             f"and {top_share}")
        self.env, self.size, self.keys = env, size, keys
        self.steps = env.max_steps
        self.top_fraction, self.top_share = top_fraction, top_share
        self.designs: dict[str, RobotDesign] = {}        # key -> RobotDesign, in order of first evaluation
        self.total: dict[str, float] = {}
        self.count: dict[str, int] = {}

    def __len__(self) -> int:
        return len(self.designs)

    def log_reward(self, key: str) -> float:
        return self.total[key] / self.count[key]

    def add(self, trajectories: TensorDictBase, log_reward: torch.Tensor) -> None:
        """Merge a batch in by its terminal designs (the trainer's call after each step)."""
        self.add_designs(self.env.terminal_designs(trajectories), log_reward)

    def add_designs(self, designs, log_reward) -> None:
        """Merge ``designs`` with their ``log_reward``; a design seen before keeps the mean of its log-rewards."""
        values = torch.as_tensor(log_reward, dtype=torch.float32).reshape(-1).tolist()
        if len(values) != len(designs):
            raise ValueError(f"add_designs got {len(designs)} designs and {len(values)} log-rewards")
        for d, v in zip(designs, values):
            if d.key not in self.designs:
                self.designs[d.key], self.total[d.key], self.count[d.key] = d, 0.0, 0
            self.total[d.key] += v
            self.count[d.key] += 1

    def split(self) -> tuple[list[str], list[str]]:
        """The keys of the top ``top_fraction`` (at least one) and of the rest, best first (ties: first seen)."""
        ranked = sorted(self.designs, key=lambda k: -self.log_reward(k))
        top = max(1, math.ceil(self.top_fraction * len(ranked)))
        return ranked[:top], ranked[top:]

    def draw(self, generator: torch.Generator) -> list[str]:
        """The keys of one draw: ``round(top_share · size)`` from the top, the rest from the others
        (from the top too while there are no others)."""
        top, rest = self.split()
        n_top = round(self.top_share * self.size) if rest else self.size
        picks = [top[i] for i in torch.randint(len(top), (n_top,), generator=generator).tolist()]
        if self.size > n_top:
            picks += [rest[i] for i in torch.randint(len(rest), (self.size - n_top,), generator=generator).tolist()]
        return picks

    def backward_actions(self, design, generator: torch.Generator) -> list[int]:
        """A construction order of ``design`` drawn from the uniform P_B, as the env's forward actions."""
        removed = []
        while design.removable_leaves():
            leaves = design.removable_leaves()
            leaf = leaves[int(torch.randint(len(leaves), (1,), generator=generator))]
            removed.append((leaf, design.node(leaf).options))
            design = design.remove(leaf)
        actions = []
        for leaf, options in reversed(removed):
            actions.append(self.env.attach_action(design, leaf[:-1], leaf[-1], options))
            design = design.attach_indices(leaf[:-1], leaf[-1], options)
        return actions

    def sample(self, generator: torch.Generator) -> TensorDictBase | None:
        """``size`` trajectories ``[size, steps]`` of drawn designs, each along a fresh P_B path, with
        their log R at the terminal step (``None`` while empty)."""
        if not self.designs:
            return None
        keys = self.draw(generator)
        td = self.trajectories([self.designs[k] for k in keys], generator)
        done = td.get(("next", "done")).reshape(td.shape)
        first = ((done.long().cumsum(-1) - done.long()) == 0) & done
        log_r = torch.tensor([self.log_reward(k) for k in keys], dtype=torch.float32)
        td.set(("next", "reward"), torch.where(first, log_r[:, None], 0.0)[..., None])
        return pad_trajectories(td.select(*self.keys), self.steps)

    def trajectories(self, designs, generator: torch.Generator) -> TensorDictBase:
        """Whole env rollouts ``[B, T]`` that build ``designs``, each along a construction order drawn from P_B."""
        actions = torch.zeros(len(designs), self.steps, dtype=torch.int64)    # Stop (0) after the last attach
        for b, d in enumerate(designs):
            seq = self.backward_actions(d, generator)
            actions[b, : len(seq)] = torch.tensor(seq, dtype=torch.int64)
        env = self.env.resized(len(designs))
        step = iter(range(self.steps))

        def scripted(td: TensorDictBase) -> TensorDictBase:
            return td.set("action", actions[:, next(step)])

        with torch.no_grad():
            return env.rollout(self.steps, scripted, break_when_any_done=False, break_when_all_done=True)

    def state_dict(self) -> dict[str, Any]:
        return {"designs": [[[list(p), n.kind, list(n.options)] for p, n in d.nodes.items()]
                            for d in self.designs.values()],
                "total": [self.total[k] for k in self.designs], "count": [self.count[k] for k in self.designs]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.designs, self.total, self.count = {}, {}, {}
        for nodes, total, count in zip(state["designs"], state["total"], state["count"]):
            d = RobotDesign(self.env.space, {tuple(p): Node(kind, tuple(o)) for p, kind, o in nodes})
            self.designs[d.key], self.total[d.key], self.count[d.key] = d, total, count
