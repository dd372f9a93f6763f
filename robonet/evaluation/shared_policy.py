"""Knowledge propagation: one morphology-agnostic policy shared by every candidate.

A candidate trained from scratch for a short budget says little about its design: most of the
budget goes into learning to stand and to move at all, which every design must learn again.
Here every candidate starts from one :class:`GraphActorCritic` shared by the whole design space;
its learning curve comes from fine-tuning the current shared weights for its budget, and the
shared weights learn from every candidate:

* **fine-tune** (in the workers, :class:`SharedPolicyEvaluator`): PPO from the shared weights on
  the candidate's design for its budget; the curve scores the design, and the fine-tuned weights
  come back with the result (and are saved beside the run, so a resumed run can merge them again);
* **merge** (in the main process, :meth:`SharedPolicy.merge`): the shared weights move towards
  the mean of the batch's fine-tuned weights, ``θ ← θ + rate · (mean_i θ_i − θ)`` (``rate = 1``
  is federated averaging; smaller rates are Reptile's outer step), and the normaliser's
  statistics absorb every candidate's observations exactly (Chan's parallel combination).

No extra simulation: the shared policy learns from the candidates' own training steps, which
are already counted in the run's timesteps. The weights are versioned: every merge is a new
version, and the version and a hash of the weights are part of the evaluator's ``tag``, the
archive's cache key, so a score obtained under other weights is never served from the cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch

from robonet.core.config import bounded, check_bounds
from robonet.core.validate import is_whole
from robonet.envs.design import DesignSpace, RobotDesign
from robonet.envs.terrains import terrain_slug
from robonet.evaluation.graph_actor_critic import GraphActorCritic
from robonet.evaluation.graph_ppo import GraphRun
from robonet.evaluation.networks import save_policy
from robonet.evaluation.ppo import PPOConfig, run_evaluation
from robonet.evaluation.result import EvaluationResult

__all__ = ["SharedPolicy", "SharedPolicyConfig", "SharedPolicyEvaluator"]


@dataclass(frozen=True)
class SharedPolicyConfig:
    """The shared policy's network and how fine-tunes merge (a recipe's ``evaluation.shared`` section).

    The inner PPO that fine-tunes it is the recipe's ``evaluation.ppo`` (its ``hidden`` is unused:
    the graph network has its own size; its ``init_log_std`` and ``obs_clip`` are the network's).

    Args:
        hidden: the graph network's embedding width.
        rounds: its up-and-down message-passing rounds.
        shared_trunk: one trunk for actor and critic (half the cost on the CPU).
        log_std: ``"shared"`` (one learned log std) or ``"node"`` (per actuator, from its node).
        merge_rate: the step of the shared weights towards the mean of the fine-tuned ones.
        transfer: what a fine-tune starts from: ``"all"`` the shared weights whole; ``"trunk"`` the
            shared normaliser and trunk under fresh heads (the actor's mean and log std and the
            critic's value head drawn anew from the fine-tune's seed, as a from-scratch policy's
            are), so that a candidate keeps the shared features but learns its own behaviour.
        epochs: PPO epochs over each batch of a fine-tune (``None``: ``evaluation.ppo``'s). A
            fine-tune starts from trained features, and the graph network's updates are most of
            its cost: 5 epochs instead of 10 is about 1.3× the frames per second
            (docs/performance.md); what it does to the ranking is in docs/results.md.
    """

    hidden: int = bounded(32, ge=1)
    rounds: int = bounded(1, ge=1)
    shared_trunk: bool = True
    log_std: Literal["shared", "node"] = "shared"
    merge_rate: float = bounded(1.0, gt=0, le=1)
    transfer: Literal["all", "trunk"] = "all"
    epochs: int | None = bounded(None, ge=1)

    def __post_init__(self):
        check_bounds(self, "SharedPolicyConfig")   # the bounds the recipe loader checks too

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def finetune_ppo(self, ppo: PPOConfig) -> PPOConfig:
        """The inner PPO settings of a fine-tune: ``ppo`` with this section's ``epochs``, if set."""
        return ppo if self.epochs is None else dataclasses.replace(ppo, epochs=self.epochs)

    def make_model(self, space: DesignSpace, ppo: PPOConfig) -> GraphActorCritic:
        return GraphActorCritic(space.max_nodes, space.max_slots, hidden=self.hidden, rounds=self.rounds,
                                init_log_std=ppo.init_log_std, log_std=self.log_std,
                                shared_trunk=self.shared_trunk, obs_clip=ppo.obs_clip)


def weights_digest(state: dict[str, torch.Tensor]) -> str:
    """A short hash of a state dict's names, shapes and values."""
    h = hashlib.sha1()
    for k in sorted(state):
        v = state[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(v.shape)).encode())
        h.update(v.numpy().tobytes())
    return h.hexdigest()[:10]


class SharedPolicyEvaluator:
    """Scores a design by fine-tuning the shared weights of one version on it for its budget.

    ``evaluator(design, terrain, budget, seed) -> EvaluationResult``, the :class:`PPOEvaluator`
    interface, so :class:`EvaluationPool` and :class:`CandidateScorer` take it unchanged. Picklable
    (the config, the space's sizes and the weights), so pools ship it to workers. The fine-tuned
    weights come back in ``result.policy_state["model"]`` and, with ``weights_dir``, are saved there
    by the worker (see :meth:`finetuned_path`).

    Args:
        config: the shared policy's settings.
        ppo: the inner PPO settings of every fine-tune.
        space: the design space (its ``max_nodes`` and ``max_slots`` size the network).
        weights: the shared model's state dict (``None``: a fresh model from ``torch.manual_seed(0)``).
        version: the weights' version (every merge makes a new one).
        weights_dir: where workers save each fine-tune's weights.
        torch_threads: torch threads while training (1: small networks beside the physics).
    """

    def __init__(self, config: SharedPolicyConfig, ppo: PPOConfig, space: DesignSpace,
                 weights: dict[str, torch.Tensor] | None = None, *, version: int = 0, weights_dir: str | None = None,
                 torch_threads: int | None = 1):
        self.config, self.ppo, self.space, self.version = config, ppo, space, int(version)
        if weights is None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                weights = config.make_model(space, ppo).state_dict()
        self.weights = {k: v.detach().clone() for k, v in weights.items()}
        self.weights_dir = None if weights_dir is None else str(weights_dir)
        self.torch_threads = torch_threads
        self._digest = weights_digest(self.weights)

    @property
    def tag(self) -> str:
        """The archive's cache key: the settings, the weights' version and their hash."""
        # ``epochs`` enters through the fine-tune's PPO settings, the ones it trains with: unset or set to
        # evaluation.ppo's, the tag is the one runs made before the setting existed have.
        settings = {k: v for k, v in self.config.to_dict().items() if k != "epochs"}
        text = json.dumps({**settings, "ppo": self.config.finetune_ppo(self.ppo).to_dict()}, sort_keys=True)
        return f"shared-{hashlib.sha1(text.encode()).hexdigest()[:8]}-v{self.version}-{self._digest}"

    def __repr__(self) -> str:
        return f"SharedPolicyEvaluator(version={self.version}, weights={self._digest})"

    def model(self) -> GraphActorCritic:
        """A network holding the shared weights (under fresh heads with ``transfer="trunk"``)."""
        model = self.config.make_model(self.space, self.ppo)
        heads = _HEADS if self.config.transfer == "trunk" else ()
        weights = {k: v for k, v in self.weights.items() if not k.startswith(heads)} if heads else self.weights
        try:
            missing, unexpected = model.load_state_dict(weights, strict=not heads)
        except RuntimeError as err:
            first = str(err).strip().splitlines()[0]
            raise ValueError(f"the shared weights do not fit this design space's network: {first}") from None
        if heads and (unexpected or any(not k.startswith(heads) for k in missing)):
            names = ", ".join([*unexpected, *(k for k in missing if not k.startswith(heads))][:3])
            raise ValueError(f"the shared weights do not fit this design space's network: keys {names}")
        return model

    def __call__(self, design: RobotDesign | str, terrain: str = "flat", budget: int = 20_000,
                 seed: int = 0) -> EvaluationResult:
        if isinstance(design, str):
            design = RobotDesign.from_json(design)
        if design.num_nodes > self.space.max_nodes:
            raise ValueError(f"design has {design.num_nodes} nodes; the shared network takes at most "
                             f"{self.space.max_nodes} (the design space's max_nodes)")
        if not is_whole(budget) or budget < 1:
            raise ValueError(f"budget must be a positive number of timesteps, got {budget!r}")
        budget, seed = int(budget), int(seed)
        result = EvaluationResult(design.key, design.to_json(), str(terrain), budget, seed, evaluator=self.tag)

        def make_run() -> GraphRun:
            with torch.random.fork_rng(devices=[]):   # building the network draws initial weights, then loads ours
                return GraphRun(self.config.finetune_ppo(self.ppo), self.model(), design, terrain, budget, seed)

        result, run = run_evaluation(result, make_run, seed, self.torch_threads)
        if run is None:
            return result
        if result.ok and run.trainable:
            state = {**run.policy_state(), "version": self.version}
            if self.weights_dir is not None:
                save_policy(self.finetuned_path(result), state, result)   # atomic, in the worker
            result.policy_state = state
        return result

    def finetuned_path(self, result: EvaluationResult) -> str | None:
        """Where ``weights_dir`` keeps a fine-tune's weights (also for a result served from the archive)."""
        if self.weights_dir is None:
            return None
        name = hashlib.sha1(result.design_json.encode()).hexdigest()[:12]
        return str(Path(self.weights_dir) / f"v{self.version}-{name}-{terrain_slug(result.terrain)}-{result.budget}-s{result.seed}.pt")


_HEADS = ("actor.mean.", "actor.log_std", "critic.value.")
"""The state-dict prefixes of the heads that ``transfer="trunk"`` draws anew for every fine-tune."""


def _has_actuators(design_json: str) -> bool:
    design = RobotDesign.from_json(design_json)
    return any(design.slot(p).joint == "hinge" for p in design.paths if p)


def _norm_stats(norm_state: dict[str, torch.Tensor], prefix: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return tuple(norm_state[f"{prefix}.{k}"].double() for k in ("mean", "var", "count"))


def merge_normalizer(prior, posts):
    """The statistics of the prior's data plus every fine-tune's new data (exactly, by Chan's formulas).

    ``prior`` and each of ``posts`` are ``(mean, var, count)``; each post is the prior updated with
    that fine-tune's observations, so its own data is recovered first, then all are combined.
    """
    m0, v0, n0 = prior
    mean, m2, n = m0.clone(), v0 * n0, n0.clone()
    for m, v, c in posts:
        nd = c - n0
        if float(nd) <= 0:
            continue
        md = (m * c - m0 * n0) / nd
        m2d = v * c - v0 * n0 - (md - m0).square() * n0 * nd / c
        delta, total = md - mean, n + nd
        mean = mean + delta * nd / total
        m2 = m2 + m2d + delta.square() * n * nd / total
        n = total
    return mean, (m2 / n).clamp(min=0.0), n


class SharedPolicy:
    """The shared weights of a run: hands out an evaluator per version, merges what the candidates learnt.

    Args:
        config: the shared policy's settings.
        ppo: the inner PPO settings of every fine-tune.
        space: the design space the network serves.
        weights_dir: where the workers save fine-tuned weights (``RUN_DIR/shared``), so that a merge
            after a resume finds the weights of candidates served from the archive.
    """

    NORMS = ("normalizer.node", "normalizer.root")

    def __init__(self, config: SharedPolicyConfig, ppo: PPOConfig, space: DesignSpace,
                 weights_dir: str | Path | None = None):
        self.config, self.ppo, self.space = config, ppo, space
        self.weights_dir = None if weights_dir is None else str(weights_dir)
        self._evaluator = self._make(None, 0)

    def _make(self, weights, version: int) -> SharedPolicyEvaluator:
        return SharedPolicyEvaluator(self.config, self.ppo, self.space, weights, version=version,
                                     weights_dir=self.weights_dir)

    @property
    def version(self) -> int:
        return self._evaluator.version

    @property
    def weights(self) -> dict[str, torch.Tensor]:
        return self._evaluator.weights

    def evaluator(self) -> SharedPolicyEvaluator:
        """The evaluator of the current version (a new object after every merge: its tag changes)."""
        return self._evaluator

    def finetuned(self, results: Sequence[EvaluationResult]) -> list[dict[str, torch.Tensor]]:
        """The fine-tuned weights of this version's trained results, from memory or from ``weights_dir``.

        A result served from the archive whose weights file is gone (a ``RUN_DIR/shared`` deleted
        by hand) is left out of the merge with one line on stderr; its score stays in the archive.
        """
        out, missing = [], []
        for r in results:
            if not r.ok or r.evaluator != self._evaluator.tag:
                continue
            state = r.policy_state
            if state is None and self.weights_dir is not None:
                path = Path(self._evaluator.finetuned_path(r))
                state = torch.load(path, weights_only=True) if path.is_file() else None
                if state is None and _has_actuators(r.design_json):   # (nothing is trained without one)
                    missing.append(path.name)
            if state is not None and state.get("version") == self.version:
                out.append(state["model"])
        if missing:
            print(f"robonet: warning: {len(missing)} fine-tune(s) of shared version {self.version} are missing from "
                  f"{self.weights_dir} (e.g. {missing[0]}); merging the {len(out)} found", file=sys.stderr)
        return out

    def merge(self, results: Sequence[EvaluationResult]) -> int:
        """Move the shared weights towards the mean of this version's fine-tunes; returns how many merged."""
        tuned = self.finetuned(results)
        if not tuned:
            return 0
        rate, base = self.config.merge_rate, self.weights
        norm_keys = {f"{p}.{k}" for p in self.NORMS for k in ("mean", "var", "count")}
        merged = {}
        for k, v in base.items():
            if k in norm_keys:
                continue
            mean = torch.stack([t[k].to(v.dtype) for t in tuned]).mean(0) if v.is_floating_point() else v
            merged[k] = v + rate * (mean - v) if v.is_floating_point() else v
        for p in self.NORMS:
            mean, var, count = merge_normalizer(_norm_stats(base, p), [_norm_stats(t, p) for t in tuned])
            merged[f"{p}.mean"], merged[f"{p}.var"], merged[f"{p}.count"] = mean, var, count
        self._evaluator = self._make(merged, self.version + 1)
        return len(tuned)

    def state_dict(self) -> dict[str, Any]:
        return {"version": self.version, "weights": self.weights,
                "config": {**self.config.to_dict(), "ppo": self.ppo.to_dict()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("config") != {**self.config.to_dict(), "ppo": self.ppo.to_dict()}:
            raise ValueError("the checkpoint's shared policy was trained with other settings than this run's")
        self._evaluator = self._make(state["weights"], state["version"])
        self._evaluator.model()        # the weights must fit this network: one clear line if not
