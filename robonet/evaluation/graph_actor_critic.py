"""One actor-critic for every design: message passing over the per-node observations of the tree.

The input is the padded tree that :class:`~robonet.envs.locomotion.LocomotionEnv` returns with
``node_observations=True`` (the keys of :data:`~robonet.envs.node_observation.GRAPH_KEYS`), so a
batch may hold copies of *different* designs of one design space, padded to its ``max_nodes``:
one forward pass serves them all, and padded nodes and actuators never reach an output. The
trunk (per-node-type encoders, then up and down sweeps over the tree, and why that rather than a
transformer) is :mod:`robonet.evaluation.graph_trunk`.

Parts: :class:`GraphNormalizer` (one running normaliser per feature type, node and root, shared by
actor and critic and by every design; buffers, saved with the weights), :class:`GraphActor` (a
Gaussian mean per actuator from its node's embedding, a learned log std), :class:`GraphCritic`
(the value from the root's and the mean node embedding), :class:`GraphActorCritic` (all of them),
:class:`MaskedNormal` (the action distribution over the actuator slots a design has) and the
TorchRL wrappers :func:`make_graph_actor` / :func:`make_graph_critic`.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import InteractionType, TensorDictModule
from torch import nn
from torch.distributions import Distribution, constraints
from torchrl.modules import ProbabilisticActor, ValueOperator

from robonet.envs.node_observation import GRAPH_KEYS, NODE_FEATURES, ROOT_FEATURES
from robonet.evaluation.graph_trunk import GraphTrunk, TreeBatch
from robonet.evaluation.networks import RunningNorm

__all__ = ["GraphActor", "GraphActorCritic", "GraphCritic", "GraphNormalizer", "MaskedNormal", "make_graph_actor",
           "make_graph_critic"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def _flat(x: torch.Tensor, trailing: int) -> torch.Tensor:
    return x.reshape(-1, *x.shape[x.dim() - trailing:])


class GraphNormalizer(nn.Module):
    """Running standardisation of ``node_obs`` (over real links only) and ``root_obs``, shared across designs.

    Args:
        clip: standardised values are clipped to ``[-clip, clip]``.
        eps: variance floor: a feature constant over the designs seen so far (a gear every design
            shares) must not turn a later design's small difference into ``±clip``.
    """

    def __init__(self, clip: float = 10.0, eps: float = 1e-4):
        super().__init__()
        self.node = RunningNorm(len(NODE_FEATURES), clip, eps)
        self.root = RunningNorm(len(ROOT_FEATURES), clip, eps)

    @staticmethod
    def links(node_mask: torch.Tensor, node_type: torch.Tensor) -> torch.Tensor:
        """Rows that are real links (not the torso, not padding)."""
        return node_mask & (node_type > 0)

    @torch.no_grad()
    def update(self, node_obs, root_obs, node_mask, node_type) -> None:
        rows = self.links(node_mask, node_type)
        if bool(rows.any()):
            self.node.update(node_obs[rows])
        self.root.update(root_obs)

    def forward(self, node_obs, root_obs, node_mask, node_type) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised ``(node_obs, root_obs)``; the torso's and padded rows are exactly 0 (whatever they held)."""
        links = self.links(node_mask, node_type)[..., None]
        return torch.where(links, self.node(node_obs), 0.0), self.root(root_obs)


class MaskedNormal(Distribution):
    """Independent normals over the actuator slots ``[..., K]``, of which ``mask`` marks the real ones.

    Padded slots sample exactly 0 and add nothing to ``log_prob`` and ``entropy`` (summed over the
    real slots), whatever ``loc``/``scale``/``value`` hold there.
    """

    arg_constraints: dict = {}
    has_rsample = True

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, mask: torch.Tensor, validate_args: bool = False):
        self.mask = mask.expand_as(loc)
        self.loc = torch.where(self.mask, loc, 0.0)
        self.scale = torch.where(self.mask, scale, 1.0)
        super().__init__(batch_shape=loc.shape[:-1], event_shape=loc.shape[-1:], validate_args=validate_args)

    @property
    def support(self):
        return constraints.independent(constraints.real, 1)

    @property
    def mean(self) -> torch.Tensor:
        return self.loc

    @property
    def mode(self) -> torch.Tensor:
        return self.loc

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.loc

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)
        noise = torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device)
        return torch.where(self.mask, self.loc + self.scale * noise, 0.0)

    def sample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        z = (torch.where(self.mask, value, 0.0) - self.loc) / self.scale
        lp = -0.5 * z.square() - self.scale.log() - _HALF_LOG_2PI
        return torch.where(self.mask, lp, 0.0).sum(-1)

    def entropy(self) -> torch.Tensor:
        return torch.where(self.mask, 0.5 + _HALF_LOG_2PI + self.scale.log(), 0.0).sum(-1)


class _TrunkHead(nn.Module):
    """A head on the shared normaliser and a trunk: ``embed`` gives the node embeddings of raw observations.

    Heads on one trunk share its layout cache and its embedding memo (see :class:`GraphTrunk`).
    """

    def __init__(self, normalizer: GraphNormalizer, trunk: GraphTrunk):
        super().__init__()
        self.normalizer, self.trunk = normalizer, trunk
        self._watch: tuple[torch.Tensor, ...] | None = None

    def embed(self, node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot,
              tree: TreeBatch | None = None) -> tuple[torch.Tensor, TreeBatch]:
        """Packed node embeddings ``[V, H]`` of flat (``[M, ...]``) inputs, and their :class:`TreeBatch`.

        ``tree`` is :func:`~robonet.evaluation.graph_trunk.pack_trees` of the layout, if already made.
        """
        x, r = self.normalizer(node_obs, root_obs, node_mask, node_type)
        if tree is None:
            tree = self.trunk.layouts.pack(node_mask, node_parent, node_type, node_depth, node_slot)
        return self.trunk(x, r, tree), tree

    def embed_inputs(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, TreeBatch]:
        """:meth:`embed` of the first seven :data:`GRAPH_KEYS` tensors with any leading dims, through the memo."""
        return self.trunk.memo(inputs, self._watched(), lambda: self.embed(*_flat_inputs(*inputs)))

    def _watched(self) -> tuple[torch.Tensor, ...]:
        """The normaliser's statistics and the trunk's weights, whose versions the memo checks.

        Listed once (walking the modules at every step cost about 3 % of a fine-tune): they change in
        place (optimiser steps, ``load_state_dict``, the normaliser's update), so the same tensor
        objects stay; a copy's list holds the copy's tensors, and a dtype or device move (``_apply``,
        which replaces buffers) lists them again.
        """
        if self._watch is None:
            self._watch = (*self.normalizer.buffers(), *self.trunk.parameters())
        return self._watch

    def _apply(self, fn, recurse=True):
        self._watch = None
        return super()._apply(fn, recurse)


class GraphActor(_TrunkHead):
    """``GRAPH_KEYS`` tensors -> ``(loc, scale)`` ``[*, K]``: a Gaussian per actuator slot.

    The mean of actuator ``k`` is an MLP of the embedding of its node (``actuator_node``), last layer
    initialised ×0.01 (a new policy starts near zero action: the robot starts by standing). The log
    std is one learned scalar shared by every actuator (``log_std="shared"``) or a linear function of
    the node embedding (``"node"``, starting at ``init_log_std`` everywhere). Padded slots give
    ``loc = 0``, ``scale = 1``.

    Args:
        normalizer: the shared :class:`GraphNormalizer`.
        trunk: the :class:`GraphTrunk` (may be the critic's too).
        init_log_std: the initial log standard deviation.
        log_std: ``"shared"`` or ``"node"``.
    """

    def __init__(self, normalizer: GraphNormalizer, trunk: GraphTrunk, init_log_std: float = -1.0,
                 log_std: str = "shared"):
        super().__init__(normalizer, trunk)
        if log_std not in ("shared", "node"):
            raise ValueError(f"log_std={log_std!r} is not allowed; use 'shared' or 'node'")
        H = trunk.hidden
        self.mean = nn.Sequential(nn.Linear(H, H), nn.Tanh(), nn.Linear(H, 1))
        nn.init.orthogonal_(self.mean[-1].weight, 0.01)
        nn.init.zeros_(self.mean[-1].bias)
        if log_std == "shared":
            self.log_std = nn.Parameter(torch.tensor(float(init_log_std)))
        else:
            self.log_std = nn.Linear(H, 1)
            nn.init.zeros_(self.log_std.weight)
            nn.init.constant_(self.log_std.bias, float(init_log_std))

    def head(self, h: torch.Tensor, tree: TreeBatch, actuator_node: torch.Tensor, actuator_mask: torch.Tensor):
        """``(loc, scale)`` ``[M, K]`` from packed node embeddings ``h [V, H]``."""
        hk = tree.gather(h, actuator_node)   # [M, K, H]
        loc = self.mean(hk).squeeze(-1)
        log_std = self.log_std(hk).squeeze(-1) if isinstance(self.log_std, nn.Linear) else self.log_std.expand_as(loc)
        return torch.where(actuator_mask, loc, 0.0), torch.where(actuator_mask, log_std.exp(), 1.0)

    def forward(self, node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot, actuator_node,
                actuator_mask) -> tuple[torch.Tensor, torch.Tensor]:
        lead = actuator_mask.shape[:-1]
        h, tree = self.embed_inputs(node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot)
        loc, scale = self.head(h, tree, _flat(actuator_node, 1), _flat(actuator_mask, 1))
        return loc.reshape(*lead, -1), scale.reshape(*lead, -1)


class GraphCritic(_TrunkHead):
    """``GRAPH_KEYS`` tensors -> ``state_value [*, 1]``: an MLP of the root's and the mean node embedding.

    Args:
        normalizer: the shared :class:`GraphNormalizer`.
        trunk: the :class:`GraphTrunk` (may be the actor's too).
    """

    def __init__(self, normalizer: GraphNormalizer, trunk: GraphTrunk):
        super().__init__(normalizer, trunk)
        H = trunk.hidden
        self.value = nn.Sequential(nn.Linear(2 * H, H), nn.Tanh(), nn.Linear(H, 1))
        nn.init.orthogonal_(self.value[-1].weight, 1.0)
        nn.init.zeros_(self.value[-1].bias)

    def head(self, h: torch.Tensor, tree: TreeBatch) -> torch.Tensor:
        """``[M, 1]`` from packed node embeddings ``h [V, H]`` (padding never enters them)."""
        M = tree.rows[0]
        root = h[:M]  # level 0: the roots, tree by tree
        size = torch.bincount(tree.graph, minlength=M).clamp(min=1)[:, None].to(h.dtype)
        mean = h.new_zeros(M, h.shape[1]).index_add(0, tree.graph, h) / size
        return self.value(torch.cat([root, mean], -1))

    def forward(self, node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot, actuator_node=None,
                actuator_mask=None) -> torch.Tensor:
        lead = node_mask.shape[:-1]
        h, tree = self.embed_inputs(node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot)
        return self.head(h, tree).reshape(*lead, 1)


def _flat_inputs(node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot):
    return (_flat(node_obs, 2), _flat(root_obs, 1), *(_flat(x, 1) for x in
                                                      (node_mask, node_parent, node_type, node_depth, node_slot)))


class GraphActorCritic(nn.Module):
    """The shared policy and value of every design of a space: ``forward(*GRAPH_KEYS) -> (loc, scale, value)``.

    Inputs are the tensors of :data:`~robonet.envs.node_observation.GRAPH_KEYS` with any leading
    dims (``[M, N, F]``, ``[M, R]``, ``[M, N]`` …, ``[M, K]``); outputs ``loc``/``scale`` ``[*, K]``
    (``K = max_nodes - 1`` actuator slots; a design's actions are the first ``action_dim``, padded slots
    hold 0 / 1) and ``value`` ``[*, 1]``. :meth:`update_normalizer` feeds the running statistics
    (call it on collected observations, as the flat PPO does).

    Args:
        max_nodes: the design space's ``max_nodes``.
        max_slots: the design space's ``max_slots``.
        hidden: embedding width.
        rounds: up-and-down message-passing rounds.
        init_log_std: initial log std of the actions.
        log_std: ``"shared"`` (one learned scalar) or ``"node"`` (from each actuator's node embedding).
        shared_trunk: one trunk for actor and critic (half the cost) instead of one each (no
            interference between the policy's and the value's gradients; the flat PPO's choice).
        obs_clip: clip of the standardised features.
        norm_eps: variance floor of the normalisers.
    """

    def __init__(self, max_nodes: int, max_slots: int, *, hidden: int = 64, rounds: int = 2,
                 init_log_std: float = -1.0, log_std: str = "shared", shared_trunk: bool = False,
                 obs_clip: float = 10.0, norm_eps: float = 1e-4):
        super().__init__()
        self.normalizer = GraphNormalizer(obs_clip, norm_eps)
        actor_trunk = GraphTrunk(max_nodes, max_slots, hidden, rounds)
        critic_trunk = actor_trunk if shared_trunk else GraphTrunk(max_nodes, max_slots, hidden, rounds)
        self.shared_trunk = bool(shared_trunk)
        self.actor = GraphActor(self.normalizer, actor_trunk, init_log_std, log_std)
        self.critic = GraphCritic(self.normalizer, critic_trunk)

    def update_normalizer(self, node_obs, root_obs, node_mask, node_type) -> None:
        self.normalizer.update(node_obs, root_obs, node_mask, node_type)

    def forward(self, node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot, actuator_node,
                actuator_mask) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        lead = actuator_mask.shape[:-1]
        flat = _flat_inputs(node_obs, root_obs, node_mask, node_parent, node_type, node_depth, node_slot)
        tree = self.actor.trunk.layouts.pack(*flat[2:])  # once for both trunks
        h, _ = self.actor.embed(*flat, tree=tree)
        loc, scale = self.actor.head(h, tree, _flat(actuator_node, 1), _flat(actuator_mask, 1))
        value = self.critic.head(h if self.shared_trunk else self.critic.embed(*flat, tree=tree)[0], tree)
        return loc.reshape(*lead, -1), scale.reshape(*lead, -1), value.reshape(*lead, 1)


def make_graph_actor(model: GraphActorCritic, *, return_log_prob: bool = True) -> ProbabilisticActor:
    """A TorchRL actor: reads :data:`GRAPH_KEYS`, writes ``loc``, ``scale``, ``action [*, K]`` (and its log-prob).

    It samples by default (``InteractionType.RANDOM``); under
    ``set_interaction_type(InteractionType.DETERMINISTIC)`` the action is the mean.
    """
    module = TensorDictModule(model.actor, in_keys=list(GRAPH_KEYS), out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys={"loc": "loc", "scale": "scale", "mask": "actuator_mask"},
                              out_keys=["action"], distribution_class=MaskedNormal, return_log_prob=return_log_prob,
                              default_interaction_type=InteractionType.RANDOM)


def make_graph_critic(model: GraphActorCritic) -> ValueOperator:
    """A TorchRL value operator: reads :data:`GRAPH_KEYS`, writes ``state_value [*, 1]``."""
    return ValueOperator(model.critic, in_keys=list(GRAPH_KEYS))
