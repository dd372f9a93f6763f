"""A run directory is one run's record: locked while a process works in it, never overwritten in silence.

``robonet run``, ``robonet resume`` and ``robonet train-design`` write into a directory that
only they use while they run. :class:`RunDirectory` is that rule in code:

- :meth:`RunDirectory.lock` takes an OS file lock (``flock`` on ``RUN_DIR/.lock``, the holder's
  PID written in it) for the life of the run. A second process refuses at once with
  :class:`RunDirectoryBusy`, naming the holder's PID. The kernel drops the lock when its holder
  dies, however it dies, so the lock of a killed run is simply taken over.
- :meth:`RunDirectory.holds_run` says whether the directory already holds a run's record;
  :meth:`RunDirectory.move_aside` is what ``--overwrite`` does with it (renamed to
  ``RUN_DIR.old-<timestamp>``; nothing is deleted).
- :meth:`RunDirectory.check_checkpoint` and :meth:`RunDirectory.check_archive` read the files a
  resume depends on, without changing them, and turn any damage into one line naming the file.

docs/reliability.md states the guarantees and names the tests that prove them.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import sys
import time
from pathlib import Path
from typing import Any

#: Files whose presence means that a directory holds a run (co-design, toy, or one design's training).
RECORD_FILES = ("config.yaml", "checkpoint.pt", "archive.sqlite", "metrics.csv", "summary.json",
                "result.json", "policy.pt", "curve.csv", "design.json", "train_config.json")
LOCK_NAME = ".lock"


class RunDirectoryError(ValueError):
    """A run directory that cannot be used as asked: one line that names it and says why."""


class RunDirectoryBusy(RunDirectoryError):
    """Another live process holds the run directory's lock."""

    def __init__(self, message: str, pid: int | None):
        super().__init__(message)
        self.pid = pid


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, but another user's
        return True
    try:  # a zombie has exited: it holds no lock
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


class RunLock:
    """An exclusive ``flock`` on one lock file, with the holder's PID in the file.

    Protocol (safe against a holder that deletes the file as it leaves): open, ``flock``, and
    check that the path still names the inode that was locked; write the PID. Release deletes
    the file while still holding the lock, so a waiter that locked the old inode sees the
    mismatch and retries on the new one. A killed holder leaves the file behind with its PID;
    the kernel has dropped its lock, so the next process takes it over and writes its own PID.
    """

    #: how long a refused process waits for a holder that has just locked to write its PID
    pid_wait_s = 2.0

    def __init__(self, path: str | os.PathLike, what: str = "directory", owner: str = ""):
        self.path, self.what = Path(path), what
        self.owner = owner or " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def holder(self) -> int | None:
        """The PID written in the lock file (None when there is none)."""
        try:
            first = self.path.read_text().split("\n", 1)[0].strip()
        except OSError:
            return None
        return int(first) if first.isdigit() else None

    def acquire(self) -> RunLock:
        """Take the lock now, or raise :class:`RunDirectoryBusy` naming the live holder's PID."""
        what = self.what
        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already locked by this RunLock")
        deadline = time.monotonic() + self.pid_wait_s
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as err:
                raise RunDirectoryError(f"cannot lock {what} {str(self.path.parent)!r}: {err.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise RunDirectoryError(f"cannot lock {what} {str(self.path.parent)!r}: {err.strerror}") from None
                pid = self.holder()
                if pid is not None and _pid_alive(pid):
                    raise RunDirectoryBusy(f"{what} {str(self.path.parent)!r} is in use by process {pid} "
                                           f"(its lock file {self.path.name} says so); wait for it to end or stop it",
                                           pid) from None
                if time.monotonic() > deadline:
                    raise RunDirectoryBusy(f"{what} {str(self.path.parent)!r} is locked by another process "
                                           f"that wrote no PID in {self.path.name}", None) from None
                time.sleep(0.02)
                continue
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the previous holder deleted the file between our open and our flock
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n{self.owner}\n".encode())
            self._fd = fd
            return self

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)  # while still locked: see the class docstring
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire() if self._fd is None else self

    def __exit__(self, *exc: Any) -> None:
        self.release()


class RunDirectory:
    """One run's directory: its files, its lock, and the checks a resume makes before it starts.

    Args:
        path: the directory (it need not exist yet; :meth:`lock` creates it).
        what: how messages name it ("run directory", "output directory").
        resumable: whether ``robonet resume`` continues what it holds (a co-design or toy run)
            or not (one design's training); the refusal to overwrite says what to do instead.
    """

    def __init__(self, path: str | os.PathLike, what: str = "run directory", resumable: bool = True):
        self.path = Path(path)
        self.what, self.resumable = what, resumable

    config = property(lambda self: self.path / "config.yaml")
    checkpoint = property(lambda self: self.path / "checkpoint.pt")
    archive = property(lambda self: self.path / "archive.sqlite")
    summary = property(lambda self: self.path / "summary.json")
    lock_file = property(lambda self: self.path / LOCK_NAME)

    def __repr__(self) -> str:
        return f"RunDirectory({str(self.path)!r})"

    # -- what is there ------------------------------------------------------------------------
    def holds_run(self) -> bool:
        """True when the directory holds any file of a run's record (see :data:`RECORD_FILES`)."""
        return self.path.is_dir() and any((self.path / name).exists() for name in RECORD_FILES)

    def is_finished(self) -> bool:
        """A run is finished once it wrote ``summary.json`` (its last step before the plots)."""
        return self.summary.is_file()

    def has_work(self) -> bool:
        """True once the run did work worth keeping: a checkpoint, a summary, a result, an archived evaluation."""
        if any((self.path / n).exists() for n in ("checkpoint.pt", "summary.json", "result.json", "policy.pt")):
            return True
        if not self.archive.is_file() or self.archive.stat().st_size == 0:
            return False
        from robonet.evaluation.archive import archived_rows

        try:
            return archived_rows(self.archive) > 0
        except ValueError:
            return True  # an archive that cannot be read is not ours to throw away

    def refuse_if_holds_run(self) -> None:
        """Raise the one-line refusal ``robonet run`` gives for a directory that already holds a run."""
        if not self.holds_run():
            return
        aside = f"--overwrite moves it aside to {self.path.name}.old-<timestamp>, or choose another --out"
        if not self.resumable:
            raise RunDirectoryError(f"{self.what} {str(self.path)!r} holds a result already; {aside}")
        if self.is_finished():
            raise RunDirectoryError(f"{self.what} {str(self.path)!r} holds a finished run already "
                                    f"(`robonet report {self.path}` shows it); {aside}")
        raise RunDirectoryError(f"{self.what} {str(self.path)!r} holds a run already; `robonet resume {self.path}` "
                                f"continues it, {aside}")

    # -- the lock -----------------------------------------------------------------------------
    def lock(self) -> RunLock:
        """Create the directory if needed and lock it (a context manager; also ``.acquire()``/``.release()``).

        Raises :class:`RunDirectoryBusy` at once when a live process holds it.
        """
        if self.path.exists() and not self.path.is_dir():
            raise RunDirectoryError(f"{self.what} {str(self.path)!r} is a file, not a directory")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunDirectoryError(f"cannot create {self.what} {str(self.path)!r}: {err.strerror}") from None
        return RunLock(self.lock_file, self.what)

    def move_aside(self) -> Path:
        """Rename the directory to ``<name>.old-<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``... if taken); returns the new path.

        Hold the directory's lock while calling this: the lock (an open file) moves with it.
        """
        stamp = time.strftime("%Y%m%d-%H%M%S")
        target, n = self.path.with_name(f"{self.path.name}.old-{stamp}"), 1
        while target.exists():
            n += 1
            target = self.path.with_name(f"{self.path.name}.old-{stamp}-{n}")
        self.path.rename(target)
        return target

    # -- the files a resume reads -------------------------------------------------------------
    def check_checkpoint(self) -> int | None:
        """Load ``checkpoint.pt`` to see that it is whole; returns its iteration (None: no checkpoint yet, or none in it).

        Raises :class:`RunDirectoryError` naming the file when it is empty, truncated or not a
        checkpoint. The file is only read.
        """
        path = self.checkpoint
        if not path.exists():
            return None
        if not path.is_file():
            raise RunDirectoryError(f"checkpoint {str(path)!r} is not a file")
        if path.stat().st_size == 0:
            raise RunDirectoryError(f"checkpoint {str(path)!r} is empty (0 bytes); the run cannot resume from it")
        import torch

        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as err:  # noqa: BLE001 - any failure to read it is the same news for the user
            reason = " ".join(str(err).split())[:160] or type(err).__name__
            raise RunDirectoryError(f"checkpoint {str(path)!r} cannot be read ({type(err).__name__}: {reason}); "
                                    f"it is damaged or truncated, and the run cannot resume from it") from None
        if not isinstance(state, dict):
            raise RunDirectoryError(f"checkpoint {str(path)!r} is not a robonet checkpoint "
                                    f"(it holds a {type(state).__name__}, not a state dict)")
        iteration = state.get("iteration")
        return iteration if isinstance(iteration, int) else None

    def check_archive(self) -> None:
        """Raise :class:`~robonet.evaluation.archive.ArchiveError` (one line) unless ``archive.sqlite`` is sound; reads only."""
        if self.archive.exists():
            from robonet.evaluation.archive import check_archive_file

            check_archive_file(self.archive)


class RunClaim:
    """A run directory taken for one run: locked, an old run moved aside on request, undone on bad input.

    ``with RunClaim(run_dir, new_run=True, overwrite=False, undo_on=(ValueError,)):`` locks the
    directory (creating it), refuses when it already holds a run (unless ``overwrite``, which
    moves that run aside first), and holds the lock until the block ends. When the block raises
    one of ``undo_on`` and the run did no work (:meth:`RunDirectory.has_work`), the directory is
    put back as it was: a recipe value that only the experiment's builder checks then leaves no
    half-made directory that the next ``robonet run`` would refuse. ``new_run=False`` (a resume)
    only locks.

    Args:
        run_dir: the directory.
        new_run: a fresh run (refuse a directory holding one; undo on bad input) or a resume.
        overwrite: move a run found there aside (:meth:`RunDirectory.move_aside`) instead of refusing.
        undo_on: the exception types that mean bad input.
    """

    def __init__(self, run_dir: RunDirectory, *, new_run: bool, overwrite: bool = False,
                 undo_on: tuple[type[BaseException], ...] = ()):
        self.run_dir, self.new_run, self.overwrite, self.undo_on = run_dir, new_run, overwrite, undo_on
        self.moved_to: Path | None = None
        self._locks: list[RunLock] = []
        self._top: Path | None = None
        self._entries: set[str] = set()

    def __enter__(self) -> RunClaim:
        path = self.run_dir.path.absolute()
        while not path.exists():  # the highest directory this run will create, if any
            self._top, path = path, path.parent
        if self._top is None and self.run_dir.path.is_dir():
            self._entries = set(os.listdir(self.run_dir.path))
        self._locks.append(self.run_dir.lock().acquire())
        try:
            if self.new_run and self.run_dir.holds_run():
                if not self.overwrite:
                    self.run_dir.refuse_if_holds_run()
                self.moved_to = self.run_dir.move_aside()
                self._locks[0].path = self.moved_to / LOCK_NAME  # the locked file moved with the directory
                self._entries = set()
                self._locks.append(self.run_dir.lock().acquire())
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if self.new_run and exc is not None and isinstance(exc, self.undo_on) and not self.run_dir.has_work():
                self._undo()
        finally:
            self._release()

    def _release(self) -> None:
        while self._locks:
            self._locks.pop().release()

    def _undo(self) -> None:
        import shutil

        path = self.run_dir.path
        if self.moved_to is not None:
            self._locks.pop().release()  # the fresh directory's lock, then the directory itself
            shutil.rmtree(path, ignore_errors=True)
            self.moved_to.rename(path)
            self._locks[0].path = path / LOCK_NAME
        elif self._top is not None:  # under the lock: its file goes with the directory
            shutil.rmtree(self._top, ignore_errors=True)
        else:
            for name in set(os.listdir(path)) - self._entries - {LOCK_NAME}:
                target = path / name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target, ignore_errors=True)
                else:
                    target.unlink(missing_ok=True)
