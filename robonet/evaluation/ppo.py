"""Partial PPO training of one design: the learning curve that judges it.

Each candidate gets a fresh Gaussian MLP policy (:mod:`robonet.evaluation.networks`) trained on
the batched :class:`~robonet.envs.locomotion.LocomotionEnv` for a budget of timesteps. The update
uses TorchRL's :class:`~torchrl.objectives.ClipPPOLoss` and :class:`~torchrl.objectives.value.GAE`.
The collection loop calls the torch modules directly instead of going through a TensorDict actor:
with networks this small, one TensorDict actor call per step costs several times the network
itself. Both paths share the same parameters and the same distribution class, so the
log-probabilities the loss recomputes are the ones collected.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import time
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from robonet.core.config import bounded, check_bounds
from robonet.core.validate import is_real, is_whole
from robonet.envs.design import RobotDesign
from robonet.envs.locomotion import LocomotionEnv, LocomotionSettings
from robonet.envs.terrains import terrain_slug
from robonet.evaluation.networks import GaussianPolicy, ReturnScale, RunningNorm, critic_net, save_policy
from robonet.evaluation.result import EvaluationResult, check_deadline, final_figures

__all__ = ["PPOConfig", "PPOEvaluator"]


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of the inner PPO (defaults checked to learn on the Ant-v5 design, docs/evaluation.md).

    A recipe's ``evaluation.ppo`` section is this dataclass: every key is type-checked by the
    recipe loader, and a partial ``env`` mapping merges over :class:`LocomotionSettings`'
    defaults. Every field is part of :attr:`PPOEvaluator.tag`, the archive's cache key.

    Args:
        num_envs: envs collected in parallel; one batch is ``num_envs × steps_per_env`` frames.
        steps_per_env: steps per env and batch (GAE bootstraps the short segments).
        epochs: passes over each batch.
        minibatch_size: frames per gradient step.
        lr: Adam's learning rate, constant: annealing it to zero over the budget would flatten
            the end of the curve and hide the slope the rate reward reads.
        gamma: discount.
        gae_lambda: GAE's λ.
        clip_epsilon: PPO's ratio clip.
        entropy_coeff: weight of the entropy bonus.
        critic_coeff: weight of the (l2) critic loss.
        max_grad_norm: gradient-norm clip.
        hidden: widths of the policy's and the critic's tanh hidden layers.
        init_log_std: the policy's initial log standard deviation.
        normalize_obs: standardise observations by running statistics (kept in the policy).
        normalize_reward: divide rewards by a running std of the return, for the update only.
        obs_clip: standardised observations are clipped to ``[-obs_clip, obs_clip]``.
        max_step_reward: a per-step reward beyond this in size (1 km/s of forward speed) can
            only come from physics that blew up, so it fails the evaluation instead of entering
            the curve.
        final_window: share of the budget that ``final_return`` / ``final_distance`` average over.
        env: the task (:class:`LocomotionSettings`, or a partial mapping over its defaults).
    """

    num_envs: int = bounded(32, ge=1)
    steps_per_env: int = bounded(64, ge=1)
    epochs: int = bounded(10, ge=1)
    minibatch_size: int = bounded(512, ge=1)
    lr: float = bounded(1e-3, gt=0)
    gamma: float = bounded(0.99, gt=0, le=1)
    gae_lambda: float = bounded(0.95, gt=0, le=1)
    clip_epsilon: float = bounded(0.2, gt=0)
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -1.0
    normalize_obs: bool = True
    normalize_reward: bool = True
    obs_clip: float = 10.0
    max_step_reward: float = 1000.0
    final_window: float = bounded(0.1, gt=0, le=1)
    env: LocomotionSettings = field(default_factory=LocomotionSettings)

    def __post_init__(self):
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            v, tp = getattr(self, f.name), hints[f.name]
            if tp is int and not is_whole(v):
                raise ValueError(f"PPOConfig.{f.name} must be an int, got {v!r}")
            if tp is int:
                object.__setattr__(self, f.name, int(v))
            if tp is float:
                if not is_real(v) or not math.isfinite(v):
                    raise ValueError(f"PPOConfig.{f.name} must be a finite number, got {v!r}")
                object.__setattr__(self, f.name, float(v))
            if tp is bool and not isinstance(v, bool):
                raise ValueError(f"PPOConfig.{f.name} must be true or false, got {v!r}")
        check_bounds(self, "PPOConfig")   # the bounds the recipe loader checks too
        hidden = self.hidden
        if isinstance(hidden, (str, bytes)) or not isinstance(hidden, (list, tuple)) or not all(
                isinstance(h, numbers.Integral) and not isinstance(h, bool) and h >= 1 for h in hidden):
            raise ValueError(f"PPOConfig.hidden must be a list of positive ints, got {hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))
        if isinstance(self.env, Mapping):
            object.__setattr__(self, "env", LocomotionSettings.from_dict(self.env))
        elif not isinstance(self.env, LocomotionSettings):
            raise ValueError(f"PPOConfig.env must be a LocomotionSettings or a mapping of its fields, "
                             f"got {self.env!r}")

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.steps_per_env

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values; what :attr:`PPOEvaluator.tag` hashes and a policy file records."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {**out, "hidden": list(self.hidden), "env": self.env.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PPOConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown PPOConfig fields {unknown}; allowed: {sorted(names)}")
        return cls(**d)


class PPOEvaluator:
    """Score a design by the learning curve of a fresh PPO policy trained for ``budget`` timesteps.

    ``evaluator(design, terrain, budget, seed) -> EvaluationResult``. Picklable (a config and
    flags), so the :class:`~robonet.evaluation.pool.EvaluationPool` can ship it to workers.
    A design without actuators is scored by one episode per env of standing still, untrained.

    Args:
        config: the hyperparameters: a :class:`PPOConfig`, a mapping of its fields, or ``None``
            for the defaults.
        keep_policy: put the trained weights (state dicts of the policy, normaliser and critic)
            in ``result.policy_state``.
        progress: called after every batch with the curve so far (a dict of its fields).
        torch_threads: torch threads during training (restored afterwards; ``None`` leaves
            torch's setting). With 64-unit layers, more threads only fight each other and the
            physics for cores.
        policy_dir: also save the weights there, in the worker, as
            ``<design hash>-<terrain>-<budget>-s<seed>.pt`` (:func:`~robonet.evaluation.networks.save_policy`;
            the path is ``policy_state["path"]``).
        **overrides: :class:`PPOConfig` fields to change in ``config``.
    """

    def __init__(self, config: PPOConfig | Mapping[str, Any] | None = None, *, keep_policy: bool = False,
                 progress: Callable[[dict[str, Any]], None] | None = None, torch_threads: int | None = 1,
                 policy_dir: str | None = None, **overrides: Any):
        if config is None:
            config = PPOConfig(**overrides)
        elif isinstance(config, Mapping):
            config = PPOConfig.from_dict({**config, **overrides})
        elif isinstance(config, PPOConfig):
            config = dataclasses.replace(config, **overrides) if overrides else config
        else:
            raise TypeError(f"config must be a PPOConfig, a dict or None, got {type(config).__name__}")
        if torch_threads is not None and (not is_whole(torch_threads)
                                          or torch_threads < 1):
            raise ValueError(f"torch_threads must be a positive int or None, got {torch_threads!r}")
        self.config, self.keep_policy, self.progress = config, keep_policy, progress
        self.torch_threads, self.policy_dir = torch_threads, None if policy_dir is None else str(policy_dir)

    @property
    def tag(self) -> str:
        """Names this configuration in the archive's cache key: a change of hyperparameters is a cache miss."""
        text = json.dumps(self.config.to_dict(), sort_keys=True)
        return "ppo-" + hashlib.sha1(text.encode()).hexdigest()[:12]

    def __repr__(self) -> str:
        return f"PPOEvaluator({self.config}, keep_policy={self.keep_policy})"

    def __call__(self, design: RobotDesign | str, terrain: str = "flat", budget: int = 100_000,
                 seed: int = 0) -> EvaluationResult:
        if isinstance(design, str):
            design = RobotDesign.from_json(design)
        if not isinstance(design, RobotDesign):
            raise TypeError(f"design must be a RobotDesign or its JSON, got {type(design).__name__}")
        if not is_whole(budget) or budget < 1:
            raise ValueError(f"budget must be a positive number of timesteps, got {budget!r}")
        budget, seed = int(budget), int(seed)
        result = EvaluationResult(design.key, design.to_json(), str(terrain), budget, seed, evaluator=self.tag)
        result, run = run_evaluation(result, lambda: _Run(self.config, design, terrain, budget, seed), seed,
                                     self.torch_threads, self.progress)
        if run is None:
            return result
        if result.ok and run.trainable and (self.keep_policy or self.policy_dir is not None):
            state = run.policy_state()
            if self.policy_dir is not None:
                # Written where the worker runs, so the weights outlive a crash of the parent.
                state["path"] = str(save_policy(self.policy_path(result), state, result))
            if self.keep_policy:
                result.policy_state = state
        return result

    def policy_path(self, result: EvaluationResult) -> str | None:
        """Where ``policy_dir`` keeps the weights of ``result`` (also for a result served from the archive)."""
        if self.policy_dir is None:
            return None
        name = hashlib.sha1(result.design_json.encode()).hexdigest()[:12]
        return os.path.join(self.policy_dir, f"{name}-{terrain_slug(result.terrain)}-{result.budget}-s{result.seed}.pt")


def run_evaluation(result: EvaluationResult, make_run: Callable[[], _Run], seed: int, torch_threads: int | None,
                   progress: Callable[[dict[str, Any]], None] | None = None) -> tuple[EvaluationResult, _Run | None]:
    """Build a training run, train it under ``seed`` and put its curve into ``result``.

    Any exception is a failed result with the partial curve (and ``None`` for the run): a design
    that breaks the physics or the networks is a result, never a crash. The caller's torch
    threads and random state are left as they were; the run is closed either way.
    """
    start = time.perf_counter()
    threads = torch.get_num_threads()
    run = None
    try:
        if torch_threads is not None:  # tiny matmuls: extra threads only add contention
            torch.set_num_threads(torch_threads)
        run = make_run()
        with torch.random.fork_rng(devices=[]):  # reproducible under a seed, without touching the caller's RNG
            torch.manual_seed(seed)
            run.train(progress) if run.trainable else run.stand_still()
    except Exception as exc:  # noqa: BLE001 - a failed design is a result, with its partial curve
        curve = {} if run is None else run.curve_fields()
        failed = dataclasses.replace(result, **curve).failed(f"{type(exc).__name__}: {exc}")
        failed.wall_s = time.perf_counter() - start
        return failed, None
    finally:
        torch.set_num_threads(threads)
        if run is not None:
            run.close()
    return dataclasses.replace(result, **run.curve_fields(), wall_s=time.perf_counter() - start).check_finite(), run


def adam(parameters, lr: float) -> torch.optim.Adam:
    """The PPO runs' Adam, stepping every tensor in one ``foreach`` pass.

    On the CPU torch defaults to a Python loop over the tensors; the ``foreach`` kernels give the
    same numbers to the last bit (``tests/test_ppo.py`` checks it) at about half the time a step for
    the graph model's 29 tensors. The ``fused`` kernel is faster still but rounds differently.
    """
    return torch.optim.Adam(parameters, lr=lr, eps=1e-5, foreach=True)


class _Run:
    """One training run: the env, the networks, the loss and the curve being recorded."""

    def __init__(self, config: PPOConfig, design: RobotDesign, terrain: str, budget: int, seed: int):
        self.cfg, self.budget = config, budget
        self.points: list[tuple[float, float, float, int]] = []
        self.spent = 0
        self.env = LocomotionEnv(design, terrain, config.num_envs, seed=seed, settings=config.env)
        self.obs_dim, self.action_dim = int(self.env.obs_dim), int(self.env.action_dim)
        self.trainable = self.action_dim > 0

    # -- bookkeeping --------------------------------------------------------------------------
    def curve_fields(self) -> dict[str, Any]:
        ts, rets, dists, eps = (list(v) for v in zip(*self.points)) if self.points else ([], [], [], [])
        final_ret, final_dist = final_figures(ts, rets, dists, eps, self.budget, self.cfg.final_window)
        return dict(timesteps=ts, returns=rets, distances=dists, episodes=eps, final_return=final_ret,
                    final_distance=final_dist, timesteps_spent=self.spent)

    def _record(self, returns: list[float], distances: list[float]) -> None:
        if returns:
            self.points.append((float(self.spent), sum(returns) / len(returns), sum(distances) / len(distances),
                                len(returns)))

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            try:
                close()
            except Exception:  # noqa: BLE001 - closing must not hide the evaluation's own outcome
                pass

    # -- a design that cannot act --------------------------------------------------------------
    def stand_still(self) -> None:
        """One episode per env with no actions: the score of a design that has nothing to train."""
        td = self.env.reset()
        n = self.cfg.num_envs
        ep_ret, finished = torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.bool)
        returns, distances = [], []
        for _ in range(self.cfg.env.max_episode_steps):
            td.set("action", torch.zeros(n, 0))
            out, td = self.env.step_and_maybe_reset(td)
            nxt = out["next"]
            ep_ret += torch.where(finished, 0.0, nxt["reward"].reshape(n).double())
            self.spent += int((~finished).sum())
            done = nxt["done"].reshape(n) & ~finished
            returns += ep_ret[done].tolist()
            distances += nxt["forward_distance"].reshape(n)[done].double().tolist()
            finished |= done
            if bool(finished.all()):
                break
        if not bool(finished.all()):  # still standing at the limit (no truncation flag): count it as ended
            returns += ep_ret[~finished].tolist()
            distances += nxt["forward_distance"].reshape(n)[~finished].double().tolist()
        self._record(returns, distances)

    # -- PPO --------------------------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.cfg
        self.norm = RunningNorm(self.obs_dim, cfg.obs_clip) if cfg.normalize_obs else None
        self.policy = GaussianPolicy(self.obs_dim, self.action_dim, cfg.hidden, cfg.init_log_std)
        self.critic_net = critic_net(self.obs_dim, cfg.hidden)
        actor = ProbabilisticActor(TensorDictModule(self.policy, ["observation"], ["loc", "scale"]),
                                   in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                                   return_log_prob=True)
        critic = ValueOperator(self.critic_net, in_keys=["observation"])
        self.loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
                                functional=False)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None, average_gae=False)
        self.optim = adam(self.loss.parameters(), cfg.lr)
        self.reward_scale = ReturnScale(cfg.num_envs, cfg.gamma) if cfg.normalize_reward else None

    def _normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return obs if self.norm is None else self.norm(obs)

    def train(self, progress: Callable[[dict[str, Any]], None] | None) -> None:
        cfg, n = self.cfg, self.cfg.num_envs
        self._build()
        td = self.env.reset()
        ep_ret = torch.zeros(n, dtype=torch.float64)
        while self.spent < self.budget:
            steps = min(cfg.steps_per_env, math.ceil((self.budget - self.spent) / n))
            batch, td, returns, distances = self._collect(td, steps, ep_ret)
            self._record(returns, distances)
            self._update(batch)
            if progress is not None:
                progress(self.curve_fields())
            check_deadline()
        if not self.points:  # no episode ended within the budget: score the unfinished ones so far
            self._record(ep_ret.tolist(), td["forward_distance"].reshape(n).double().tolist())

    @torch.no_grad()
    def _collect(self, td: TensorDict, steps: int, ep_ret: torch.Tensor):
        n, obs_dim = self.cfg.num_envs, self.obs_dim
        obs_b = torch.empty(steps, n, obs_dim)
        next_b = torch.empty(steps, n, obs_dim)
        act_b = torch.empty(steps, n, self.action_dim)
        logp_b, rew_b = torch.empty(steps, n), torch.empty(steps, n)
        done_b, term_b = torch.empty(steps, n, dtype=torch.bool), torch.empty(steps, n, dtype=torch.bool)
        returns, distances, raw_max = [], [], 0.0
        for t in range(steps):
            raw = td["observation"]
            obs = self._normalize(raw)
            loc, scale = self.policy(obs)
            dist = IndependentNormal(loc, scale)
            action = dist.sample()
            td.set("action", action.clamp(-1.0, 1.0))
            out, td = self.env.step_and_maybe_reset(td)
            self.spent += n
            nxt = out["next"]
            reward = nxt["reward"].reshape(n)
            done, term = nxt["done"].reshape(n), nxt["terminated"].reshape(n)
            obs_b[t], next_b[t], act_b[t], logp_b[t] = obs, self._normalize(nxt["observation"]), action, \
                dist.log_prob(action)
            raw_max = max(raw_max, float(reward.abs().max()))
            rew_b[t] = reward if self.reward_scale is None else self.reward_scale(reward, done)
            done_b[t], term_b[t] = done, term
            if self.norm is not None:
                self.norm.update(raw)
            ep_ret += reward.double()
            if bool(done.any()):
                returns += ep_ret[done].tolist()
                distances += nxt["forward_distance"].reshape(n)[done].double().tolist()
                ep_ret[done] = 0.0
        self._check_physics((("observation", obs_b), ("next observation", next_b), ("reward", rew_b)), raw_max)
        batch = TensorDict({
            "observation": obs_b, "action": act_b, "action_log_prob": logp_b,
            "next": {"observation": next_b, "reward": rew_b.unsqueeze(-1), "done": done_b.unsqueeze(-1),
                     "terminated": term_b.unsqueeze(-1)},
        }, batch_size=[steps, n]).transpose(0, 1)  # GAE wants time last: [num_envs, steps]
        return batch, td, returns, distances

    def _check_physics(self, tensors, raw_max: float) -> None:
        """A batch from physics that blew up fails the evaluation instead of entering the curve."""
        for name, x in tensors:
            if not bool(torch.isfinite(x).all()):
                raise FloatingPointError(f"non-finite {name} from the physics by timestep {self.spent}")
        if self.env.blowups:
            raise FloatingPointError(f"the physics blew up: {self.env.blowups} episode(s) diverged by timestep "
                                     f"{self.spent} (the env ended them without reward)")
        if raw_max > self.cfg.max_step_reward:
            raise FloatingPointError(f"the physics blew up: a step reward of {raw_max:.3g} by timestep {self.spent} "
                                     f"is beyond max_step_reward={self.cfg.max_step_reward:g}")

    def _update(self, batch: TensorDict) -> None:
        with torch.no_grad():
            values = self.critic_net(torch.stack([batch["observation"], batch["next", "observation"]]))
            batch.set("state_value", values[0])
            batch.set(("next", "state_value"), values[1])
            self.gae(batch)
        # The advantages and value targets are in: the loss reads no "next" entry, so minibatches skip them.
        self._optimise(batch.exclude("next").reshape(-1), self.loss.parameters())

    def _optimise(self, flat: TensorDict, parameters) -> None:
        """``epochs`` passes of clipped-PPO minibatch steps over one batch of frames."""
        cfg, parameters = self.cfg, list(parameters)
        for _ in range(cfg.epochs):
            for idx in torch.randperm(flat.shape[0]).split(cfg.minibatch_size):
                out = self.loss(self._minibatch(flat, idx))
                loss = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                if not bool(torch.isfinite(loss)):
                    raise FloatingPointError(f"non-finite PPO loss after {self.spent} timesteps")
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(parameters, cfg.max_grad_norm, foreach=True)
                self.optim.step()

    def _minibatch(self, flat: TensorDict, idx: torch.Tensor) -> TensorDict:
        """The frames ``idx`` of a batch, as the loss reads them."""
        return flat[idx]

    def policy_state(self) -> dict[str, Any]:
        """What it takes to run or resume the policy: weights, normaliser, dims and the config."""
        return {"policy": self.policy.state_dict(), "critic": self.critic_net.state_dict(),
                "obs_norm": None if self.norm is None else self.norm.state_dict(), "obs_dim": self.obs_dim,
                "action_dim": self.action_dim, "config": self.cfg.to_dict()}
