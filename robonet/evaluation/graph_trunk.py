"""Message passing over a batch of design trees: the trunk of the shared graph actor-critic.

**Why message passing over the tree, and not a transformer.** The tree is known exactly, small
(a dozen nodes) and shallow, and its edges are what the physics couples: a leg's joints act
through its parent chain. Two sweeps carry every node's information to every other node once per
round: *up* (leaves to root: a node's message reads its own embedding and the sum of its
children's messages, so the root's message covers the whole body) and then *down* (root to
leaves: a node's context reads its message and its parent's context, so every node hears the
whole body). Summing over children makes the output independent of the order of rows and of
siblings by construction, with no tree-position encoding to learn and no attention over padding;
depth and slot embeddings say where a node sits, and nothing reads a row's index.

**Cost.** The real nodes of the whole batch are packed in *level order* (every tree's depth-0
node, then every depth-1 node, …), so a level is a contiguous slice, each node is computed once
per sweep, and padding costs nothing: a sweep is one small matmul per level plus one over all
nodes (``Linear(2H, H)`` on ``[own, children]`` split into its two halves).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from robonet.envs.node_observation import NODE_FEATURES, NODE_TYPES, ROOT_FEATURES

__all__ = ["EmbeddingMemo", "GraphTrunk", "LayoutCache", "TreeBatch", "pack_trees"]


class TreeBatch(NamedTuple):
    """The real nodes of ``M`` padded trees of ``N`` rows, packed in level order (``V`` nodes).

    Level ``l`` (every tree's depth-``l`` nodes) is ``bounds[l]:bounds[l + 1]``; level 0 holds the
    ``M`` roots, tree by tree. ``flat`` is each node's index into the ``M * N`` padded rows,
    ``graph`` its tree and ``parent`` the packed index of its
    parent (-1 for a root); ``row_index [M * N]`` maps every padded row to its packed index (``V``
    for padding: :meth:`pad` appends a zero row there); ``by_type`` lists the packed nodes of each
    node type and ``type_order`` puts the concatenation of those lists back in packed order.
    """

    flat: torch.Tensor
    graph: torch.Tensor
    depth: torch.Tensor
    slot: torch.Tensor
    parent: torch.Tensor
    bounds: list[int]
    row_index: torch.Tensor
    by_type: list[torch.Tensor]
    type_order: torch.Tensor
    rows: tuple[int, int]

    def gather(self, h: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """Packed embeddings ``h [V, H]`` at padded ``rows [M, K]`` (row indices per tree; < 0 reads zeros)."""
        M, N = self.rows
        flat = torch.arange(M, device=rows.device)[:, None] * N + rows.clamp(min=0)
        idx = torch.where(rows >= 0, self.row_index[flat], h.shape[0])
        return torch.cat([h, h.new_zeros(1, h.shape[1])]).index_select(0, idx.reshape(-1)).view(*rows.shape, -1)

    def pad(self, h: torch.Tensor) -> torch.Tensor:
        """Packed ``h [V, H]`` back in the padded layout ``[M, N, H]`` (padding 0)."""
        M, N = self.rows
        return torch.cat([h, h.new_zeros(1, h.shape[1])]).index_select(0, self.row_index).view(M, N, -1)


def pack_trees(node_mask, node_parent, node_type, node_depth, node_slot) -> TreeBatch:
    """Pack the layout tensors ``[M, N]`` of padded trees (see :mod:`robonet.envs.node_observation`)."""
    M, N = node_mask.shape
    dev = node_mask.device
    flat = node_mask.reshape(-1).nonzero().squeeze(1)
    depth = node_depth.reshape(-1)[flat]
    order = torch.argsort(depth, stable=True)
    flat, depth = flat[order], depth[order]
    V = flat.numel()
    row_index = torch.full((M * N,), V, dtype=torch.long, device=dev)
    row_index[flat] = torch.arange(V, device=dev)
    graph = flat // N
    parent_row = node_parent.reshape(-1)[flat]
    parent = torch.where(parent_row >= 0, row_index[graph * N + parent_row.clamp(min=0)], -1)
    has = parent >= 0
    counts = torch.bincount(depth, minlength=1) if V else torch.zeros(1, dtype=torch.long, device=dev)
    bounds = [0, *torch.cumsum(counts, 0).tolist()]
    if bool((parent >= V).any()) or bool((has != (depth > 0)).any()) or bounds[1] != M or \
            bool((depth[has] != depth[parent[has]] + 1).any()):
        raise ValueError("node_parent and node_depth do not describe trees: each tree needs one depth-0 node, and "
                         "every other real node of depth d a real parent of depth d - 1")
    node_type = node_type.reshape(-1)[flat]
    by_type = [(node_type == t).nonzero().squeeze(1) for t in range(len(NODE_TYPES))]
    type_order = torch.empty(V, dtype=torch.long, device=dev)
    type_order[torch.cat(by_type)] = torch.arange(V, device=dev)
    return TreeBatch(flat, graph, depth, node_slot.reshape(-1)[flat], parent, bounds, row_index, by_type, type_order,
                     (M, N))


class LayoutCache:
    """:func:`pack_trees` of the layouts seen last, for batches that repeat them.

    A fine-tune of one design sends the same layout at every env step and in every minibatch:
    comparing five small integer tensors costs far less than packing them again.

    Args:
        size: how many layouts to keep (collection, minibatches and the value pass differ in size).
    """

    def __init__(self, size: int = 4):
        self.size = size
        self._entries: list[tuple[tuple[torch.Tensor, ...], TreeBatch]] = []

    def pack(self, node_mask, node_parent, node_type, node_depth, node_slot) -> TreeBatch:
        layout = (node_mask, node_parent, node_type, node_depth, node_slot)
        for key, tree in self._entries:
            if all(a.shape == b.shape and torch.equal(a, b) for a, b in zip(key, layout)):
                return tree
        tree = pack_trees(*layout)
        self._entries = [(tuple(t.clone() for t in layout), tree), *self._entries[:self.size - 1]]
        return tree


class EmbeddingMemo:
    """The last embedding a trunk made, handed once to the next head called on the very same inputs.

    TorchRL's ``ClipPPOLoss`` calls the actor and then the critic on one tensordict; with one trunk
    for both (``shared_trunk``) the critic would embed the same inputs again and back-propagate
    through the trunk twice. The memo serves the critic the actor's embedding instead, graph and
    all, so the loss is the same and the trunk runs once. It matches only the same tensor objects,
    unchanged in place (their version counters), under unchanged weights and normaliser statistics
    (theirs) and the same grad mode; a hit empties it, so it never holds more than one step's graph.
    Copies and pickles of the model start with an empty memo.
    """

    def __init__(self):
        self._last = None

    def __call__(self, inputs: tuple[torch.Tensor, ...], watched: tuple[torch.Tensor, ...], compute):
        state = (torch.is_grad_enabled(), tuple(t._version for t in inputs), tuple(t._version for t in watched))
        last, self._last = self._last, None
        if last is not None and last[1] == state and all(a is b for a, b in zip(last[0], inputs)):
            return last[2]
        out = compute()
        self._last = (inputs, state, out)
        return out

    def __deepcopy__(self, memo) -> EmbeddingMemo:
        return EmbeddingMemo()

    def __getstate__(self) -> dict:
        return {"_last": None}


def _mlp(inp: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.Tanh(), nn.Linear(hidden, hidden))


class GraphTrunk(nn.Module):
    """Node embeddings ``[M, N, hidden]`` of a batch of padded trees (padded rows 0).

    Each node type (:data:`~robonet.envs.node_observation.NODE_TYPES`) has its own encoder (the
    torso's reads ``root_obs``, hinged and welded links read ``node_obs``), plus a depth and a slot
    embedding; then ``rounds`` of an up sweep and a down sweep (each ``tanh(Linear(2H, H))`` of a
    node's own input and its children's sum, or its parent's context), each round added back
    through a LayerNorm. The heads built on one trunk pack layouts through its :class:`LayoutCache`
    and hand embeddings on through its :class:`EmbeddingMemo` (neither is part of the state dict).

    Args:
        max_nodes: the design space's ``max_nodes`` (sizes the depth embedding).
        max_slots: the design space's ``max_slots`` (sizes the slot embedding).
        hidden: embedding width.
        rounds: up-and-down rounds.
    """

    def __init__(self, max_nodes: int, max_slots: int, hidden: int = 64, rounds: int = 2):
        super().__init__()
        if max_nodes < 1 or max_slots < 0 or hidden < 1 or rounds < 1:
            raise ValueError(f"GraphTrunk needs max_nodes >= 1, max_slots >= 0, hidden >= 1 and rounds >= 1, got "
                             f"max_nodes={max_nodes}, max_slots={max_slots}, hidden={hidden}, rounds={rounds}")
        self.hidden = hidden
        nf, nr = len(NODE_FEATURES), len(ROOT_FEATURES)
        self.encoders = nn.ModuleList(_mlp(nr if t == "torso" else nf, hidden) for t in NODE_TYPES)
        self.depth_embed = nn.Embedding(max_nodes, hidden)
        self.slot_embed = nn.Embedding(max_slots + 1, hidden)  # row 0: the torso (hangs from no slot)
        for e in (self.depth_embed, self.slot_embed):
            nn.init.normal_(e.weight, std=0.1)
        self.up = nn.ModuleList(nn.Linear(2 * hidden, hidden) for _ in range(rounds))
        self.down = nn.ModuleList(nn.Linear(2 * hidden, hidden) for _ in range(rounds))
        self.norm = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(rounds))
        self.layouts = LayoutCache()     # not state: a cache of packed layouts for the heads on this trunk
        self.memo = EmbeddingMemo()      # not state: this trunk's last embedding, for the next head

    def forward(self, node_x: torch.Tensor, root_x: torch.Tensor, tree: TreeBatch) -> torch.Tensor:
        """Packed node embeddings ``[V, H]`` (``tree.pad`` gives ``[M, N, H]``).

        ``node_x [M, N, F]`` and ``root_x [M, R]`` are standardised features, ``tree`` is
        :func:`pack_trees` of the same batch.
        """
        M, N = tree.rows
        H, b = self.hidden, tree.bounds
        rows = node_x.reshape(M * N, -1)
        parts = []
        for t, (encoder, sel) in enumerate(zip(self.encoders, tree.by_type)):
            inp = root_x.index_select(0, tree.graph[sel]) if t == 0 else rows.index_select(0, tree.flat[sel])
            parts.append(encoder(inp))
        h = torch.cat(parts).index_select(0, tree.type_order)
        h = h + self.depth_embed(tree.depth) + self.slot_embed(tree.slot + 1)
        levels = [(b[i], b[i + 1], tree.parent[b[i]:b[i + 1]] - (b[i - 1] if i else 0)) for i in range(len(b) - 1)]
        for up, down, norm in zip(self.up, self.down, self.norm):
            own, from_children = up.weight[:, :H], up.weight[:, H:]
            pre = F.linear(h, own, up.bias)
            msgs, below = [], None
            for i in reversed(range(len(levels))):             # leaves -> root
                s, e, par = levels[i]
                m = torch.tanh(pre[s:e] if below is None else pre[s:e] + below @ from_children.T)
                msgs.append(m)
                if i:
                    below = m.new_zeros(s - levels[i - 1][0], H).index_add(0, par, m)   # children's sum per parent
            msg = torch.cat(msgs[::-1])
            own, from_parent = down.weight[:, :H], down.weight[:, H:]
            pre = F.linear(msg, own, down.bias)
            ctx: list[torch.Tensor] = []
            for i, (s, e, par) in enumerate(levels):           # root -> leaves
                a = pre[s:e] if not i else pre[s:e] + (ctx[-1] @ from_parent.T).index_select(0, par)
                ctx.append(torch.tanh(a))
            h = norm(h + torch.cat(ctx))
        return h
