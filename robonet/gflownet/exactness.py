"""An exactness suite: small enumerable design spaces × rewards of three shapes, and one check of a trainer.

A GFlowNet is right when it samples ``R(x) / Z``; on a space small enough to list, that is
checked exactly (:class:`~robonet.gflownet.exact.DesignDAG`). The spaces differ in their kinds
and slot counts, their attributes (one or several), fixed initial links and size (about 100 to
2,000 designs); the rewards are additive per node, an interaction of several nodes (symmetry
and distinct option counts) and sparse (a few high modes on a flat floor). :func:`check` trains
a trainer on one pair and measures it three ways: the exact terminal distribution's total
variation from R/Z, that of samples against the noise floor of a perfect sampler at the same
count, and the error of log Z. ``benchmarks/exactness.py`` runs the whole grid; the fast pairs
are in ``tests/test_exactness.py``.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence

import torch

from robonet.envs.design import DesignSpace, RobotDesign, Slot
from robonet.gflownet.exact import DesignDAG, noise_floor, total_variation
from robonet.gflownet.run import RewardFunctionRun
from robonet.gflownet.trainer import GFlowNetTrainer

LogReward = Callable[[Sequence[RobotDesign]], torch.Tensor]


def _hip(yaw: float, kind: str = "link") -> Slot:
    return Slot(yaw=yaw, pitch=20.0, offset=0.25, child_kind=kind)


def _knee(yaw: float = 0.0, kind: str = "link") -> Slot:
    return Slot(yaw=yaw, pitch=30.0, axis=(0, 1, 0), child_kind=kind)


SPACES: dict[str, Callable[[], DesignSpace]] = {
    # two opposed hips, knee-on-knee chains; two attributes (length × size): 313 designs
    "pair": lambda: DesignSpace(max_nodes=4, kinds={"torso": (_hip(0), _hip(180)), "link": (_knee(),)},
                                options={"length": (0.2, 0.4), "size": (0.05, 0.1)}),
    # three hips, one attribute with three lengths: 1,549 designs
    "tripod": lambda: DesignSpace(max_nodes=5, kinds={"torso": (_hip(0), _hip(120), _hip(240)),
                                                      "link": (_knee(),)},
                                  options={"length": (0.2, 0.3, 0.4)}),
    # a fixed neck, then a binary tree of links (two sites each), one attribute: 809 designs
    "tree": lambda: DesignSpace(max_nodes=6, kinds={"torso": (_hip(0),), "link": (_knee(-45), _knee(45))},
                                options={"length": (0.2, 0.4)}, initial=(((0,), (1, 0, 0, 0)),)),
    # three kinds: hips take thighs, a thigh's knee takes a shin, a shin has no slot;
    # length × gear: 441 designs
    "legs": lambda: DesignSpace(max_nodes=5, kinds={"torso": (_hip(0, "thigh"), _hip(180, "thigh")),
                                                    "thigh": (_knee(kind="shin"),), "shin": ()},
                                options={"length": (0.2, 0.4), "gear": (30.0, 90.0)}),
}
"""The suite's spaces by name (builders, so each check gets a fresh one)."""


def _scaled(design: RobotDesign, path) -> list[float]:
    """A link's options as values in [0, 1] (0.5 for an attribute with one option)."""
    opts = design.node(path).options
    return [o / (n - 1) if n > 1 else 0.5 for o, n in zip(opts, design.space.num_options)]


def additive(design: RobotDesign) -> float:
    """Σ over links of a per-link score: long is good, thick (or geared) is bad, deep costs a little."""
    total = 0.0
    for p in design.paths[1:]:
        length, second, third, _ = _scaled(design, p)
        total += 1.2 * length - 0.8 * second + 0.4 * third - 0.3 * (len(p) - 1) + 0.2
    return total


def _subtree(design: RobotDesign, root) -> tuple:
    n = len(root)
    return tuple((p[n:], design.node(p).options) for p in design.paths if p[:n] == root)


def interaction(design: RobotDesign) -> float:
    """Several nodes at once: +1.5 per pair of identical sibling subtrees (symmetry), +0.8 per
    distinct option combination among the added links, −0.6 per added link beyond three."""
    links = [p for p in design.paths if p and p not in dict(design.space.initial)]
    symmetric = 0
    for parent in design.paths:
        subtrees = [_subtree(design, c) for c in design.children(parent)]
        symmetric += sum(1 for i in range(len(subtrees)) for j in range(i) if subtrees[i] == subtrees[j])
    distinct = len({design.node(p).options for p in links})
    return 1.5 * symmetric + 0.8 * distinct - 0.6 * max(0, len(links) - 3)


def _mode_rank(design: RobotDesign) -> int:
    return int(hashlib.sha256(design.key.encode()).hexdigest()[:12], 16)


def sparse(space: DesignSpace, modes: int = 3, height: float = 5.0) -> Callable[[RobotDesign], float]:
    """A flat floor (log R = 0) with ``modes`` high designs (log R = ``height`` − 0.5 · rank) among the
    largest ones, picked by a hash of their key (fixed per space, not by any regularity a policy could read off)."""
    designs = space.enumerate()
    largest = max(d.num_nodes for d in designs)
    chosen = sorted((d for d in designs if d.num_nodes >= largest - 1), key=_mode_rank)[:modes]
    heights = {d.key: height - 0.5 * i for i, d in enumerate(chosen)}
    return lambda design: heights.get(design.key, 0.0)


REWARDS: dict[str, Callable[[DesignSpace], Callable[[RobotDesign], float]]] = {
    "additive": lambda space: additive,
    "interaction": lambda space: interaction,
    "sparse": sparse,
}
"""The suite's log-rewards by name: ``space -> (design -> log R)``."""


def batched(one: Callable[[RobotDesign], float]) -> LogReward:
    """A per-design log-reward as the ``designs -> Tensor[B]`` a :class:`RewardFunctionRun` takes."""
    return lambda designs: torch.tensor([one(d) for d in designs], dtype=torch.float32)


def check(trainer: GFlowNetTrainer, log_reward: LogReward, iterations: int, *, schedules: Sequence = (),
          samples: int = 10_000, dag: DesignDAG | None = None) -> dict[str, float]:
    """Train ``trainer`` for ``iterations`` on ``log_reward``, then measure it against R/Z exactly.

    Returns ``designs``, ``tv_exact`` (the model's exact terminal distribution against R/Z),
    ``tv_samples`` and ``noise_floor`` (``samples`` on-policy draws, and a perfect sampler's
    mean at the same count), ``log_z``, ``true_log_z``, ``log_z_error`` and ``train_s``.
    """
    start = time.perf_counter()
    RewardFunctionRun(trainer, log_reward, iterations=iterations, schedules=schedules, checkpoint_every=0).run()
    train_s = time.perf_counter() - start
    dag = dag or DesignDAG(trainer.env(1))
    target, true_log_z = dag.reward_distribution(log_reward)
    exact = dag.terminal_distribution(trainer.policy)
    _, drawn = trainer.sample(samples, temperature=1.0, epsilon=0.0)
    log_z = float(trainer.policy.log_z.detach())
    return {"designs": len(dag), "tv_exact": total_variation(exact, target),
            "tv_samples": total_variation(dag.empirical(drawn), target), "noise_floor": noise_floor(target, samples),
            "log_z": log_z, "true_log_z": true_log_z, "log_z_error": log_z - true_log_z, "train_s": train_s}
