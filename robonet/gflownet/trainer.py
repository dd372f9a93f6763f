"""The GFlowNet training loop: sample designs, score them, one Trajectory Balance step; log and checkpoint."""

from __future__ import annotations

import csv
import math
import random
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from robonet.envs.design import RobotDesign
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.loss import TrajectoryBalanceLoss
from robonet.gflownet.policy import ExplorationHead, GraphPolicy, make_actor

LogReward = Callable[[list[RobotDesign]], torch.Tensor]


class GFlowNetTrainer:
    """Trains a :class:`GraphPolicy` with Trajectory Balance on rewards of terminal designs.

    ``reward_fn(designs) -> Tensor[B]`` returns **log**-rewards (any callable: the co-design loop
    wraps PPO evaluation and reward transforms into one). Sampling uses ``temperature`` (a float, or
    an object with a float ``.value``, e.g. a schedule) and ε-uniform mixing; the loss always uses
    the model's own log-probabilities. Every object in ``schedules`` is ``.step()``-ed once per
    iteration and checkpointed through its ``state_dict()``.

    With ``init_log_z="batch"``, the first step sets log Z to the value that minimises the first
    batch's loss, so an unknown reward scale does not cost thousands of log Z steps.
    One iteration = :meth:`sample` + ``reward_fn`` + :meth:`train_step`; :meth:`run` loops them with
    a CSV log (``out_dir/metrics.csv``), checkpoints (``out_dir/checkpoint.pt``) and a progress bar.
    Runs are deterministic under ``seed`` (the policy's initialisation is the caller's to seed).
    ``uniform=True`` samples uniformly over legal actions and takes no step (random search).
    """

    def __init__(self, env: DesignEnv, policy: GraphPolicy, reward_fn: LogReward, *, batch_size: int = 32,
                 lr: float = 1e-3, lr_log_z: float = 0.1, temperature: float | Any = 1.0, epsilon: float = 0.0,
                 schedules: Sequence[Any] = (), seed: int = 0, init_log_z: str | None = "batch",
                 grad_clip: float | None = 10.0, out_dir: str | Path | None = None, checkpoint_every: int = 0,
                 batch_metrics: Callable[[list[RobotDesign], torch.Tensor], dict[str, float]] | None = None,
                 logger: Any = None, progress: bool = False, uniform: bool = False):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if checkpoint_every and out_dir is None:
            raise ValueError(f"checkpoint_every={checkpoint_every} needs an out_dir to write checkpoints to")
        if init_log_z not in ("batch", None):
            raise ValueError(f"init_log_z must be 'batch' or None, got {init_log_z!r}")
        for s in schedules:
            if not callable(getattr(s, "step", None)):
                raise TypeError(f"schedule {s!r} has no step() method")
        self.space, self.policy, self.reward_fn = env.space, policy, reward_fn
        self._envs = {env.batch_size[0]: env}
        self.batch_size, self.schedules, self.grad_clip = batch_size, list(schedules), grad_clip
        self.generator = torch.Generator().manual_seed(seed)
        self.head = ExplorationHead(temperature, epsilon)
        # The sampler keeps only its action: logits are recomputed (with grad) by the loss anyway.
        self.sampler = make_actor(policy, env, self.head, generator=self.generator).select_out_keys(
            "action", "action_log_prob")
        self.loss = TrajectoryBalanceLoss(make_actor(policy, env), policy.log_z)
        others = [p for p in policy.parameters() if p is not policy.log_z]
        self.optimizer = torch.optim.Adam([{"params": others, "lr": lr}, {"params": [policy.log_z], "lr": lr_log_z}])
        self._init_log_z = init_log_z == "batch"
        self.iteration, self.wall_s = 0, 0.0
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.checkpoint_every, self.batch_metrics, self.logger, self.progress = (
            checkpoint_every, batch_metrics, logger, progress)
        self.uniform = uniform  # sample uniformly over legal actions and never learn: the random-search baseline
        self.last_designs: list[RobotDesign] = []
        self.last_log_reward: torch.Tensor | None = None
        self._csv: _MetricsCSV | None = None

    # -- the two halves of an iteration --------------------------------------------------------
    def env(self, batch_size: int) -> DesignEnv:
        if batch_size not in self._envs:
            self._envs[batch_size] = DesignEnv(self.space, batch_size=batch_size)
        return self._envs[batch_size]

    def sample(self, batch_size: int | None = None, *, temperature: float | Any | None = None,
               epsilon: float | None = None, random: bool = False) -> tuple[TensorDictBase, list[RobotDesign]]:
        """Sample ``batch_size`` whole trajectories ``[B, T]`` and their terminal designs.

        ``temperature``/``epsilon`` override the trainer's for this call; ``random=True`` samples
        uniformly over the legal actions (the random-search baseline).
        """
        env = self.env(batch_size or self.batch_size)
        saved = self.head.temperature, self.head.epsilon
        if temperature is not None:
            self.head.temperature = temperature
        if epsilon is not None or random:
            self.head.epsilon = 1.0 if random else epsilon
        try:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = env.rollout(env.max_steps, self.sampler, break_when_any_done=False, break_when_all_done=True)
        finally:
            self.head.temperature, self.head.epsilon = saved
        return td, env.terminal_designs(td)

    def train_step(self, trajectories: TensorDictBase, log_reward: torch.Tensor | Iterable[float]) -> dict[str, float]:
        """One optimiser step of Trajectory Balance on ``trajectories`` with terminal ``log_reward [B]``."""
        log_reward = torch.as_tensor(log_reward, dtype=torch.float32).reshape(-1)
        B = trajectories.shape[0]
        if log_reward.shape[0] != B:
            raise ValueError(f"log_reward has {log_reward.shape[0]} values for {B} trajectories")
        if not torch.isfinite(log_reward).all():
            raise ValueError(f"log_reward must be finite, got {log_reward[~torch.isfinite(log_reward)][:3].tolist()}")
        keys = self.loss.tensor_keys
        done = trajectories.get(keys.done).reshape(trajectories.shape)
        d = done.long()
        terminal = ((d.cumsum(-1) - d) == 0) & done
        trajectories.set(keys.log_reward, torch.where(terminal, log_reward[:, None], 0.0)[..., None])
        if self._init_log_z:
            with torch.no_grad():
                self.policy.log_z.fill_(float(self.loss(trajectories)["log_z_opt"]))
            self._init_log_z = False
        out = self.loss(trajectories)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss_tb"].backward()
        metrics = {k: float(v.detach()) for k, v in out.items()}
        if self.grad_clip is not None:
            metrics["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.grad_clip))
        self.optimizer.step()
        return metrics

    # -- the loop ------------------------------------------------------------------------------
    def run(self, iterations: int) -> dict[str, float]:
        """Train until ``iterations`` iterations are done in total (a resumed run continues)."""
        metrics: dict[str, float] = {}
        bar = tqdm(total=iterations, initial=self.iteration, disable=not self.progress,
                   desc="random search" if self.uniform else "gflownet")
        try:
            while self.iteration < iterations:
                start = time.perf_counter()
                td, designs = self.sample(random=self.uniform)
                log_r = torch.as_tensor(self.reward_fn(designs), dtype=torch.float32)
                step = self.train_step(td, log_r) if not self.uniform else {"loss_tb": math.nan, "log_z": math.nan}
                for s in self.schedules:
                    s.step()
                self.iteration += 1
                extra = self.batch_metrics(designs, log_r) if self.batch_metrics is not None else {}
                self.wall_s += time.perf_counter() - start
                metrics = {"iteration": self.iteration, **step, **extra,
                           "temperature": ExplorationHead.resolve(self.head.temperature), "wall_s": self.wall_s}
                self.last_designs, self.last_log_reward = designs, log_r
                self._log(metrics)
                if self.checkpoint_every and (self.iteration % self.checkpoint_every == 0 or
                                              self.iteration == iterations):
                    self.save_checkpoint()
                bar.update(1)
                if not self.uniform:  # uniform sampling trains nothing: no loss to show
                    bar.set_postfix(loss=f"{step['loss_tb']:.3g}", log_z=f"{step['log_z']:.3g}", refresh=False)
        finally:
            bar.close()
            if self._csv is not None:
                self._csv.close()
                self._csv = None
        return metrics

    def _log(self, metrics: dict[str, float]) -> None:
        if self.out_dir is not None:
            if self._csv is None:
                self._csv = _MetricsCSV(self.out_dir / "metrics.csv", keep_until=self.iteration - 1)
            self._csv.write(metrics)
        if self.logger is not None:
            for k, v in metrics.items():
                if k != "iteration":
                    self.logger.log_scalar(k, v, step=self.iteration)

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration, "wall_s": self.wall_s, "init_log_z_pending": self._init_log_z,
            "policy": self.policy.state_dict(), "optimizer": self.optimizer.state_dict(),
            "schedules": [s.state_dict() if hasattr(s, "state_dict") else None for s in self.schedules],
            "rng": {"sampler": self.generator.get_state(), "torch": torch.get_rng_state(),
                    "python": random.getstate(), "numpy": np.random.get_state()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        if len(state["schedules"]) != len(self.schedules):
            raise ValueError(f"checkpoint has {len(state['schedules'])} schedules, this trainer {len(self.schedules)}")
        for s, sd in zip(self.schedules, state["schedules"]):
            if sd is not None:
                s.load_state_dict(sd)
        rng = state["rng"]
        self.generator.set_state(rng["sampler"])
        torch.set_rng_state(rng["torch"])
        random.setstate(rng["python"])
        np.random.set_state(rng["numpy"])
        self.iteration, self.wall_s, self._init_log_z = state["iteration"], state["wall_s"], state["init_log_z_pending"]
        self._csv = None

    def save_checkpoint(self, path: str | Path | None = None) -> Path:
        path = Path(path) if path is not None else self._checkpoint_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        tmp.replace(path)          # never leave a half-written checkpoint behind
        return path

    def load_checkpoint(self, path: str | Path | None = None) -> None:
        path = Path(path) if path is not None else self._checkpoint_path()
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint at {path}")
        self.load_state_dict(torch.load(path, weights_only=False))

    def _checkpoint_path(self) -> Path:
        if self.out_dir is None:
            raise ValueError("no checkpoint path: give the trainer an out_dir or pass a path")
        return self.out_dir / "checkpoint.pt"


class _MetricsCSV:
    """``metrics.csv`` with one row per iteration; on resume, rows past the checkpoint are dropped."""

    def __init__(self, path: Path, keep_until: int):
        path.parent.mkdir(parents=True, exist_ok=True)
        rows: list[dict[str, str]] = []
        if path.is_file() and keep_until >= 1:
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(float(r["iteration"])) <= keep_until]
        self.path, self.fields = path, list(rows[0]) if rows else None
        self.file = path.open("w", newline="")
        self.writer: csv.DictWriter | None = None
        self._pending = rows

    def write(self, row: dict[str, float]) -> None:
        if self.writer is None:
            self.writer = csv.DictWriter(self.file, fieldnames=self.fields or list(row), extrasaction="ignore")
            self.writer.writeheader()
            self.writer.writerows(self._pending)
        self.writer.writerow(row)
        self.file.flush()  # a row per iteration, on disk at once: a killed run keeps its log

    def close(self) -> None:
        self.file.close()
