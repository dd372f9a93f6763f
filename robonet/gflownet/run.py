"""A loop of generator iterations with a log and checkpoints; experiments write the loop body.

:class:`GFlowNetRun` keeps what every experiment's loop needs and nothing of what an iteration
does: the iteration count and wall time, the schedules to checkpoint, ``metrics.csv`` and a
TorchRL logger, the progress bar, atomic checkpoints and resuming. A subclass writes
:meth:`GFlowNetRun.step`, one iteration top to bottom, returning the row to log
(:class:`~robonet.experiments.codesign.CoDesign` is Algorithm 1; :class:`RewardFunctionRun` trains on a
function of the designs). Extra state a subclass must carry across a kill (a best-so-far, say)
goes through :meth:`GFlowNetRun.extra_state` / :meth:`GFlowNetRun.load_extra_state`.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from robonet.core.diskwrite import write_atomic
from robonet.envs.design import RobotDesign
from robonet.gflownet.trainer import GFlowNetTrainer

CHECKPOINT = "checkpoint.pt"


class GFlowNetRun:
    """The iteration loop around a :class:`GFlowNetTrainer`; subclasses define :meth:`step`.

    Args:
        trainer: the generator's learner.
        iterations: the loop runs until this many iterations are done in total (a resumed run continues).
        schedules: objects ``.step()``-ed by the loop body (:meth:`step_schedules`) and saved in
            checkpoints through their ``state_dict()``.
        run_dir: where ``metrics.csv`` and ``checkpoint.pt`` go (``None``: nothing is written).
        checkpoint_every: a checkpoint every this many iterations and after the last (0: never).
        logger: a TorchRL logger (``log_scalar(name, value, step)``) that gets every row too.
        progress: show a progress bar.
        desc: the progress bar's label.
    """

    def __init__(self, trainer: GFlowNetTrainer, *, iterations: int, schedules: Sequence[Any] = (),
                 run_dir: str | Path | None = None, checkpoint_every: int = 1, logger: Any = None,
                 progress: bool = False, desc: str = "gflownet"):
        if checkpoint_every and run_dir is None:
            raise ValueError(f"checkpoint_every={checkpoint_every} needs a run_dir to write checkpoints to")
        for s in schedules:
            if not callable(getattr(s, "step", None)):
                raise TypeError(f"schedule {s!r} has no step() method")
        self.trainer, self.iterations, self.schedules = trainer, iterations, list(schedules)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.checkpoint_every, self.logger, self.progress, self.desc = checkpoint_every, logger, progress, desc
        self.iteration, self.wall_s = 0, 0.0
        self._csv: MetricsCSV | None = None
        self.bar: tqdm | None = None   # the progress bar while run() runs; a subclass may write into it mid-iteration

    # -- what a subclass writes ----------------------------------------------------------------
    def step(self) -> dict[str, float] | None:
        """One iteration; returns the figures to log (the loop adds ``iteration`` and ``wall_s``), or
        ``None`` to end the loop without an iteration (nothing was done: a budget is spent)."""
        raise NotImplementedError

    def done(self) -> bool:
        """Whether the loop is over: :attr:`iterations` are done (a subclass may end it sooner)."""
        return self.iteration >= self.iterations

    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def postfix(self, row: dict[str, float]) -> dict[str, str]:
        """What the progress bar shows after an iteration."""
        shown = [k for k in row if k.startswith("loss_")] + ["log_z"]
        return {k: f"{row[k]:.3g}" for k in shown if math.isfinite(row.get(k, math.nan))}

    # -- the loop ------------------------------------------------------------------------------
    def step_schedules(self) -> None:
        for s in self.schedules:
            s.step()

    def run(self) -> dict[str, float]:
        """Iterate until :attr:`iterations` are done; each row is logged and checkpointed as it is made."""
        row: dict[str, float] = {}
        bar = self.bar = tqdm(total=self.iterations, initial=self.iteration, disable=not self.progress, desc=self.desc)
        try:
            while not self.done():
                start = time.perf_counter()
                figures = self.step()
                if figures is None:
                    break
                self.iteration += 1
                self.wall_s += time.perf_counter() - start
                row = {"iteration": self.iteration, **figures, "wall_s": self.wall_s}
                self._log(row)
                if self.checkpoint_every and (self.iteration % self.checkpoint_every == 0
                                              or self.done()):
                    self.save_checkpoint()
                bar.update(1)
                bar.set_postfix(self.postfix(row), refresh=False)
        finally:
            bar.close()
            self.bar = None
            if self._csv is not None:
                self._csv.close()
                self._csv = None
        return row

    def _log(self, row: dict[str, float]) -> None:
        if self.run_dir is not None:
            if self._csv is None:
                self._csv = MetricsCSV(self.run_dir / "metrics.csv", keep_until=self.iteration - 1)
            self._csv.write(row)
        if self.logger is not None:
            for k, v in row.items():
                if k != "iteration":
                    self.logger.log_scalar(k, v, step=self.iteration)

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration, "wall_s": self.wall_s, "trainer": self.trainer.state_dict(),
                "schedules": [s.state_dict() if hasattr(s, "state_dict") else None for s in self.schedules],
                "extra": self.extra_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "trainer" not in state:
            raise ValueError("the checkpoint is not a robonet run's (no 'trainer' entry); it may come from "
                             "an older robonet: start the run again")
        if len(state["schedules"]) != len(self.schedules):
            raise ValueError(f"checkpoint has {len(state['schedules'])} schedules, this run {len(self.schedules)}")
        self.trainer.load_state_dict(state["trainer"])
        for s, sd in zip(self.schedules, state["schedules"]):
            if sd is not None:
                s.load_state_dict(sd)
        self.iteration, self.wall_s = state["iteration"], state["wall_s"]
        self.load_extra_state(state["extra"])
        self._csv = None

    def save_checkpoint(self, path: str | Path | None = None) -> Path:
        path = Path(path) if path is not None else self._checkpoint_path()
        state = self.state_dict()
        # Never a half-written checkpoint: a failed write (a full disk) leaves the previous one and no
        # temporary file, and raises RecordWriteError, which the command line says in one line.
        return write_atomic(path, lambda tmp: torch.save(state, tmp))

    def load_checkpoint(self, path: str | Path | None = None) -> None:
        path = Path(path) if path is not None else self._checkpoint_path()
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint at {path}")
        self.load_state_dict(torch.load(path, weights_only=False))

    def resume(self) -> bool:
        """Load the run directory's checkpoint if there is one; True if it was loaded."""
        if self.run_dir is None or not (self.run_dir / CHECKPOINT).is_file():
            return False
        self.load_checkpoint()
        return True

    def _checkpoint_path(self) -> Path:
        if self.run_dir is None:
            raise ValueError("no checkpoint path: give the run a run_dir or pass a path")
        return self.run_dir / CHECKPOINT


class RewardFunctionRun(GFlowNetRun):
    """Trains the generator on a function of the designs: sample → log R → TB step → schedules.

    Args:
        trainer: the generator's learner.
        log_reward: ``designs -> Tensor[B]`` of **log**-rewards.
        metrics: optional ``designs -> dict`` of figures to log beside the loss.
        **kwargs: :class:`GFlowNetRun`'s arguments.
    """

    def __init__(self, trainer: GFlowNetTrainer, log_reward: Callable[[list[RobotDesign]], torch.Tensor], *,
                 metrics: Callable[[list[RobotDesign]], dict[str, float]] | None = None, **kwargs: Any):
        super().__init__(trainer, **kwargs)
        self.log_reward, self.metrics = log_reward, metrics
        self.last_designs: list[RobotDesign] = []

    def step(self) -> dict[str, float]:
        trajectories, designs = self.trainer.sample()
        log_r = torch.as_tensor(self.log_reward(designs), dtype=torch.float32)
        loss = self.trainer.train_step(trajectories, log_r)
        temperature = self.trainer.temperature          # the one these designs were sampled at
        self.step_schedules()
        self.last_designs = designs
        return {**loss, **(self.metrics(designs) if self.metrics is not None else {}), "temperature": temperature}


class MetricsCSV:
    """``metrics.csv`` with one row per iteration; on resume, rows past the checkpoint are dropped.

    Every column any row has is kept: a figure that first appears in a later iteration widens the
    header (the file is rewritten with the union of the columns, earlier rows blank there).
    """

    def __init__(self, path: Path, keep_until: int):
        path.parent.mkdir(parents=True, exist_ok=True)
        rows: list[dict[str, str]] = []
        if path.is_file() and keep_until >= 1:
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(float(r["iteration"])) <= keep_until]
        self.path, self.rows = path, rows
        self.fields: list[str] = list(rows[0]) if rows else []
        self.file = path.open("w", newline="")
        self.writer: csv.DictWriter | None = None

    def write(self, row: dict[str, float]) -> None:
        self.rows.append(row)
        new = [k for k in row if k not in self.fields]
        if self.writer is None or new:   # the first row, or a new column: the whole file with the union header
            self.fields += new
            self.file.seek(0)
            self.file.truncate()
            self.writer = csv.DictWriter(self.file, fieldnames=self.fields, restval="")
            self.writer.writeheader()
            self.writer.writerows(self.rows)
        else:
            self.writer.writerow(row)
        self.file.flush()  # a row per iteration, on disk at once: a killed run keeps its log

    def close(self) -> None:
        self.file.close()
