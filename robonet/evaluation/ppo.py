"""Partial PPO training of one design: the learning curve that judges it.

Each candidate gets a fresh Gaussian MLP policy trained on the batched
:class:`~robonet.envs.locomotion.LocomotionEnv` for a budget of timesteps. The update uses
TorchRL's :class:`~torchrl.objectives.ClipPPOLoss` and :class:`~torchrl.objectives.value.GAE`; the
collection loop calls the plain torch modules directly instead of going through a TensorDict
actor, because with one small MLP per step the TensorDict call costs several times the network
itself (``/work/shared/notes/mujoco-and-codesign.md``, "Where PPO's time goes"). Both paths share
the same parameters and the same distribution class, so the log-probabilities agree.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from robonet.envs.design import RobotDesign
from robonet.evaluation.result import EvaluationResult, check_deadline, final_figures

# The paper's reading of Ant-v5 (DESIGN.md, "Physics tasks"): healthy reward 0.5, no control cost.
DEFAULT_ENV = {"max_episode_steps": 1000, "healthy_reward": 0.5, "forward_reward_weight": 1.0, "ctrl_cost_weight": 0.0,
               "contact_cost_weight": 0.0, "integrator": "RK4", "reset_noise_scale": 0.1}


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of the inner PPO (defaults checked to learn on the Ant-v5 design, docs/evaluation.md).

    One batch is ``num_envs × steps_per_env`` frames; each batch is used for ``epochs`` passes in
    minibatches of ``minibatch_size``. The learning rate is constant: annealing it to zero over
    the budget would flatten the end of the curve and hide the slope the rate reward reads.
    ``env`` holds the :class:`LocomotionEnv` keyword arguments (reward terms, episode length).
    A per-step reward beyond ``max_step_reward`` in size (1 km/s of forward speed) can only come
    from physics that blew up, so it fails the evaluation instead of entering the curve.
    """

    num_envs: int = 32
    steps_per_env: int = 64
    epochs: int = 10
    minibatch_size: int = 512
    lr: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -1.0
    normalize_obs: bool = True
    normalize_reward: bool = True
    obs_clip: float = 10.0
    max_step_reward: float = 1000.0
    final_window: float = 0.1
    env: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_ENV))

    def __post_init__(self):
        for name in ("num_envs", "steps_per_env", "epochs", "minibatch_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PPOConfig.{name} must be a positive int, got {v!r}")
        for name, lo, hi in (("gamma", 0, 1), ("gae_lambda", 0, 1), ("final_window", 0, 1)):
            v = getattr(self, name)
            if not lo < v <= hi:
                raise ValueError(f"PPOConfig.{name} must lie in ({lo}, {hi}], got {v!r}")
        if not self.lr > 0 or not self.clip_epsilon > 0:
            raise ValueError(f"PPOConfig lr and clip_epsilon must be positive, got {self.lr!r}, {self.clip_epsilon!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        object.__setattr__(self, "env", {**DEFAULT_ENV, **dict(self.env)})

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.steps_per_env

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "hidden": list(self.hidden)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown PPOConfig fields {unknown}; allowed: {sorted(names)}")
        return cls(**d)


class RunningNorm(nn.Module):
    """Observation standardisation with running statistics (Chan's parallel update, float64 buffers).

    It lives inside the policy module, so the saved weights carry the statistics they were trained with.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(torch.float64)
        n = x.shape[0]
        mean, var = x.mean(0), x.var(0, unbiased=False)
        delta, total = mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + var * n + delta.square() * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.eps)
        return z.clamp(-self.clip, self.clip)


class GaussianPolicy(nn.Module):
    """``obs -> (loc, scale)``: an MLP mean and a state-independent log standard deviation."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], init_log_std: float):
        super().__init__()
        self.mean = MLP(in_features=obs_dim, out_features=action_dim, num_cells=list(hidden), activation_class=nn.Tanh)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(init_log_std)))
        last = self.mean[-1]
        nn.init.orthogonal_(last.weight, 0.01)  # near-zero initial actions: the robot starts by standing
        nn.init.zeros_(last.bias)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(obs)
        return loc, self.log_std.exp().expand_as(loc)


class DeterministicPolicy(nn.Module):
    """``raw observation -> action in [-1, 1]``: the trained mean, for replay, rendering and evaluation."""

    def __init__(self, policy: GaussianPolicy, norm: RunningNorm | None):
        super().__init__()
        self.policy, self.norm = policy, norm

    @torch.no_grad()
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        loc, _ = self.policy(obs if self.norm is None else self.norm(obs))
        return loc.clamp(-1.0, 1.0)


def policy_from_state(state: dict[str, Any]) -> DeterministicPolicy:
    """Rebuild the trained policy from ``EvaluationResult.policy_state`` (or a saved ``policy.pt``)."""
    missing = sorted({"policy", "obs_norm", "obs_dim", "action_dim", "config"} - set(state))
    if missing:
        raise ValueError(f"policy state lacks {missing}; expected the policy_state of a PPOEvaluator result")
    cfg = PPOConfig.from_dict(state["config"])
    policy = GaussianPolicy(state["obs_dim"], state["action_dim"], cfg.hidden, cfg.init_log_std)
    policy.load_state_dict(state["policy"])
    norm = None
    if state["obs_norm"] is not None:
        norm = RunningNorm(state["obs_dim"], cfg.obs_clip)
        norm.load_state_dict(state["obs_norm"])
    return DeterministicPolicy(policy, norm).eval()


def _critic_net(obs_dim: int, hidden: tuple[int, ...]) -> nn.Module:
    net = MLP(in_features=obs_dim, out_features=1, num_cells=list(hidden), activation_class=nn.Tanh)
    nn.init.orthogonal_(net[-1].weight, 1.0)
    nn.init.zeros_(net[-1].bias)
    return net


class _ReturnScale:
    """Divides rewards by a running std of the discounted return (what gym's NormalizeReward does)."""

    def __init__(self, num_envs: int, gamma: float):
        self.gamma, self.ret = gamma, torch.zeros(num_envs, dtype=torch.float64)
        self.stats = RunningNorm(1)

    def __call__(self, reward: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        self.ret = self.ret * self.gamma + reward.to(torch.float64)
        self.stats.update(self.ret.unsqueeze(-1))
        self.ret = torch.where(done, torch.zeros_like(self.ret), self.ret)
        return reward / math.sqrt(float(self.stats.var) + 1e-8)


def baseline_figures(design: RobotDesign, terrain: str = "flat", policy: str = "random", episodes: int = 64,
                     seed: int = 0, num_envs: int = 16, env: dict[str, Any] | None = None) -> dict[str, float]:
    """Mean return, forward distance (with its standard error) and length of ``episodes`` episodes of a
    trivial policy: ``"random"`` (uniform actions in [-1, 1]) or ``"zero"`` (stand still). The floor a
    trained policy must clear.
    """
    from robonet.envs.locomotion import LocomotionEnv

    if policy not in ("random", "zero"):
        raise ValueError(f"baseline policy {policy!r} is not allowed; use 'random' or 'zero'")
    e = LocomotionEnv(design, terrain, num_envs, seed=seed, **{**DEFAULT_ENV, **(env or {})})
    gen = torch.Generator().manual_seed(seed)
    td, ret, length = e.reset(), torch.zeros(num_envs, dtype=torch.float64), torch.zeros(num_envs)
    rets, dists, lengths = [], [], []
    while len(rets) < episodes:
        action = torch.zeros(num_envs, e.action_dim)
        if policy == "random":
            action = torch.rand(num_envs, e.action_dim, generator=gen) * 2 - 1
        td.set("action", action)
        out, td = e.step_and_maybe_reset(td)
        done = out["next", "done"].reshape(num_envs)
        ret += out["next", "reward"].reshape(num_envs).double()
        length += 1
        rets += ret[done].tolist()
        dists += out["next", "forward_distance"].reshape(num_envs)[done].double().tolist()
        lengths += length[done].tolist()
        ret[done], length[done] = 0.0, 0.0
    e.close()
    n = len(dists)
    mean_d = sum(dists) / n
    se_d = math.sqrt(sum((d - mean_d) ** 2 for d in dists) / max(n - 1, 1) / n)
    return {"episodes": n, "return": sum(rets) / n, "distance": mean_d, "distance_se": se_d,
            "length": sum(lengths) / n}


class PPOEvaluator:
    """Score a design by the learning curve of a fresh PPO policy trained for ``budget`` timesteps.

    ``evaluator(design, terrain, budget, seed) -> EvaluationResult``. Picklable (a config and
    flags), so the :class:`~robonet.evaluation.pool.EvaluationPool` can ship it to workers.
    ``keep_policy`` puts the trained weights (state dicts of the policy, normaliser and critic) in
    ``result.policy_state``; ``progress(curve)`` is called after every batch with the curve so far (a dict of its fields).
    ``policy_dir`` also saves them there, in the worker, as ``<design hash>-<terrain>-<budget>-s<seed>.pt``
    (``policy_state["path"]``). Training runs on ``torch_threads`` threads (restored afterwards; None leaves torch's setting):
    with 64-unit layers, more threads only fight each other and the physics for cores.
    A design without actuators is scored by one episode per env of standing still, untrained.
    """

    def __init__(self, config: PPOConfig | dict[str, Any] | None = None, *, keep_policy: bool = False,
                 progress: Callable[[dict[str, Any]], None] | None = None, torch_threads: int | None = 1,
                 policy_dir: str | None = None, **overrides: Any):
        if config is None:
            config = PPOConfig(**overrides)
        elif isinstance(config, dict):
            config = PPOConfig.from_dict({**config, **overrides})
        elif isinstance(config, PPOConfig):
            config = dataclasses.replace(config, **overrides) if overrides else config
        else:
            raise TypeError(f"config must be a PPOConfig, a dict or None, got {type(config).__name__}")
        if torch_threads is not None and (isinstance(torch_threads, bool) or not isinstance(torch_threads, int)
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
        if isinstance(budget, bool) or not isinstance(budget, numbers.Integral) or budget < 1:
            raise ValueError(f"budget must be a positive number of timesteps, got {budget!r}")
        budget, seed = int(budget), int(seed)
        result = EvaluationResult(design.key, design.to_json(), str(terrain), budget, seed, evaluator=self.tag)
        start = time.perf_counter()
        threads = torch.get_num_threads()
        run = None
        try:
            if self.torch_threads is not None:  # tiny matmuls: extra threads only add contention
                torch.set_num_threads(self.torch_threads)
            run = _Run(self.config, design, terrain, budget, seed)
            with torch.random.fork_rng(devices=[]):  # reproducible under a seed, without touching the caller's RNG
                torch.manual_seed(seed)
                run.train(self.progress) if run.trainable else run.stand_still()
        except Exception as exc:  # noqa: BLE001 - a failed design is a result, with its partial curve
            curve = {} if run is None else run.curve_fields()
            result = dataclasses.replace(result, **curve).failed(f"{type(exc).__name__}: {exc}")
            result.wall_s = time.perf_counter() - start
            return result
        finally:
            torch.set_num_threads(threads)
            if run is not None:
                run.close()
        result = dataclasses.replace(result, **run.curve_fields(), wall_s=time.perf_counter() - start).check_finite()
        if result.ok and run.trainable and (self.keep_policy or self.policy_dir is not None):
            state = run.policy_state()
            if self.policy_dir is not None:
                state["path"] = self._save(state, result)
            if self.keep_policy:
                result.policy_state = state
        return result

    def policy_path(self, result: EvaluationResult) -> str | None:
        """Where ``policy_dir`` keeps the weights of ``result`` (also for a result served from the archive)."""
        if self.policy_dir is None:
            return None
        name = hashlib.sha1(result.design_json.encode()).hexdigest()[:12]
        return os.path.join(self.policy_dir, f"{name}-{result.terrain}-{result.budget}-s{result.seed}.pt")

    def _save(self, state: dict[str, Any], result: EvaluationResult) -> str:
        """Write the weights where the worker runs, so they outlive a crash of the parent; returns the path."""
        from pathlib import Path

        path = Path(self.policy_path(result))
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save({**state, "design_json": result.design_json, "terrain": result.terrain, "seed": result.seed,
                    "timesteps": result.timesteps_spent}, tmp)
        tmp.replace(path)  # atomic: a reader never sees half a file
        return str(path)

    evaluate = __call__


class _Run:
    """One training run: the env, the networks, the loss and the curve being recorded."""

    def __init__(self, config: PPOConfig, design: RobotDesign, terrain: str, budget: int, seed: int):
        from robonet.envs.locomotion import LocomotionEnv

        self.cfg, self.budget = config, budget
        self.points: list[tuple[float, float, float, int]] = []
        self.spent = 0
        self.env = LocomotionEnv(design, terrain, config.num_envs, seed=seed, **config.env)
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
        for _ in range(int(self.cfg.env["max_episode_steps"])):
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
        self.critic_net = _critic_net(self.obs_dim, cfg.hidden)
        actor = ProbabilisticActor(TensorDictModule(self.policy, ["observation"], ["loc", "scale"]),
                                   in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                                   return_log_prob=True)
        critic = ValueOperator(self.critic_net, in_keys=["observation"])
        self.loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                                critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
                                functional=False)
        self.gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None, average_gae=False)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr, eps=1e-5)
        self.reward_scale = _ReturnScale(cfg.num_envs, cfg.gamma) if cfg.normalize_reward else None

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
        for name, x in (("observation", obs_b), ("next observation", next_b), ("reward", rew_b)):
            if not bool(torch.isfinite(x).all()):
                raise FloatingPointError(f"non-finite {name} from the physics by timestep {self.spent}")
        if self.env.blowups:
            raise FloatingPointError(f"the physics blew up: {self.env.blowups} episode(s) diverged by timestep "
                                     f"{self.spent} (the env ended them without reward)")
        if raw_max > self.cfg.max_step_reward:
            raise FloatingPointError(f"the physics blew up: a step reward of {raw_max:.3g} by timestep {self.spent} "
                                     f"is beyond max_step_reward={self.cfg.max_step_reward:g}")
        batch = TensorDict({
            "observation": obs_b, "action": act_b, "action_log_prob": logp_b,
            "next": {"observation": next_b, "reward": rew_b.unsqueeze(-1), "done": done_b.unsqueeze(-1),
                     "terminated": term_b.unsqueeze(-1)},
        }, batch_size=[steps, n]).transpose(0, 1)  # GAE wants time last: [num_envs, steps]
        return batch, td, returns, distances

    def _update(self, batch: TensorDict) -> None:
        cfg = self.cfg
        with torch.no_grad():
            values = self.critic_net(torch.stack([batch["observation"], batch["next", "observation"]]))
            batch.set("state_value", values[0])
            batch.set(("next", "state_value"), values[1])
            self.gae(batch)
        flat = batch.reshape(-1)
        size = flat.shape[0]
        for _ in range(cfg.epochs):
            for idx in torch.randperm(size).split(cfg.minibatch_size):
                out = self.loss(flat[idx])
                loss = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                if not bool(torch.isfinite(loss)):
                    raise FloatingPointError(f"non-finite PPO loss after {self.spent} timesteps")
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.loss.parameters(), cfg.max_grad_norm)
                self.optim.step()

    def policy_state(self) -> dict[str, Any]:
        """What it takes to run or resume the policy: weights, normaliser, dims and the config."""
        return {"policy": self.policy.state_dict(), "critic": self.critic_net.state_dict(),
                "obs_norm": None if self.norm is None else self.norm.state_dict(), "obs_dim": self.obs_dim,
                "action_dim": self.action_dim, "config": self.cfg.to_dict()}
