"""Stopping a real `robonet run`: Ctrl-C, SIGTERM and kill -9 against a tiny recipe with two worker processes.

Each test starts the real command in its own session (so that a process-group signal reaches it
and its workers, as Ctrl-C in a terminal does, and nothing else), waits until it is mid-run with
its workers busy, signals it, and checks: the one line, the exit status, that no process it
started is left, that the archive kept every committed row and recorded no evaluation as failed,
and that `robonet resume` takes the run over.
"""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from robonet.core import config as cfg

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from test_codesign import TINY  # noqa: E402

pytestmark = pytest.mark.slow
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
ITERATIONS = 30


@pytest.fixture(autouse=True)
def _ctrl_c_reaches_the_run():
    """A child starts with its parent's ignored signals: with SIGINT ignored in this test process, the
    `robonet run` started here never sees the Ctrl-C the test sends, finishes its iterations and
    exits 0 with nothing on stderr. Both tests once failed exactly so in a full suite; which earlier
    test left SIGINT ignored, if one did, was not found. With SIGINT ignored in the test process
    they fail so without this fixture and pass with it (a blocked SIGINT does not reach the child).
    Python's handler is put back for each test, as an interactive shell has it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if previous is not None:   # None: a handler not set from Python, which cannot be put back from it
            signal.signal(signal.SIGINT, previous)


def _recipe(tmp_path):
    # 30 iterations leave a wide margin: the tests signal after the first, and a 12-iteration run once
    # finished before the signal arrived in a full suite on a fast host (the test is timed, not locked).
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text(yaml.safe_dump(cfg.deep_merge(TINY, {"generator": {"iterations": ITERATIONS},
                                                           "evaluation": {"backend": "process", "workers": 2}})))
    return recipe


def _start(*argv):
    return subprocess.Popen([sys.executable, "-m", "robonet", *argv], cwd=ROOT, env=ENV, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _children(pid):
    """Processes whose parent is ``pid`` (its pool workers and multiprocessing's resource tracker)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(entry.name))
    return out


def _workers(pid):
    return [c for c in _children(pid) if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _mid_run(proc, out, iterations_done):
    """Wait until ``proc`` has finished ``iterations_done`` iterations and its two workers are up; its children."""
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        metrics = out / "metrics.csv"
        rows = metrics.read_text().count("\n") - 1 if metrics.is_file() else 0
        if rows >= iterations_done and len(_workers(proc.pid)) == 2:
            return _children(proc.pid)
        time.sleep(0.1)
    pytest.fail(f"the run did not get going (exit status {proc.poll()}): {proc.stderr.read()[-2000:]}")


def _stopped(proc, timeout):
    start = time.monotonic()
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err, time.monotonic() - start


def _none_left(pids, within_s=3.0):
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _rows(out):
    with sqlite3.connect(out / "archive.sqlite") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        return db.execute("SELECT id, design_hash, budget, seed, status FROM evaluations ORDER BY id").fetchall()


def test_ctrl_c_then_sigterm_stop_the_run_with_one_line_and_resume_takes_it_over(tmp_path):
    recipe, out = _recipe(tmp_path), tmp_path / "run"
    run = _start("run", str(recipe), "--out", str(out))
    children = _mid_run(run, out, 1)
    # Meanwhile a second process asking for the same directory is refused, naming the first.
    second = subprocess.run([sys.executable, "-m", "robonet", "resume", str(out)], cwd=ROOT, env=ENV,
                            capture_output=True, text=True, timeout=120)
    assert second.returncode == 2
    assert second.stderr == (f"robonet: error: run directory '{out}' is in use by process {run.pid} "
                             "(its lock file .lock says so); wait for it to end or stop it\n")
    os.killpg(run.pid, signal.SIGINT)   # Ctrl-C: the terminal signals the whole foreground group
    code, err, took = _stopped(run, 60)
    assert (code, err) == (130, f"robonet: interrupted; `robonet resume {out}` continues the run\n")
    assert took < 15 and _none_left(children) == []
    before = _rows(out)
    assert before and not (out / ".lock").exists()

    resumed = _start("resume", str(out))
    children = _mid_run(resumed, out, 1)
    os.kill(resumed.pid, signal.SIGTERM)   # the main process alone, as a service manager or `kill` does
    code, err, took = _stopped(resumed, 60)
    assert (code, err) == (143, f"robonet: terminated; `robonet resume {out}` continues the run\n")
    assert took < 15 and _none_left(children) == []
    middle = _rows(out)
    assert middle[: len(before)] == before                     # every committed row stayed
    keys = [(h, b, seed) for _, h, b, seed, _ in middle]
    assert len(keys) == len(set(keys))                         # and none was trained twice
    assert all(status == "ok" for *_, status in middle)        # no evaluation recorded as failed by the stops
    # (that a stopped run resumes to its end, losing nothing, is tests/test_codesign.py's kill -9 test)


def test_sigint_to_the_main_process_alone_and_kill_9_leave_no_worker(tmp_path):
    recipe, out = _recipe(tmp_path), tmp_path / "run"
    run = _start("run", str(recipe), "--out", str(out))
    children = _mid_run(run, out, 1)
    os.kill(run.pid, signal.SIGINT)   # only the main process: the workers never see it
    code, err, took = _stopped(run, 60)
    assert (code, err) == (130, f"robonet: interrupted; `robonet resume {out}` continues the run\n")
    assert took < 15 and _none_left(children) == []

    resumed = _start("resume", str(out))
    children = _mid_run(resumed, out, 1)
    os.kill(resumed.pid, signal.SIGKILL)   # no cleanup at all: the workers must notice on their own
    resumed.wait()
    assert _none_left(children, within_s=5.0) == []
    assert _rows(out)   # readable, consistent
    assert (out / ".lock").read_text().split()[0] == str(resumed.pid)   # a dead holder's file...
    done = (out / "metrics.csv").read_text().count("\n") - 1
    again = _start("resume", str(out))                                 # ...is taken over: the run goes on
    children = _mid_run(again, out, done + 1)
    assert (out / ".lock").read_text().split()[0] == str(again.pid)
    os.killpg(again.pid, signal.SIGINT)   # (the other test resumes a run to its end; this one need not)
    code, err, _ = _stopped(again, 60)
    assert (code, err) == (130, f"robonet: interrupted; `robonet resume {out}` continues the run\n")
    assert _none_left(children) == [] and not (out / ".lock").exists()
