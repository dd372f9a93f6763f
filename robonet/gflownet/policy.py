"""The forward policy: a message-passing network over the design tree with a factorised action head.

An action is Stop or (site, option combination). The head gives ``log P(site)`` over Stop and the
free sites, and ``log P(combo | site)`` per site, so ``log P(action)`` is an exact sum of two terms
(:class:`FactorisedCategorical`). The network is plain torch: trees of at most a few dozen nodes as
padded tensors need only gathers and ``scatter_add`` along the parent index, so a graph library
would add a dependency and no speed.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import InteractionType, TensorDictModule, TensorDictSequential
from torch import nn
from torch.distributions import Distribution, constraints
from torchrl.modules import ProbabilisticActor

from robonet.envs.design_env import DesignEnv


def _gumbel_argmax(logp: torch.Tensor) -> torch.Tensor:
    """One categorical draw per row by Gumbel-max; ``-inf`` entries are never chosen."""
    noise = torch.empty_like(logp).exponential_().clamp_(min=torch.finfo(logp.dtype).tiny).log()
    return (logp - noise).argmax(-1)


POLICY_IN_KEYS = ["node_feat", "node_mask", "parent", "site_mask"]


class FactorisedCategorical(Distribution):
    """Categorical over the flat actions of :class:`DesignEnv`, as P(site) · P(combo | site).

    ``site_logits [..., 1 + N*S]`` (Stop first; illegal sites at ``-inf``) and
    ``combo_logits [..., N*S, C]``. Sampling uses the Gumbel-max trick on both factors, so it is
    one batched draw with no Python loop; ``log_prob`` decodes the flat action and adds the factors.
    Only the chosen site's combinations are normalised (``log_softmax`` over C, not N*S*C), which
    is most of the cost of a loss over thousands of states; ``mode``/``entropy`` normalise all.
    """

    arg_constraints: dict = {}
    has_rsample = False

    def __init__(self, site_logits: torch.Tensor, combo_logits: torch.Tensor, validate_args: bool = False):
        self.site_logp = site_logits.log_softmax(-1)
        self.combo_logits = combo_logits
        self.C = combo_logits.shape[-1]
        super().__init__(batch_shape=site_logits.shape[:-1], validate_args=validate_args)

    @property
    def support(self):
        return constraints.integer_interval(0, self.site_logp.shape[-1] * self.C)

    @property
    def combo_logp(self) -> torch.Tensor:
        """``log P(combo | site)`` for every site: [..., N*S, C]."""
        return self.combo_logits.log_softmax(-1)

    def _at(self, site: torch.Tensor) -> torch.Tensor:
        """The combo logits of the chosen sites (rows of Stop are the first site's, unused): [..., C]."""
        logits = self.combo_logits.expand(*site.shape, *self.combo_logits.shape[-2:])
        idx = (site - 1).clamp(min=0)[..., None, None].expand(*site.shape, 1, self.C)
        return logits.gather(-2, idx).squeeze(-2)

    def _encode(self, site: torch.Tensor, combo: torch.Tensor) -> torch.Tensor:
        return torch.where(site > 0, 1 + (site - 1) * self.C + combo, 0)

    def sample(self, sample_shape: torch.Size = torch.Size()) -> torch.Tensor:
        return self.sample_and_log_prob(sample_shape)[0]

    def sample_and_log_prob(self, sample_shape: torch.Size = torch.Size()) -> tuple[torch.Tensor, torch.Tensor]:
        if sample_shape:
            shape = torch.Size(sample_shape)
            return FactorisedCategorical(self.site_logp.expand(*shape, *self.site_logp.shape),
                                         self.combo_logits.expand(*shape, *self.combo_logits.shape)
                                         ).sample_and_log_prob()
        with torch.no_grad():
            site = _gumbel_argmax(self.site_logp)
            combo = _gumbel_argmax(self._at(site))          # argmax needs no normalisation
            action = self._encode(site, combo)
        return action, self.log_prob(action)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        value = value.long()
        site = torch.where(value > 0, (value - 1).clamp(min=0) // self.C + 1, 0)
        combo = (value - 1).clamp(min=0) % self.C
        lp_site = self.site_logp.expand(*site.shape, -1).gather(-1, site[..., None]).squeeze(-1)
        lp_combo = self._at(site).log_softmax(-1).gather(-1, combo[..., None]).squeeze(-1)
        return lp_site + torch.where(site > 0, lp_combo, 0.0)

    @property
    def mode(self) -> torch.Tensor:
        best_combo_lp, best_combo = self.combo_logp.max(-1)
        joint = self.site_logp + torch.cat([torch.zeros_like(best_combo_lp[..., :1]), best_combo_lp], -1)
        site = joint.argmax(-1)
        combo = best_combo.gather(-1, (site - 1).clamp(min=0)[..., None]).squeeze(-1)
        return self._encode(site, combo)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode

    def entropy(self) -> torch.Tensor:
        p_site = self.site_logp.exp()
        # 0 · log 0 = 0, with the -inf replaced *before* the product: a product masked afterwards
        # has a NaN gradient at illegal sites (d(p · log p)/dp = log p = -inf, times a zero mask).
        h_site = -(p_site * torch.where(p_site > 0, self.site_logp, 0.0)).sum(-1)
        combo_logp = self.combo_logp
        h_combo = -(combo_logp.exp() * combo_logp).sum(-1)          # [..., N*S]
        return h_site + (p_site[..., 1:] * h_combo).sum(-1)


def uniform_site_logits(site_mask: torch.Tensor, num_combinations: int) -> torch.Tensor:
    """Site logits of the uniform policy over legal *actions*: each free site weighs C, Stop 1."""
    w = torch.full(site_mask.shape[-1:], math.log(num_combinations), device=site_mask.device)
    w[0] = 0.0
    return torch.where(site_mask, w, -math.inf)


class ExplorationHead(nn.Module):
    """Turns the model's logits into a sampling policy: temperature, then ε-mixing with uniform.

    The mixture ``(1 - ε) · P_T + ε · U`` over legal actions is itself factorised, so it is written
    back as site and combo logits and sampled exactly. ``temperature`` may be a float or an object
    with a float ``.value`` (a schedule). The loss never sees these logits (off-policy TB).
    """

    def __init__(self, temperature: float | object = 1.0, epsilon: float = 0.0):
        super().__init__()
        self.temperature, self.epsilon = temperature, epsilon

    def __setattr__(self, name: str, value) -> None:
        # A schedule given as the temperature is often an nn.Module; it belongs to the trainer
        # (which steps and checkpoints it), not to this head: keep it a plain attribute, so that a
        # float can replace it for one call (the trainer's sample(temperature=...)).
        if name == "temperature":
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    @staticmethod
    def resolve(t: float | object) -> float:
        return float(t.value) if hasattr(t, "value") else float(t)

    def forward(self, site_logits, combo_logits, site_mask):
        t, eps = self.resolve(self.temperature), float(self.epsilon)
        if not t > 0 or not 0.0 <= eps <= 1.0:
            raise ValueError(f"sampling needs temperature > 0 and 0 <= epsilon <= 1, got {t} and {eps}")
        if t != 1.0:
            site_logits, combo_logits = site_logits / t, combo_logits / t
        if eps == 0.0:
            return site_logits, combo_logits
        C = combo_logits.shape[-1]
        lu = uniform_site_logits(site_mask, C).log_softmax(-1)
        if eps == 1.0:
            return lu, torch.zeros_like(combo_logits)
        lp = site_logits.log_softmax(-1)
        site = torch.logaddexp(math.log1p(-eps) + lp, math.log(eps) + lu)
        joint = torch.logaddexp(math.log1p(-eps) + lp[..., 1:, None] + combo_logits.log_softmax(-1),
                                math.log(eps) + lu[..., 1:, None] - math.log(C))
        combo = torch.where(site_mask[..., 1:, None], joint - site[..., 1:, None], 0.0)
        return site, combo


class GraphPolicy(nn.Module):
    """Permutation-invariant message passing over the design tree, with a learnable ``log_z``.

    Each layer sums, per node, a linear map of itself, the sum of its children's messages and its
    parent's message, then a residual SiLU MLP and LayerNorm; one ``H -> 3H`` matmul makes all three
    maps. Sum aggregation and features without row indices (the env's ``node_feat`` hold the kind,
    options, the slot a node hangs from, depth, reach) make the output independent of row order.
    A per-node head (node state + graph mean) gives, for each of the node's slots, the site logit
    and the combo logits: a per-attribute part (one logit per option, summed over attributes, so
    "longer is better" is learnt once) plus a learnt rank-``joint_rank`` joint part (full rank when
    C <= joint_rank, so then every P(combo | site) is representable). Stop's logit comes from the
    graph mean. ``log_flow``, the log state flow log F(s) that Sub-Trajectory and Detailed Balance
    learn (Trajectory Balance leaves it alone), reads the graph mean and a sum over the nodes of a
    per-node map: a flow sums over every completion of the state, so counts of what is already
    built matter to it, which a mean alone loses (on the exactness suite's interaction reward, the
    mean-only head left SubTB at TV 0.041 after 1,000 iterations, this one at 0.026).

    Args:
        env: the :class:`DesignEnv` whose states and actions the policy reads and scores.
        hidden: the width of every node state and MLP.
        layers: rounds of message passing (a node sees this many edges away, and the graph mean).
        joint_rank: the rank of the learnt joint term of the combination logits.
        init_log_z: log Z before training (the trainer's ``init_log_z="batch"`` replaces it).
    """

    def __init__(self, env: DesignEnv, hidden: int = 64, layers: int = 3, joint_rank: int = 8, init_log_z: float = 0.0):
        super().__init__()
        if hidden < 1 or layers < 0 or joint_rank < 0:
            raise ValueError(f"GraphPolicy needs hidden >= 1, layers >= 0 and joint_rank >= 0, got hidden={hidden}, "
                             f"layers={layers}, joint_rank={joint_rank}")
        self.N, self.S, self.C, self.H = env.N, env.S, env.C, hidden
        H = hidden
        self.embed = nn.Sequential(nn.Linear(env.num_features, H), nn.SiLU(), nn.Linear(H, H))
        self.mix = nn.ModuleList(nn.Linear(H, 3 * H) for _ in range(layers))
        self.out = nn.ModuleList(nn.Linear(H, H) for _ in range(layers))
        self.norm = nn.ModuleList(nn.LayerNorm(H) for _ in range(layers))
        kmax = max(env.space.num_options)
        self.R = min(joint_rank, self.C)
        self.F = env.A * kmax + self.R
        self.head_node, self.head_graph = nn.Linear(H, H), nn.Linear(H + 1, H, bias=False)
        self.site_out, self.combo_out = nn.Linear(H, self.S), nn.Linear(H, self.S * self.F)
        self.stop_out = nn.Sequential(nn.Linear(H + 1, H), nn.SiLU(), nn.Linear(H, 1))
        # combo logits = combo features [.., A*kmax + R] @ [one_hot; V]: one option logit per attribute (fixed
        # one-hot rows) plus the rank-R joint term through learnt combo embeddings V [R, C], zero at the start.
        onehot = torch.zeros(env.A * kmax, self.C)
        for a in range(env.A):
            onehot[a * kmax + (torch.arange(self.C) // env.stride[a]) % env.radix[a], torch.arange(self.C)] = 1.0
        self.register_buffer("combo_onehot", onehot, persistent=False)
        self.combo_embed = nn.Parameter(torch.zeros(self.R, self.C))
        self.log_z = nn.Parameter(torch.tensor(float(init_log_z)))
        # Made last, so the other layers' initial weights under a seed do not depend on it.
        self.flow_node = nn.Sequential(nn.Linear(H, H), nn.SiLU())                # summed over the nodes
        self.flow_out = nn.Sequential(nn.Linear(2 * H + 1, H), nn.SiLU(), nn.Linear(H, H), nn.SiLU(), nn.Linear(H, 1))

    def reset_parameters(self, seed: int) -> GraphPolicy:
        """Initial weights drawn from ``seed`` alone (the caller's global RNG is left as it was).

        The same weights as ``torch.manual_seed(seed)`` before the constructor: every layer is
        re-initialised in the order it was made; the joint combination embeddings start at zero.
        """
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for module in self.modules():
                if module is not self and hasattr(module, "reset_parameters"):
                    module.reset_parameters()
        with torch.no_grad():
            self.combo_embed.zero_()
        return self

    def set_log_z(self, value: float) -> None:
        """Set log Z, and the state flow's offset with it, so that log F(s) starts on the reward's scale."""
        with torch.no_grad():
            self.log_z.fill_(value)
            self.flow_out[-1].bias.fill_(value)

    def forward(self, node_feat, node_mask, parent, site_mask):
        """Site logits, combo logits and ``log_flow`` of a batch of states (any leading dims).

        Two shortcuts that change the cost, not the values: a state where only Stop is legal (the node
        limit) gets log P(Stop) = 0 exactly without running the network (and ``log_flow`` 0: such a
        state's flow is its reward, which the losses put in its place), and identical states (every
        trajectory starts from the same one) run once (their logits agree with a separate run up to
        the float rounding of another batch shape).
        """
        lead, N, S = node_feat.shape[:-2], self.N, self.S
        feat = node_feat.reshape(-1, N, node_feat.shape[-1])
        par, nmask, smask = parent.reshape(-1, N), node_mask.reshape(-1, N), site_mask.reshape(-1, 1 + N * S)
        M = feat.shape[0]
        rows = smask[:, 1:].any(-1).nonzero().squeeze(-1)                   # states with a choice to make
        rep, inv = _unique_rows(feat[rows], par[rows], smask[rows])
        keep = rows[rep]
        site, combo, flow = self._logits(feat[keep], nmask[keep], par[keep], smask[keep])
        if keep.numel() == M and rep.numel() == M:          # nothing skipped (keep == arange(M) then)
            return site.reshape(*lead, 1 + N * S), combo.reshape(*lead, N * S, self.C), flow.reshape(lead)
        # One gather builds the batch: row U (appended) is a forced state's: Stop certain, combos unused.
        forced_site = torch.full((1, 1 + N * S), -math.inf, dtype=site.dtype, device=site.device)
        forced_site[:, 0] = 0.0
        src = torch.full((M,), rep.numel(), dtype=torch.long, device=site.device).index_put((rows,), inv)
        site = torch.cat([site, forced_site]).index_select(0, src)
        combo = torch.cat([combo, combo.new_zeros(1, N * S, self.C)]).index_select(0, src)
        flow = torch.cat([flow, flow.new_zeros(1)]).index_select(0, src)
        return site.reshape(*lead, 1 + N * S), combo.reshape(*lead, N * S, self.C), flow.reshape(lead)

    def _logits(self, node_feat, node_mask, parent, site_mask):
        N, S, H = self.N, self.S, self.H
        m = node_mask[..., None].to(node_feat.dtype)
        has_par = (parent >= 0)[..., None].to(node_feat.dtype)
        par_idx = parent.clamp(min=0)[..., None].expand(-1, N, H)
        to_idx = (parent + 1)[..., None].expand(-1, N, H)     # row 0 of the buffer collects the orphans' messages
        h = self.embed(node_feat)
        for mix, out, norm in zip(self.mix, self.out, self.norm):
            own, up, down = mix(h).chunk(3, -1)
            children = h.new_zeros(h.shape[0], N + 1, H).scatter_add_(1, to_idx, up)[:, 1:]
            parent_msg = down.gather(1, par_idx) * has_par
            h = norm(h + out(torch.nn.functional.silu(own + children + parent_msg)))
        n = m.sum(1)
        g = torch.cat([(h * m).sum(1) / n, n / N], -1)                          # [M, H + 1], pads left out
        z = torch.nn.functional.silu(self.head_node(h) + self.head_graph(g)[:, None])
        site_logits = torch.cat([self.stop_out(g), self.site_out(z).view(-1, N * S)], -1)
        site_logits = torch.where(site_mask, site_logits, -math.inf)
        combo_logits = self.combo_out(z).view(-1, N * S, self.F) @ torch.cat([self.combo_onehot, self.combo_embed])
        pooled = torch.cat([g, (self.flow_node(h) * m).sum(1) / N], -1)
        return site_logits, combo_logits, self.flow_out(pooled).squeeze(-1)


def _unique_rows(*xs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices ``rep`` of distinct rows and ``inv`` with ``row i == row rep[inv[i]]`` (exactly, checked)."""
    n = xs[0].shape[0]
    ar = torch.arange(n, device=xs[0].device)
    if n < 2:
        return ar, ar
    flat = [x.reshape(n, -1).to(torch.float64) for x in xs]
    # A fixed random projection hashes each row; equal rows hash equal, and a collision is caught below.
    g = torch.Generator(device="cpu").manual_seed(0)
    h = sum(f @ torch.rand(f.shape[1], generator=g, dtype=torch.float64).to(f.device) for f in flat)
    _, inv = torch.unique(h, return_inverse=True)
    rep = torch.full((int(inv.max()) + 1,), n, device=inv.device).scatter_reduce(0, inv, ar, "amin")
    if rep.numel() == n or not all(torch.equal(x, x[rep[inv]]) for x in xs):
        return ar, ar
    return rep, inv


def make_actor(policy: GraphPolicy, env: DesignEnv, head: ExplorationHead | None = None,
               generator: torch.Generator | None = None) -> ProbabilisticActor:
    """A TorchRL actor over ``env``'s actions: the model's own policy, or (with ``head``) a sampler.

    The model actor writes ``site_logits``/``combo_logits`` and ``log_flow``; a sampler adds the exploration head's
    logits under ``("sampler", ...)`` and samples from those. Both write ``action`` and
    ``action_log_prob`` (the log-probability under the distribution that was sampled).
    """
    module = TensorDictModule(policy, in_keys=POLICY_IN_KEYS, out_keys=["site_logits", "combo_logits", "log_flow"])
    dist_keys = {"site_logits": "site_logits", "combo_logits": "combo_logits"}
    if head is not None:
        explore = TensorDictModule(head, in_keys=["site_logits", "combo_logits", "site_mask"],
                                   out_keys=[("sampler", "site_logits"), ("sampler", "combo_logits")])
        module = TensorDictSequential(module, explore)
        dist_keys = {k: ("sampler", k) for k in dist_keys}
    return ProbabilisticActor(
        module, in_keys=dist_keys, out_keys=["action"], spec=env.full_action_spec_unbatched["action"],
        distribution_class=FactorisedCategorical, return_log_prob=True,
        default_interaction_type=InteractionType.RANDOM, generator=generator,
    )
