"""The generator's environment: a batched TorchRL env whose actions grow a robot design tree.

A state is a :class:`~robonet.envs.design.RobotDesign` held as padded tensors whose rows are the
nodes in **canonical order** (sorted slot paths, encoded as integer ``path_code``). Two action
orders that build the same tree therefore give identical tensors, which is what makes the uniform
backward policy over removable leaves (``log_pb``) exact for Trajectory Balance.

Actions are integers: ``0`` is Stop, ``1 + (row * S + slot) * C + combo`` attaches a link at
``slot`` of the node in ``row`` with the option combination ``combo`` (mixed radix over
:data:`~robonet.envs.design.ATTRIBUTES`, first attribute most significant). Every option
combination is legal at a free site, so the mask is kept per *site*: ``site_mask[..., 0]`` is
Stop, ``site_mask[..., 1 + row * S + slot]`` an attach site. Nothing is simulated here: the env's
reward is a zero placeholder; the trainer writes the terminal log-reward after evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from robonet.envs.design import ATTRIBUTES, DesignSpace, Node, RobotDesign

_PAD = torch.iinfo(torch.int64).max
_NODE_KEYS = ("node_kind", "node_options", "parent", "parent_slot", "path_code", "depth", "reach", "node_mask",
              "fixed", "slot_free")


class DesignEnv(EnvBase):
    """Grow robot designs of a :class:`DesignSpace`, ``batch_size`` trees at a time.

    Observations (``B`` = batch, ``N`` = ``max_nodes``, ``S`` = most slots of a kind):
    ``node_feat [B,N,F]`` (the policy's input features), ``node_kind``, ``node_options [B,N,A]``,
    ``parent`` (row of the parent, -1 for the torso and padding), ``parent_slot``, ``path_code``,
    ``depth``, ``reach`` (summed link length from the torso), ``node_mask``, ``fixed`` (initial
    nodes), ``slot_free [B,N,S]``, ``site_mask [B,1+N*S]``, ``num_nodes``, ``num_removable`` and
    ``log_pb`` (log P_B of the transition that led here: -log removable leaves, 0 after Stop).

    The env is stateless (everything is in the tensordict), so :meth:`encode` can turn any list of
    designs into states, and :meth:`designs` turns states back into :class:`RobotDesign`.

    Args:
        space: the design space whose trees are grown.
        batch_size: trees grown at a time (an int or a one-element shape).
        device: must be the CPU: the tensors are tiny.
        seed: seeds the env's own generator of random legal actions (:meth:`rand_action`); ``None``
            draws fresh entropy.

    The specs are batched, so the env is batch-locked the TorchRL way; :meth:`grow` rolls out any
    number of designs per call (on :meth:`resized` siblings), and :meth:`attach_action` builds an
    action from a node's path.
    """

    batch_locked = True

    def __init__(self, space: DesignSpace, batch_size: int | Sequence[int] = (1,), device: str = "cpu",
                 seed: int | None = None):
        if not isinstance(space, DesignSpace):
            raise TypeError(f"space must be a DesignSpace, got {type(space).__name__}")
        if torch.device(device).type != "cpu":
            raise ValueError(f"DesignEnv runs on the CPU (its tensors are tiny), got device={device!r}")
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size must be one positive int, got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.space = space
        self.kinds = space.kind_names
        N, S = space.max_nodes, space.max_slots
        self.N, self.S, self.A, self.C = N, S, len(ATTRIBUTES), space.num_combinations
        self.radix = torch.tensor(space.num_options, dtype=torch.int64)
        # combo = sum_a o_a * stride_a (first attribute most significant)
        self.stride = torch.tensor([math.prod(space.num_options[a + 1:]) for a in range(self.A)], dtype=torch.int64)
        self.depth_max = max(N - 1, 1)
        if (S + 1) ** self.depth_max >= 2**62:
            raise ValueError(f"max_nodes={N} with {S} slots per node overflows the int64 path codes; lower max_nodes")
        self.code_pow = torch.tensor([(S + 1) ** (self.depth_max - 1 - i) for i in range(self.depth_max)])
        nk = len(self.kinds)
        self.child_kind = torch.full((nk, S), -1, dtype=torch.int64)   # kind of the child a slot holds
        for k, name in enumerate(self.kinds):
            for s, slot in enumerate(space.slots(name)):
                self.child_kind[k, s] = self.kinds.index(slot.child_kind)
        self.slot_exists = self.child_kind >= 0
        kmax = max(space.num_options)
        self.norm_values = torch.zeros(self.A, kmax)   # option values scaled to [0, 1] per attribute
        for a, attr in enumerate(ATTRIBUTES):
            v = torch.tensor(space.values(attr))
            self.norm_values[a, : len(v)] = (v - v.min()) / (v.max() - v.min()) if len(v) > 1 else 0.5
        self.lengths = torch.tensor(space.values("length"), dtype=torch.float32)
        self.reach_scale = float(self.lengths.max()) * self.depth_max
        self.num_features = nk + self.A + S + 5
        self.num_actions = 1 + N * S * self.C
        self.max_steps = N - space.initial_design().num_nodes + 1    # attaches up to the limit, then Stop
        self._make_specs()
        self._initial = self.encode([space.initial_design()])
        self._siblings: dict[int, DesignEnv] = {}
        self._set_seed(seed)

    # -- specs --------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        B, N, S, A = *self.batch_size, self.N, self.S, self.A
        i64 = torch.int64

        def ints(low, high, *shape):
            return Bounded(low=low, high=high, shape=(B, *shape), dtype=i64)

        self.observation_spec = Composite(
            node_feat=Unbounded((B, N, self.num_features), dtype=torch.float32),
            node_kind=ints(0, len(self.kinds) - 1, N),
            node_options=ints(0, max(self.space.num_options) - 1, N, A),
            parent=ints(-1, N - 1, N),
            parent_slot=ints(-1, S - 1, N),
            path_code=Unbounded((B, N), dtype=i64),
            depth=ints(0, self.depth_max, N),
            reach=Unbounded((B, N), dtype=torch.float32),
            node_mask=Binary(shape=(B, N), dtype=torch.bool),
            fixed=Binary(shape=(B, N), dtype=torch.bool),
            slot_free=Binary(shape=(B, N, S), dtype=torch.bool),
            site_mask=Binary(shape=(B, 1 + N * S), dtype=torch.bool),
            num_nodes=ints(1, N, 1),
            num_removable=ints(0, N, 1),
            log_pb=Unbounded((B, 1), dtype=torch.float32),
            shape=self.batch_size,
        )
        self.action_spec = Categorical(self.num_actions, shape=self.batch_size, dtype=i64)
        self.reward_spec = Unbounded((B, 1), dtype=torch.float32)

    # -- encoding -----------------------------------------------------------------------------
    def encode(self, designs: Sequence[RobotDesign]) -> TensorDict:
        """States of ``designs`` (any number, not tied to ``batch_size``), in canonical row order."""
        n, N, S = len(designs), self.N, self.S
        raw = {
            "node_kind": torch.zeros(n, N, dtype=torch.int64),
            "node_options": torch.zeros(n, N, self.A, dtype=torch.int64),
            "parent": torch.full((n, N), -1, dtype=torch.int64),
            "parent_slot": torch.full((n, N), -1, dtype=torch.int64),
            "path_code": torch.full((n, N), _PAD, dtype=torch.int64),
            "depth": torch.zeros(n, N, dtype=torch.int64),
            "reach": torch.zeros(n, N),
            "node_mask": torch.zeros(n, N, dtype=torch.bool),
            "fixed": torch.zeros(n, N, dtype=torch.bool),
            "slot_free": torch.zeros(n, N, S, dtype=torch.bool),
        }
        fixed_paths = {p for p, _ in self.space.initial} | {()}
        lengths = self.space.values("length")
        for b, d in enumerate(designs):
            if d.space != self.space:
                raise ValueError(f"design {d.key!r} belongs to another design space than this env's")
            paths = d.paths
            row = {p: i for i, p in enumerate(paths)}
            reach: dict[tuple[int, ...], torch.Tensor] = {}
            for i, p in enumerate(paths):
                node = d.node(p)
                k = self.kinds.index(node.kind)
                raw["node_kind"][b, i] = k
                raw["node_mask"][b, i] = True
                raw["fixed"][b, i] = p in fixed_paths
                raw["depth"][b, i] = len(p)
                raw["path_code"][b, i] = sum((s + 1) * int(self.code_pow[j]) for j, s in enumerate(p))
                raw["slot_free"][b, i] = self.slot_exists[k]
                # Accumulate in float32 in the same order as _step, so both give identical tensors.
                reach[p] = torch.zeros(()) if not p else reach[p[:-1]] + torch.tensor(lengths[node.options[0]])
                raw["reach"][b, i] = reach[p]
                if p:
                    raw["node_options"][b, i] = torch.tensor(node.options)
                    raw["parent"][b, i] = row[p[:-1]]
                    raw["parent_slot"][b, i] = p[-1]
                    raw["slot_free"][b, row[p[:-1]], p[-1]] = False
        return self._finish(raw, torch.zeros(n, 1))

    def designs(self, state: TensorDictBase) -> list[RobotDesign]:
        """The :class:`RobotDesign` of every state in ``state`` (flattened over its batch dims)."""
        kind = state.get("node_kind").reshape(-1, self.N).tolist()
        opts = state.get("node_options").reshape(-1, self.N, self.A).tolist()
        mask = state.get("node_mask").reshape(-1, self.N).tolist()
        code = state.get("path_code").reshape(-1, self.N, 1)
        digits = ((code.clamp(max=_PAD // 2) // self.code_pow) % (self.S + 1)).tolist()
        out = []
        for b in range(len(kind)):
            nodes = {}
            for i in range(self.N):
                if not mask[b][i]:
                    continue
                path = tuple(x - 1 for x in digits[b][i] if x)
                nodes[path] = Node(self.kinds[kind[b][i]], tuple(opts[b][i]) if path else ())
            out.append(RobotDesign(self.space, nodes))
        return out

    def terminal_designs(self, rollout: TensorDictBase) -> list[RobotDesign]:
        """The designs a finished ``[B, T]`` rollout ends in (its last frame's next state)."""
        return self.designs(rollout[..., -1].get("next"))

    def _finish(self, raw: dict[str, torch.Tensor], log_pb: torch.Tensor) -> TensorDict:
        """Derived entries (features, masks, counts) of raw per-node tensors: shared by step and encode."""
        n = raw["node_mask"].shape[0]
        mask, parent = raw["node_mask"], raw["parent"]
        has_child = torch.zeros(n, self.N + 1, dtype=torch.int64).scatter_(1, parent + 1, 1)[:, 1:].bool()
        removable = mask & ~has_child & ~raw["fixed"]
        num_nodes = mask.sum(1, keepdim=True)
        free = raw["slot_free"]
        site_mask = torch.cat([torch.ones(n, 1, dtype=torch.bool), (free & (num_nodes < self.N)[:, :, None]).flatten(1)], 1)
        values = self.norm_values[torch.arange(self.A), raw["node_options"]]          # [n, N, A]
        kind_1h = torch.nn.functional.one_hot(raw["node_kind"], len(self.kinds)).float()
        slot_1h = torch.nn.functional.one_hot(raw["parent_slot"] + 1, self.S + 1)[..., 1:].float()
        feat = torch.cat([
            kind_1h, values, slot_1h,
            (raw["depth"].float() / self.depth_max)[..., None],
            (raw["reach"] / self.reach_scale)[..., None],
            (free.sum(-1).float() / self.S)[..., None],
            (~has_child).float()[..., None],
            raw["fixed"].float()[..., None],
        ], -1) * mask[..., None]
        return TensorDict(
            {**raw, "node_feat": feat, "site_mask": site_mask, "num_nodes": num_nodes,
             "num_removable": removable.sum(1, keepdim=True), "log_pb": log_pb},
            batch_size=[n],
        )

    # -- EnvBase ------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return self._initial.expand(*self.batch_size).clone()

    def encode_action(self, row: int, slot: int, options: Sequence[int]) -> int:
        """The flat action attaching a link with option indices ``options`` at ``slot`` of the node in ``row``."""
        if len(options) != self.A:
            raise ValueError(f"need one option index per attribute {ATTRIBUTES}, got {list(options)}")
        if not (0 <= row < self.N and 0 <= slot < self.S):
            raise ValueError(f"row {row} / slot {slot} out of range; allowed rows 0..{self.N - 1}, slots 0..{self.S - 1}")
        for a, o, n in zip(ATTRIBUTES, options, self.space.num_options):
            if not 0 <= o < n:
                raise ValueError(f"unknown {a} option index {o}; allowed: 0..{n - 1}")
        return 1 + (row * self.S + slot) * self.C + int(sum(int(o) * int(st) for o, st in zip(options, self.stride)))

    def row(self, design: RobotDesign, path: Sequence[int]) -> int:
        """The row of the node at ``path`` in ``design``'s state: its rank in canonical (sorted path) order."""
        path = tuple(path)
        design.node(path)                       # a missing path is one line naming the nodes there are
        return design.paths.index(path)

    def attach_action(self, design: RobotDesign, parent: Sequence[int], slot: int, options: Sequence[int]) -> int:
        """The flat action that, in ``design``'s state, attaches a link with option indices ``options``
        at ``slot`` of the node at path ``parent`` (what a user building actions by hand wants)."""
        return self.encode_action(self.row(design, parent), slot, options)

    def _decode(self, action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        idx = (action - 1).clamp(min=0)
        site, combo = idx // self.C, idx % self.C
        opts = (combo[:, None] // self.stride) % self.radix
        return site // self.S, site % self.S, opts

    def _step(self, td: TensorDictBase) -> TensorDictBase:
        action = td.get("action").reshape(-1)
        B, N = action.shape[0], self.N
        active = td.get("_step", None)
        active = torch.ones(B, dtype=torch.bool) if active is None else active.reshape(-1)
        site_mask = td.get("site_mask")
        bad = (action < 0) | (action >= self.num_actions)
        if not bad.any():
            bad = ~site_mask.gather(1, ((action - 1).clamp(min=0) // self.C + 1)[:, None])[:, 0] & (action > 0)
        bad &= active
        if bad.any():
            b = int(bad.nonzero()[0])
            raise ValueError(f"illegal design action {int(action[b])} in row {b}: its site is occupied, missing or "
                             f"past max_nodes={N}; legal sites: {site_mask[b].nonzero().flatten().tolist()}")
        attach = (action > 0) & active
        row, slot, opts = self._decode(action)
        raw = {k: td.get(k) for k in _NODE_KEYS}
        n = td.get("num_nodes")[:, 0]                                   # the new node's row, before reordering
        ar = torch.arange(N)

        def at(x, r):                                                   # x[b, r[b]]
            return x.gather(1, r.view(B, *([1] * (x.dim() - 1))).expand(B, 1, *x.shape[2:])).squeeze(1)

        p_code, p_depth, p_kind, p_reach = (at(raw[k], row) for k in ("path_code", "depth", "node_kind", "reach"))
        c_code = p_code + (slot + 1) * self.code_pow[p_depth.clamp(max=self.depth_max - 1)]
        c_kind = self.child_kind[p_kind, slot].clamp(min=0)
        new = {
            "node_kind": c_kind, "node_options": opts, "parent": row, "parent_slot": slot, "path_code": c_code,
            "depth": p_depth + 1, "reach": p_reach + self.lengths[opts[:, 0]],
            "node_mask": torch.ones(B, dtype=torch.bool), "fixed": torch.zeros(B, dtype=torch.bool),
            "slot_free": self.slot_exists[c_kind],
        }
        # The parent's slot gets occupied.
        occupied = (ar[None, :, None] == row[:, None, None]) & (torch.arange(self.S) == slot[:, None])[:, None, :]
        raw["slot_free"] = raw["slot_free"] & ~(occupied & attach[:, None, None])
        # Insert the new node at its canonical position pos: rows >= pos shift down by one.
        pos = (raw["path_code"] < c_code[:, None]).sum(1)
        shift = attach[:, None] & (ar >= pos[:, None]) & (ar <= n[:, None])
        src = (ar - shift.long()).clamp(min=0)
        put = attach[:, None] & (ar == pos[:, None])
        raw["parent"] = raw["parent"] + (attach[:, None] & (raw["parent"] >= pos[:, None])).long()
        new["parent"] = row + (row >= pos).long()
        out = {}
        for k, x in raw.items():
            moved = x.gather(1, src.view(B, N, *([1] * (x.dim() - 2))).expand_as(x))
            out[k] = torch.where(put.view(B, N, *([1] * (x.dim() - 2))), new[k][:, None], moved)
        nxt = self._finish(out, torch.zeros(B, 1))
        nxt.set("log_pb", torch.where(attach, -nxt.get("num_removable")[:, 0].float().log(), 0.0)[:, None])
        done = (~attach)[:, None]
        nxt.update({"reward": torch.zeros(B, 1), "done": done, "terminated": done.clone()})
        return nxt

    # -- any batch size --------------------------------------------------------------------------
    def resized(self, batch_size: int) -> DesignEnv:
        """This env at another batch size: the same space, cached, its random actions seeded from this env's.

        A TorchRL env with batched specs is batch-locked, so a call with another number of designs
        runs on a sibling made once per size (cheap: the space's tables and specs, no simulation).
        """
        if batch_size == self.batch_size[0]:
            return self
        if batch_size not in self._siblings:
            seed = int(torch.randint(2**62, (1,), generator=self.rng))
            self._siblings[batch_size] = DesignEnv(self.space, batch_size=batch_size, seed=seed)
        return self._siblings[batch_size]

    def grow(self, policy, batch_size: int | None = None) -> TensorDictBase:
        """Whole trajectories ``[B, T]`` of ``policy`` from the initial design, for ``B = batch_size``
        designs (any number; default: this env's batch size); ``None`` as the policy is uniform random."""
        env = self.resized(batch_size or self.batch_size[0])
        return env.rollout(env.max_steps, policy, break_when_any_done=False, break_when_all_done=True)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator()          # private: never reseeds the global RNG
        if seed is None:
            self.rng.seed()
        else:
            self.rng.manual_seed(seed)

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """A uniform sample over the *legal* actions (the spec alone does not know the mask)."""
        if tensordict is None:
            raise ValueError("DesignEnv.rand_action needs the current state tensordict (it holds the mask)")
        mask = tensordict.get("site_mask")
        weight = mask.float() * torch.cat([torch.ones(1), torch.full((self.N * self.S,), float(self.C))])
        site = torch.multinomial(weight, 1, generator=self.rng)[:, 0]
        combo = torch.randint(self.C, site.shape, generator=self.rng)
        tensordict.set("action", torch.where(site > 0, 1 + (site - 1) * self.C + combo, 0))
        return tensordict
