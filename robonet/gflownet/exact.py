"""Exact answers on a design space small enough to enumerate: what a sampler's distribution is, not an estimate.

A trained generator should sample each design ``x`` with probability ``R(x) / Z``. On a space that
:meth:`~robonet.envs.design.DesignSpace.enumerate` can list, :func:`terminal_distribution`
computes the probability the model's forward policy ends in each design, exactly, by pushing
P_F through the DAG of states (a design's probability of being reached, times P_F(Stop)). Beside
it: the target :func:`reward_distribution`, :func:`total_variation`, the empirical distribution
of samples and the :func:`noise_floor` a perfect sampler would show at the same sample count.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from robonet.envs.design import RobotDesign
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.policy import POLICY_IN_KEYS, FactorisedCategorical, GraphPolicy


class DesignDAG:
    """The enumerated designs of ``env``'s space and every attach transition between them.

    Args:
        env: a :class:`DesignEnv` of the space (its batch size does not matter).
        limit: the most designs to enumerate (:meth:`~robonet.envs.design.DesignSpace.enumerate`).
    """

    def __init__(self, env: DesignEnv, limit: int = 20_000):
        self.env = env
        self.designs = sorted(env.space.enumerate(limit), key=lambda d: d.num_nodes)
        self.index = {d.key: i for i, d in enumerate(self.designs)}
        src, site, combo, dst = [], [], [], []
        for i, d in enumerate(self.designs):
            for parent, slot, options, child in d.successors():
                action = env.attach_action(d, parent, slot, options)
                src.append(i)
                site.append((action - 1) // env.C)
                combo.append((action - 1) % env.C)
                dst.append(self.index[child.key])
        self.src, self.site, self.combo, self.dst = (torch.tensor(x, dtype=torch.long) for x in (src, site, combo, dst))

    def __len__(self) -> int:
        return len(self.designs)

    def indices(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        """The position of each design in :attr:`designs`."""
        return torch.tensor([self.index[d.key] for d in designs], dtype=torch.long)

    @torch.no_grad()
    def terminal_distribution(self, policy: GraphPolicy) -> torch.Tensor:
        """P(the model's forward policy ends in design i), exactly, in float64: sums to 1."""
        state = self.env.encode(self.designs)
        site_logits, combo_logits, _ = policy(*(state.get(k) for k in POLICY_IN_KEYS))
        dist = FactorisedCategorical(site_logits.double(), combo_logits.double())     # normalised in float64
        site_lp = dist.site_logp
        edge_lp = site_lp[self.src, self.site + 1] + dist.combo_logp[self.src, self.site, self.combo]
        edge_p = edge_lp.exp()
        reach = torch.zeros(len(self), dtype=torch.float64)
        reach[0] = 1.0                                                   # the initial design comes first
        sizes = torch.tensor([d.num_nodes for d in self.designs])
        for n in sizes.unique().tolist():                                # parents before children, one size at a time
            edges = (sizes[self.src] == n).nonzero().squeeze(-1)
            reach.index_add_(0, self.dst[edges], reach[self.src[edges]] * edge_p[edges])
        return reach * site_lp[:, 0].exp()

    def reward_distribution(self, log_reward: Callable[[list[RobotDesign]], torch.Tensor]) -> tuple[torch.Tensor, float]:
        """R(x) / Z over the designs (float64) and the true log Z."""
        log_r = torch.as_tensor(log_reward(self.designs), dtype=torch.float64).reshape(-1)
        return torch.softmax(log_r, 0), float(torch.logsumexp(log_r, 0))

    def empirical(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        """The share of each enumerated design among ``designs`` (samples)."""
        counts = torch.bincount(self.indices(designs), minlength=len(self)).double()
        return counts / counts.sum()


def total_variation(p: torch.Tensor, q: torch.Tensor) -> float:
    """½ Σ |p − q|: the most probability any set of designs gets wrong."""
    return 0.5 * float((p.double() - q.double()).abs().sum())


def noise_floor(target: torch.Tensor, samples: int, repeats: int = 5, seed: int = 0) -> float:
    """The mean total variation of ``samples`` draws of a *perfect* sampler from ``target``."""
    g = torch.Generator().manual_seed(seed)
    tvs = []
    for _ in range(repeats):
        draws = torch.multinomial(target.float(), samples, replacement=True, generator=g)
        tvs.append(total_variation(torch.bincount(draws, minlength=target.numel()).double() / samples, target))
    return sum(tvs) / repeats
