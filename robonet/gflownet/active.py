"""An active-learning GFlowNet: the generator learns from a score model between the real evaluations.

At the quick scale a co-design run makes ~190 reward calls; a GFlowNet trained on those alone
barely leaves its initial distribution. :class:`ActiveGFlowNet` puts a score model between the
evaluations and the generator, as in Jain et al. (ICML 2022). Each round:

1. :meth:`ActiveGFlowNet.learn` takes the real evaluations of a batch: the designs go into the
   trainer's :class:`~robonet.gflownet.replay.FullReplay` at their real log R, the score model
   (:mod:`robonet.gflownet.score_model`) is fitted on every design scored so far, and the
   wrapped :class:`~robonet.gflownet.trainer.GFlowNetTrainer` takes ``steps`` steps on batches
   it samples itself, rewarded by the model's acquisition (:mod:`robonet.gflownet.acquisition`)
   mapped to the scale of log R, with real evaluations replayed in every step;
2. :meth:`ActiveGFlowNet.sample` draws ``oversample`` × B candidates, adds ``local`` × B one-edit
   neighbours of the designs the model rates best, and returns the B distinct, not yet evaluated
   ones of highest acquisition.

The acquisition (in score units) becomes a log-reward through the affine map from score to log R
fitted on the latest real batch (least squares: exact for the co-design's ``log R = score /
scale``, with the caller's β), so the proxy log-rewards and the replayed real ones share a scale.

:class:`ScoreFunctionRun` is the loop around any learner on any ``designs -> scores`` function
(random search, :class:`GFlowNetTrainer`, :class:`ActiveGFlowNet`), so the search benchmark runs
the same calls as co-design does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from robonet.envs.design import RobotDesign
from robonet.envs.presets import random_edit
from robonet.gflownet.acquisition import ACQUISITIONS, expected_improvement, upper_confidence_bound
from robonet.gflownet.replay import FullReplay, pad_trajectories
from robonet.gflownet.run import GFlowNetRun
from robonet.gflownet.score_model import GPScoreModel, ScoreModel
from robonet.gflownet.trainer import GFlowNetTrainer

__all__ = ["ActiveGFlowNet", "ScoreFunctionRun"]


class ActiveGFlowNet:
    """A :class:`GFlowNetTrainer` trained on a score model's acquisition between real evaluations.

    It offers what :class:`~robonet.experiments.codesign.CoDesign` uses of a learner (``batch_size``,
    ``space``, ``temperature``, ``policy``, :meth:`sample`, ``state_dict``, ``learns_from``): its
    :meth:`train_step` takes the scored batch's ``score`` and ``log_reward`` and hands them, with
    the designs the trajectories end in, to :meth:`learn` ``(designs, scores, log_reward)``.

    Args:
        trainer: the generator's learner; it must replay every evaluation (``replay_kind="full"``,
            ``replay >= 1``), which is how real evaluations join every step.
        model: the score model (default: :class:`~robonet.gflownet.score_model.GPScoreModel`).
        acquisition: ``"ucb"`` (μ + κσ) or ``"ei"`` (expected improvement over the best score so
            far; as a log-reward, the best score plus the EI, so designs without a chance of
            improving share one floor).
        kappa: κ of UCB (>= 0).
        xi: ξ of EI (>= 0).
        steps: N, generator steps per round on the model's acquisition (>= 1).
        oversample: :meth:`sample` draws ``oversample`` × B candidates (M >= B, so >= 1) and keeps
            the B best by acquisition.
        local: ``local`` × B more candidates, each one random edit
            (:func:`~robonet.envs.presets.random_edit`) of one of the B designs the model rates best
            so far, ranked by acquisition with the draws (0: none). The generator learns a proxy
            in tens of steps only roughly; its neighbours let the acquisition refine what the model
            already knows to be good, as acquisition optimisers in Bayesian optimisation do.
        climb: rounds of those edits (>= 1). Each round after the first edits the B distinct
            designs of highest acquisition among the previous round's parents and edits, so a
            candidate can lie up to ``climb`` edits from the evaluated designs: a
            (μ + λ) hill-climb on the acquisition, which costs model predictions only.
    """

    #: the entries of a scored batch :meth:`train_step` learns from: the score the model fits, the real log R replayed
    learns_from = ("score", "log_reward")

    def __init__(self, trainer: GFlowNetTrainer, model: ScoreModel | None = None, *, acquisition: str = "ucb",
                 kappa: float = 0.1, xi: float = 0.0, steps: int = 20, oversample: int = 5, local: int = 5,
                 climb: int = 1):
        if acquisition not in ACQUISITIONS:
            raise ValueError(f"unknown acquisition {acquisition!r}; allowed: {', '.join(ACQUISITIONS)}")
        if not (isinstance(kappa, (int, float)) and kappa >= 0):
            raise ValueError(f"kappa must be a number >= 0, got {kappa!r}")
        if not (isinstance(xi, (int, float)) and xi >= 0):
            raise ValueError(f"xi must be a number >= 0, got {xi!r}")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps (N, generator steps per round) must be an int >= 1, got {steps!r}")
        if isinstance(oversample, bool) or not isinstance(oversample, int) or oversample < 1:
            raise ValueError(f"oversample must be an int >= 1 (M = oversample x B candidates, M >= B), "
                             f"got {oversample!r}")
        if isinstance(local, bool) or not isinstance(local, int) or local < 0:
            raise ValueError(f"local must be an int >= 0 (local x B edits of the best designs), got {local!r}")
        if isinstance(climb, bool) or not isinstance(climb, int) or climb < 1:
            raise ValueError(f"climb must be an int >= 1 (rounds of edits of the best designs), got {climb!r}")
        if not isinstance(trainer.replay, FullReplay):
            raise ValueError("ActiveGFlowNet needs a trainer that replays every evaluation: build it with "
                             "replay_kind='full' and replay >= 1")
        self.trainer, self.model = trainer, model if model is not None else GPScoreModel()
        self.acquisition, self.kappa, self.xi, self.steps, self.oversample = acquisition, kappa, xi, steps, oversample
        self.local, self.climb = local, climb
        self.evaluated: dict[str, tuple[RobotDesign, list[float]]] = {}   # key -> (design, its scores)
        self.score_to_log_r = (1.0, 0.0)         # log R ≈ a · score + b, from the latest real batch
        self.timings: dict[str, float] = {}
        self._fitted = False

    # -- what CoDesign reads --------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.trainer.batch_size

    @property
    def space(self):
        return self.trainer.space

    @property
    def policy(self):
        return self.trainer.policy

    @property
    def temperature(self) -> float:
        return self.trainer.temperature

    def env(self, batch_size: int | None = None):
        return self.trainer.env(batch_size)

    # -- the acquisition -------------------------------------------------------------------------
    @property
    def best_score(self) -> float:
        return max((sum(s) / len(s) for _, s in self.evaluated.values()), default=-math.inf)

    def acquire(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        """The acquisition ``[len(designs)]`` of each design, in score units (after a :meth:`learn`)."""
        mean, std = self.model.predict(list(designs))
        if self.acquisition == "ucb":
            return upper_confidence_bound(mean, std, kappa=self.kappa)
        return expected_improvement(mean, std, best=self.best_score, xi=self.xi)

    def proxy_log_reward(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        """The log-reward the generator learns from for designs nobody evaluated: the acquisition mapped to log R."""
        acq = self.acquire(designs)
        if self.acquisition == "ei":
            acq = acq + self.best_score
        a, b = self.score_to_log_r
        return a * acq + b

    # -- learning --------------------------------------------------------------------------------
    def learn(self, designs: Sequence[RobotDesign], scores: Sequence[float] | torch.Tensor,
              log_reward: Sequence[float] | torch.Tensor) -> dict[str, float]:
        """One round on a batch's real evaluations: remember them, refit the model, ``steps`` generator steps.

        Evaluations with a non-finite score or log R (failed ones) are left out. Returns the
        round's figures: the last step's loss, ``model_fit_s``, ``generator_s``, ``model_designs``
        (distinct designs so far) and the model's ``std_scale``.
        """
        scores = torch.as_tensor(scores, dtype=torch.float64).reshape(-1)
        log_reward = torch.as_tensor(log_reward, dtype=torch.float64).reshape(-1)
        if not len(designs) == len(scores) == len(log_reward):
            raise ValueError(f"learn got {len(designs)} designs, {len(scores)} scores and {len(log_reward)} log-rewards")
        ok = torch.isfinite(scores) & torch.isfinite(log_reward)
        kept = [d for d, good in zip(designs, ok.tolist()) if good]
        scores, log_reward = scores[ok], log_reward[ok]
        for d, s in zip(kept, scores.tolist()):
            self.evaluated.setdefault(d.key, (d, []))[1].append(s)
        if kept:
            self.trainer.replay.add_designs(kept, log_reward)
        if len(kept) >= 2 and float(scores.std()) > 0:
            a = float(((scores - scores.mean()) * (log_reward - log_reward.mean())).sum()
                      / (scores - scores.mean()).pow(2).sum())
            self.score_to_log_r = (a, float(log_reward.mean() - a * scores.mean()))
        return self._round()

    def train_step(self, trajectories: TensorDictBase, batch: TensorDictBase) -> dict[str, float]:
        """:meth:`learn` on a scored batch (``score``, ``log_reward``) of the designs ``trajectories`` end in;
        its figures and ``oversample_s``, the time :meth:`sample` took to draw and rank this batch."""
        designs = self.trainer.env(trajectories.shape[0]).terminal_designs(trajectories)
        figures = self.learn(designs, batch["score"], batch["log_reward"])
        # the oversampling that drew this batch, so that the row holds all of the round's overhead
        return {**figures, "oversample_s": self.timings.pop("oversample_s", 0.0)}

    def _fit(self) -> None:
        designs = [d for d, _ in self.evaluated.values()]
        if len(designs) >= 3:
            self.model.fit(designs, [sum(s) / len(s) for _, s in self.evaluated.values()])
            self._fitted = True

    def _round(self) -> dict[str, float]:
        start = time.perf_counter()
        self._fit()
        fit_s = time.perf_counter() - start
        if not self._fitted:
            return {"model_fit_s": fit_s, "generator_s": 0.0, "model_designs": float(len(self.evaluated))}
        start = time.perf_counter()
        metrics: dict[str, float] = {}
        for _ in range(self.steps):
            trajectories, designs = self.trainer.sample()
            metrics = self.trainer.train_step(trajectories, self.proxy_log_reward(designs), remember=False)
        generator_s = time.perf_counter() - start
        self.timings.update(model_fit_s=fit_s, generator_s=generator_s)
        return {**metrics, "model_fit_s": fit_s, "generator_s": generator_s,
                "model_designs": float(len(self.evaluated)), "std_scale": self.model.std_scale}

    # -- sampling --------------------------------------------------------------------------------
    def sample(self, batch_size: int | None = None, *, temperature: float | Any | None = None,
               epsilon: float | None = None, uniform: bool = False) -> tuple[TensorDictBase, list[RobotDesign]]:
        """B trajectories and designs: before the first fitted model (or with ``uniform``) the
        trainer's own draw; after, the B distinct not-yet-evaluated designs of highest acquisition
        among ``oversample`` × B drawn (topped up with the best of the rest when too few are new)."""
        B = batch_size or self.batch_size
        if uniform or not self._fitted:
            return self.trainer.sample(B, temperature=temperature, epsilon=epsilon, uniform=uniform)
        start = time.perf_counter()
        trajectories, designs = self.trainer.sample(self.oversample * B, temperature=temperature, epsilon=epsilon)
        drawn = len(designs)
        designs = designs + self._edits(self.local * B)
        with torch.no_grad():
            acq = self.acquire(designs).tolist()
        order = sorted(range(len(designs)), key=lambda i: -acq[i])
        chosen, seen = [], set()
        for i in order:                          # the new distinct designs first, best acquisition first
            if designs[i].key not in seen and designs[i].key not in self.evaluated:
                seen.add(designs[i].key)
                chosen.append(i)
        chosen = (chosen + [i for i in order if i not in chosen])[:B]
        trajectories = self._trajectories(trajectories, [designs[i] for i in chosen if i >= drawn])
        edited = iter(range(drawn, drawn + B))   # the chosen edits' rows follow the draws', in chosen order
        rows = [i if i < drawn else next(edited) for i in chosen]
        self.timings["oversample_s"] = time.perf_counter() - start
        return trajectories[torch.tensor(rows)], [designs[i] for i in chosen]

    def _edits(self, count: int) -> list[RobotDesign]:
        """``climb`` rounds of ``count`` random edits: the first of the B evaluated designs of highest
        model mean, each later one of the B distinct designs of highest acquisition so far."""
        if count == 0:
            return []
        known = [d for d, _ in self.evaluated.values()]
        with torch.no_grad():
            mean = self.model.predict(known)[0]
        parents = [known[i] for i in mean.argsort(descending=True)[: self.batch_size].tolist()]
        g = self.trainer.generator
        edits: list[RobotDesign] = []
        for round_ in range(self.climb):
            made = [random_edit(parents[int(torch.randint(len(parents), (1,), generator=g))], g) for _ in range(count)]
            edits += made
            if round_ + 1 < self.climb:          # the next round edits the best of parents and edits
                contenders = list({d.key: d for d in parents + made}.values())
                with torch.no_grad():
                    acq = self.acquire(contenders)
                parents = [contenders[i] for i in acq.argsort(descending=True)[: self.batch_size].tolist()]
        return edits

    def _trajectories(self, drawn: TensorDictBase, edits: list[RobotDesign]) -> TensorDictBase:
        """The draws' trajectories, followed by trajectories to ``edits`` drawn from P_B (the entries both have)."""
        if not edits:
            return drawn
        replay = self.trainer.replay
        made = replay.trajectories(edits, self.trainer.generator)
        steps = max(drawn.shape[1], made.shape[1])
        keys = [k for k in made.keys(True, True) if k in drawn.keys(True, True)]
        return torch.cat([pad_trajectories(drawn.select(*keys), steps), pad_trajectories(made.select(*keys), steps)], 0)

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The trainer's state and every evaluation (the model is refitted from them: it is deterministic)."""
        return {"trainer": self.trainer.state_dict(), "score_to_log_r": list(self.score_to_log_r),
                "evaluated": [(d.to_dict(), list(s)) for d, s in self.evaluated.values()], "fitted": self._fitted}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.trainer.load_state_dict(state["trainer"])
        self.score_to_log_r = tuple(state["score_to_log_r"])
        self.evaluated = {}
        for d, s in state["evaluated"]:
            design = RobotDesign.from_dict(d, self.space)
            self.evaluated[design.key] = (design, list(s))
        self._fitted = False
        if state["fitted"]:
            self._fit()


class ScoreFunctionRun(GFlowNetRun):
    """A search on any ``designs -> scores`` function: sample → score → learn, with the run's log and checkpoints.

    The learner is a :class:`GFlowNetTrainer` (learns ``train_step(trajectories, log R)``), an
    :class:`ActiveGFlowNet` (``learn(designs, scores, log R)``), or either with ``uniform=True``
    (random search: uniform designs, no learning). Every evaluation is kept in :attr:`history`.

    Args:
        learner: the generator.
        score: ``designs -> scores [B]`` (a noisy oracle, say).
        log_reward: ``scores [B] -> log R [B]`` (default: the scores themselves).
        uniform: random search.
        **kwargs: :class:`GFlowNetRun`'s arguments (``iterations``, ``schedules``, ...).
    """

    def __init__(self, learner: GFlowNetTrainer | ActiveGFlowNet, score: Callable[[list[RobotDesign]], Any], *,
                 log_reward: Callable[[torch.Tensor], torch.Tensor] | None = None, uniform: bool = False,
                 **kwargs: Any):
        super().__init__(learner, **kwargs)
        self.score, self.uniform = score, uniform
        self.log_reward = log_reward if log_reward is not None else (lambda s: s)
        self.history: list[tuple[RobotDesign, float]] = []

    def step(self) -> dict[str, float]:
        trajectories, designs = self.trainer.sample(uniform=self.uniform)
        scores = torch.as_tensor(self.score(designs), dtype=torch.float32).reshape(-1)
        log_r = torch.as_tensor(self.log_reward(scores), dtype=torch.float32).reshape(-1)
        if self.uniform:
            figures: dict[str, float] = {}
        elif isinstance(self.trainer, ActiveGFlowNet):
            figures = self.trainer.learn(designs, scores, log_r)
        else:
            figures = self.trainer.train_step(trajectories, log_r)
        self.step_schedules()
        self.history += list(zip(designs, scores.tolist()))
        return {**figures, "score_max": float(scores.max()), "best_so_far": max(s for _, s in self.history)}

    def extra_state(self) -> dict[str, Any]:
        return {"history": [(d.to_dict(), s) for d, s in self.history]}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.history = [(RobotDesign.from_dict(d, self.trainer.space), s) for d, s in state["history"]]
