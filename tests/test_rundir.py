"""RunDirectory: one process at a time (real processes, real flock), no silent overwrite, checks that only read."""

import os
import re
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest
import torch

from robonet.rundir import RunClaim, RunDirectory, RunDirectoryBusy, RunDirectoryError, RunLock

ROOT = Path(__file__).resolve().parents[1]

# Holds the lock of argv[1] and says so; sleeps until killed.
_HOLDER = textwrap.dedent("""
    import sys, time
    from robonet.rundir import RunDirectory
    lock = RunDirectory(sys.argv[1]).lock().acquire()
    print("locked", flush=True)
    time.sleep(600)
""")


def _holder(path):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _try_lock(path):
    """Another process tries the lock: (exit status, its one line)."""
    code = ("import sys\nfrom robonet.rundir import RunDirectory, RunDirectoryBusy\n"
            "try:\n    RunDirectory(sys.argv[1]).lock().acquire()\nexcept RunDirectoryBusy as e:\n"
            "    print(e.pid, e); sys.exit(3)\nprint('got it')")
    done = subprocess.run([sys.executable, "-c", code, str(path)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    return done.returncode, done.stdout.strip()


def test_a_second_process_is_refused_with_the_holders_pid(tmp_path):
    run = tmp_path / "run"
    holder = _holder(run)
    try:
        code, line = _try_lock(run)
        assert code == 3 and line.startswith(f"{holder.pid} run directory '{run}' is in use by process {holder.pid}")
        assert (run / ".lock").read_text().splitlines()[0] == str(holder.pid)
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_of_a_killed_process_is_taken_over_and_names_the_new_holder(tmp_path):
    run = tmp_path / "run"
    dead = _holder(run)
    dead.send_signal(signal.SIGKILL)
    dead.wait()
    assert (run / ".lock").read_text().splitlines()[0] == str(dead.pid)  # it left its file behind
    with RunDirectory(run).lock():  # the kernel dropped its flock: we take over at once
        assert (run / ".lock").read_text().splitlines()[0] == str(os.getpid())
        code, line = _try_lock(run)
        assert code == 3 and f"in use by process {os.getpid()}" in line  # not the dead one's PID
    assert not (run / ".lock").exists()  # released: the file goes with the lock
    assert _try_lock(run) == (0, "got it")


def test_the_lock_excludes_a_second_lock_in_the_same_process_and_survives_a_release_race(tmp_path):
    first = RunLock(tmp_path / ".lock").acquire()
    with pytest.raises(RunDirectoryBusy, match=f"in use by process {os.getpid()}"):
        RunLock(tmp_path / ".lock").acquire()
    # A waiter that opened the file before the holder deleted it must not think it holds the lock.
    fd = os.open(tmp_path / ".lock", os.O_RDWR)
    first.release()
    second = RunLock(tmp_path / ".lock").acquire()
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the old inode is free, but it is no longer the lock
        assert os.fstat(fd).st_ino != os.stat(tmp_path / ".lock").st_ino
        with pytest.raises(RunDirectoryBusy):
            RunLock(tmp_path / ".lock").acquire()
    finally:
        os.close(fd)
        second.release()


def test_holds_run_and_move_aside(tmp_path):
    rd = RunDirectory(tmp_path / "run")
    assert not rd.holds_run() and not rd.is_finished()
    with rd.lock():
        assert not rd.holds_run()  # the lock file alone is no run
        (rd.path / "config.yaml").write_text("seed: 0\n")
        assert rd.holds_run() and not rd.is_finished()
        with pytest.raises(RunDirectoryError, match="holds a run already; `robonet resume"):
            rd.refuse_if_holds_run()
        aside = rd.move_aside()
    assert aside.name.startswith("run.old-") and (aside / "config.yaml").is_file() and not rd.path.exists()
    rd.path.mkdir()
    (rd.path / "summary.json").write_text("{}")
    with pytest.raises(RunDirectoryError, match="holds a finished run already"):
        rd.refuse_if_holds_run()
    with rd.lock():
        second = rd.move_aside()
    assert second != aside and second.name.startswith("run.old-")


def test_a_claim_undoes_a_run_that_stopped_on_bad_input(tmp_path):
    fresh = RunDirectory(tmp_path / "a" / "b" / "run")
    with pytest.raises(ValueError, match="bad value"), RunClaim(fresh, new_run=True, undo_on=(ValueError,)):
        (fresh.path / "config.yaml").write_text("x")
        raise ValueError("bad value")
    assert not (tmp_path / "a").exists()  # the parents it created go too

    old = RunDirectory(tmp_path / "old")
    old.path.mkdir()
    (old.path / "metrics.csv").write_text("iteration\n1\n")
    with pytest.raises(ValueError), RunClaim(old, new_run=True, overwrite=True, undo_on=(ValueError,)) as claim:
        assert claim.moved_to is not None and not (old.path / "metrics.csv").exists()
        (old.path / "config.yaml").write_text("x")
        raise ValueError("bad value")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]  # moved back, nothing left over
    assert sorted(p.name for p in old.path.iterdir()) == ["metrics.csv"]

    with pytest.raises(RuntimeError), RunClaim(fresh, new_run=True, undo_on=(ValueError,)):
        (fresh.path / "checkpoint.pt").write_text("work")
        raise RuntimeError("not bad input: kept")
    assert (fresh.path / "checkpoint.pt").is_file()
    with pytest.raises(ValueError), RunClaim(fresh, new_run=True, overwrite=True, undo_on=(ValueError,)):
        (fresh.path / "checkpoint.pt").write_text("work done")
        raise ValueError("bad value after work")
    assert (fresh.path / "checkpoint.pt").read_text() == "work done"  # work is never undone


def _checkpoint(path, state):
    torch.save(state, path)
    return path


@pytest.mark.parametrize("damage, message", [
    ("empty", "is empty (0 bytes)"),
    ("truncated", "cannot be read (RuntimeError: PytorchStreamReader"),
    ("random", "cannot be read ("),
    ("not_a_checkpoint", "is not a robonet checkpoint (it holds a list, not a state dict)"),
    ("directory", "is not a file"),
])
def test_check_checkpoint_names_the_file_and_only_reads_it(tmp_path, damage, message):
    rd = RunDirectory(tmp_path)
    path = rd.checkpoint
    if damage == "directory":
        path.mkdir()
    elif damage == "not_a_checkpoint":
        _checkpoint(path, [1, 2, 3])
    else:
        _checkpoint(path, {"iteration": 3, "weights": torch.zeros(1000)})
        data = path.read_bytes()
        path.write_bytes({"empty": b"", "truncated": data[: len(data) // 2], "random": os.urandom(len(data))}[damage])
    before = None if path.is_dir() else (path.read_bytes(), path.stat().st_mtime_ns)
    with pytest.raises(RunDirectoryError, match=re.escape(message)) as err:
        rd.check_checkpoint()
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    assert before is None or before == (path.read_bytes(), path.stat().st_mtime_ns)


def test_no_checkpoint_yet_is_none():
    rd = RunDirectory("/nonexistent-run-dir")
    assert rd.check_checkpoint() is None  # no checkpoint yet: a run killed before its first iteration


def test_a_sound_checkpoint_gives_its_iteration(tmp_path):
    _checkpoint(tmp_path / "checkpoint.pt", {"iteration": 7})
    assert RunDirectory(tmp_path).check_checkpoint() == 7
    assert zipfile.is_zipfile(tmp_path / "checkpoint.pt")


def test_a_lock_holder_that_wrote_no_pid_is_still_refused(tmp_path, monkeypatch):
    import fcntl

    path = tmp_path / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    monkeypatch.setattr(RunLock, "pid_wait_s", 0.1)
    try:
        with pytest.raises(RunDirectoryBusy, match="wrote no PID") as err:
            RunLock(path).acquire()
        assert err.value.pid is None
    finally:
        os.close(fd)
