"""EvaluationPool: input order, failures recorded not dropped, dead workers replaced, archive cache.

Most tests use a scripted, picklable evaluator (the tests are about the pool, not PPO); the
PPO-through-the-pool test uses the real PPOEvaluator on real MuJoCo. The Ray backend is tested on a
real two-node cluster in tests/test_ray_cluster.py.
"""

import contextlib
import dataclasses
import hashlib
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _helpers import SMALL_PPO

from robonet.envs.design import DesignSpace
from robonet.evaluation import DesignArchive, EvaluationPool, EvaluationResult, FollowUp, check_deadline

SPACE = DesignSpace()


def designs(n):
    """n distinct one-link designs (slot, length) in a fixed order."""
    out = []
    for slot in range(4):
        for length in SPACE.values("length"):
            out.append(SPACE.initial_design().attach((), slot, length=length, size=0.08, gear=90.0, cost=1.0))
    return out[:n]


def score(design, seed):
    return sum(design.value(p, "length") for p in design.paths if p) * 10 + seed


class Scripted:
    """Behaves per design key: ok, raise, nan, sleep (cooperative), hang (ignores the deadline), die_once, die,
    vanish (closes its pipe to the pool and lingers, as a worker that the kernel has not reaped yet)."""

    tag = "scripted"

    def __init__(self, behaviour, flag_dir, delay_s=0.0):
        self.behaviour, self.flag_dir, self.delay_s = behaviour, str(flag_dir), delay_s

    def __call__(self, design, terrain, budget, seed):
        kind = self.behaviour.get(design.key, "ok")
        with Path(self.flag_dir, "calls").open("a") as f:
            f.write(design.key + "\n")
        time.sleep(self.delay_s)
        if kind == "raise":
            raise RuntimeError("this design cannot be built")
        if kind == "sleep":
            while True:
                check_deadline()
                time.sleep(0.02)
        if kind == "hang":
            time.sleep(120)
        if kind == "vanish":
            os.closerange(3, 4096)
            time.sleep(120)
        flag = Path(self.flag_dir, hashlib.sha1(design.key.encode()).hexdigest())
        if kind == "die" or (kind == "die_once" and not flag.exists()):
            flag.touch()
            os.kill(os.getpid(), signal.SIGKILL)
        value = float("nan") if kind == "nan" else score(design, seed)
        return EvaluationResult(design.key, design.to_json(), terrain, budget, seed, timesteps=[float(budget)],
                                returns=[value], distances=[1.0], episodes=[1], final_return=value, final_distance=1.0,
                                timesteps_spent=budget)


def calls(flag_dir):
    path = Path(flag_dir, "calls")
    return path.read_text().split() if path.exists() else []


@pytest.fixture
def flag_dir(tmp_path):
    """Each test's own record of the scripted evaluator's calls: no test sees another's."""
    path = tmp_path / "flags"
    path.mkdir()
    return path


@pytest.fixture
def process_pool(flag_dir):
    """A fresh two-worker pool per test, so that no test depends on what an earlier one left in it."""
    ds = designs(8)
    behaviour = {ds[2].key: "raise", ds[3].key: "nan", ds[4].key: "die_once", ds[5].key: "die", ds[6].key: "sleep",
                 ds[7].key: "hang"}
    with EvaluationPool(Scripted(behaviour, flag_dir), backend="process", num_workers=2, time_limit_s=1.5,
                        grace_s=1.0) as pool:
        yield pool


def test_process_results_come_back_in_input_order(process_pool):
    ds = designs(2) + designs(12)[8:]
    budgets = [100, 5000, 300, 40, 7000, 1]  # longest-first scheduling runs them out of order
    results = process_pool.evaluate(ds, budgets, terrain="flat", seed=[1, 2, 3, 4, 5, 6])
    assert [r.design_key for r in results] == [d.key for d in ds]
    assert [r.budget for r in results] == budgets
    assert [r.final_return for r in results] == [score(d, s) for d, s in zip(ds, [1, 2, 3, 4, 5, 6])]
    assert all(r.ok and r.evaluator == "scripted" for r in results)
    assert process_pool.last_stats.timesteps_spent == sum(budgets)


def test_failures_are_recorded_and_the_others_succeed(process_pool, flag_dir):
    ds = designs(8)
    results = process_pool.evaluate(ds, 1000, terrain="flat", seed=0)
    status = [r.status for r in results]
    assert status == ["ok", "ok", "failed", "failed", "ok", "failed", "failed", "failed"]
    assert "RuntimeError: this design cannot be built" in results[2].error
    assert "non-finite" in results[3].error
    assert results[4].ok and results[4].final_return == score(ds[4], 0)  # killed once, retried, fine
    assert "worker process died (exit code -9) in 2 attempts" in results[5].error
    assert "EvaluationTimeout" in results[6].error  # cooperative: stopped itself at the limit
    assert results[7].error.startswith("timeout: killed after 2.5 s")  # ignored it: killed by the pool
    assert calls(flag_dir).count(ds[5].key) == 2 and process_pool.last_stats.retries == 2
    assert process_pool.last_stats.failed == 5 and process_pool.last_stats.evaluated == 8
    # The pool still works after losing workers.
    again = process_pool.evaluate(designs(2), 10)
    assert [r.ok for r in again] == [True, True]


def test_a_worker_whose_pipe_closed_died_even_while_its_process_lingers(flag_dir):
    """A closed pipe is a worker's death, not a job that runs into the hard time limit."""
    design = designs(1)[0]
    with EvaluationPool(Scripted({design.key: "vanish"}, flag_dir), backend="process", num_workers=1,
                        time_limit_s=0.5, grace_s=0.5, max_retries=0) as pool:
        [result] = pool.evaluate([design], 10)
    assert result.error == "worker process died (exit code -9) in 1 attempts"


def test_serial_backend_matches_process_backend(process_pool, flag_dir):
    ds, budgets = designs(2) + designs(9)[8:], [10, 20, 30]
    with EvaluationPool(Scripted({}, flag_dir), backend="serial") as serial:
        a = serial.evaluate(ds, budgets, seed=7)
    b = process_pool.evaluate(ds, budgets, seed=7)
    assert [r.to_dict() for r in a] != [] and all(r.ok for r in a + b)
    assert [(r.design_key, r.final_return) for r in a] == [(r.design_key, r.final_return) for r in b]


def test_archive_cache_skips_training_and_reports_hits(tmp_path):
    ds = designs(4)
    flags = tmp_path / "flags"
    flags.mkdir()
    with DesignArchive(tmp_path / "cache.sqlite") as arch, \
            EvaluationPool(Scripted({ds[3].key: "raise"}, flags), backend="serial", archive=arch) as pool:
        first = pool.evaluate(ds + [ds[0]], 500, seed=1)  # a repeat inside one batch is trained once
        assert calls(flags) == [d.key for d in ds]
        assert pool.last_stats.evaluated == 4 and pool.last_stats.cache_hits == 1
        assert [r.cached for r in first] == [False] * 4 + [True] and first[4].final_return == first[0].final_return
        assert len(arch) == 4  # every fresh evaluation, failures included, committed

        second = pool.evaluate(ds, 500, seed=2)  # a new seed does not make it a new evaluation
        assert len(calls(flags)) == 4 and all(r.cached for r in second)
        assert pool.last_stats.cache_hits == 4 and pool.last_stats.timesteps_spent == 0
        assert [r.final_return for r in second[:3]] == [r.final_return for r in first[:3]]
        assert second[3].status == "failed"  # failures are final unless retry_failed

        pool.evaluate(ds, 600, seed=1)  # another budget is another evaluation
        assert len(calls(flags)) == 8 and pool.total_stats.timesteps_spent == 500 * 3 + 600 * 3

    with DesignArchive(tmp_path / "cache.sqlite") as arch, \
            EvaluationPool(Scripted({}, flags), backend="serial", archive=arch, retry_failed=True) as pool:
        resumed = pool.evaluate(ds, 500)  # a later run resumes from the file; only the failure is retrained
        assert calls(flags)[8:] == [ds[3].key] and [r.cached for r in resumed] == [True, True, True, False]
        assert resumed[3].ok


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_follow_up_joins_the_call_as_soon_as_its_inputs_are_in(tmp_path, flag_dir, backend):
    ds = designs(6)
    seen = []

    def best_again(results):   # the better of the first two, twice more with other seeds
        seen.append([(r.design_key, r.cached) for r in results])
        best = max(ds[:2], key=lambda d: score(d, 0))
        return [(best, 10, 5), (best.to_json(), 10, 6)]

    with DesignArchive(tmp_path / "a.sqlite") as archive, \
            EvaluationPool(Scripted({}, flag_dir, delay_s=0.2), backend=backend, num_workers=2, archive=archive,
                           seed_in_key=True) as pool:
        results = pool.evaluate(ds, 10, follow_up=FollowUp(2, best_again))
        best = max(ds[:2], key=lambda d: score(d, 0))
        assert seen == [[(ds[0].key, False), (ds[1].key, False)]]
        assert [(r.design_key, r.seed) for r in results] == [(d.key, 0) for d in ds] + [(best.key, 5), (best.key, 6)]
        assert [r.final_return for r in results[6:]] == [score(best, 5), score(best, 6)]
        assert pool.last_stats.evaluated == 8 and pool.last_stats.designs == 8
        order = calls(flag_dir)   # both follow-ups started before the jobs that were waiting for a worker
        assert len(order) == 8
        if backend == "serial":   # (the process backend's order depends on the workers' timing)
            assert order == [d.key for d in ds[:2]] + [best.key] * 2 + [d.key for d in ds[2:]]

        # Inputs served from the archive: the follow-up is known before anything trains, so it goes first;
        # its own evaluations are served too where the archive has them.
        again = pool.evaluate([ds[0], ds[1], designs(7)[6]], 10, follow_up=FollowUp(2, best_again))
        assert seen[-1] == [(ds[0].key, True), (ds[1].key, True)]
        assert [r.cached for r in again] == [True, True, False, True, True] and len(calls(flag_dir)) == 9
        assert pool.evaluate(ds[:2], 10, follow_up=FollowUp(2, lambda results: [])) == pool.evaluate(ds[:2], 10)
        with pytest.raises(ValueError, match="follow_up must be a FollowUp on at most the call's 2 designs"):
            pool.evaluate(ds[:2], 10, follow_up=FollowUp(3, best_again))
        with pytest.raises(TypeError, match="follow-up budgets must hold ints, got 10.5"):
            pool.evaluate(ds[:2], 10, follow_up=FollowUp(2, lambda results: [(ds[0], 10.5, 1)]))


def test_a_follow_up_waits_for_a_retried_input_and_takes_a_failed_one_as_it_is(flag_dir):
    ds = designs(4)
    seen = []

    def one_more(results):
        seen.append([r.status for r in results])
        return [(ds[3], 10, 0)]

    behaviour = {ds[0].key: "die_once", ds[1].key: "raise"}
    with EvaluationPool(Scripted(behaviour, flag_dir), backend="process", num_workers=2) as pool:
        results = pool.evaluate(ds[:3], 10, follow_up=FollowUp(2, one_more))
    assert seen == [["ok", "failed"]]   # the died-once design's retry, not its death, was waited for
    assert [r.design_key for r in results] == [d.key for d in ds] and results[3].ok
    assert pool.last_stats.retries == 1 and pool.last_stats.failed == 1


_VICTIM = """
import sys
sys.path.insert(0, sys.argv[1])
from test_pool import Scripted, designs
from robonet.evaluation import DesignArchive, EvaluationPool
with DesignArchive(sys.argv[2], run_id="killed") as arch:
    EvaluationPool(Scripted({}, sys.argv[3], delay_s=0.1), backend="serial", archive=arch).evaluate(designs(20), 100)
"""


def _rows(path):
    if not path.exists():
        return 0
    with contextlib.closing(sqlite3.connect(path)) as con:
        try:
            return con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
        except sqlite3.OperationalError:  # the table is not there yet
            return 0


def test_a_run_killed_mid_batch_resumes_from_the_archive(tmp_path):
    path, flags = tmp_path / "run.sqlite", tmp_path / "flags"
    flags.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", _VICTIM, str(Path(__file__).parent), str(path), str(flags)])
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and _rows(path) < 5:
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with DesignArchive(path, run_id="resumed") as arch:
        done_before = len(arch)
        assert 5 <= done_before < 20 and arch.integrity_check() == "ok"
        with EvaluationPool(Scripted({}, flags), backend="serial", archive=arch) as pool:
            results = pool.evaluate(designs(20), 100)
        assert all(r.ok for r in results) and [r.design_key for r in results] == [d.key for d in designs(20)]
        assert pool.last_stats.cache_hits == done_before and pool.last_stats.evaluated == 20 - done_before
        assert arch.runs() == {"killed": done_before, "resumed": 20 - done_before}
        trained = calls(flags)
        # Each design trained once, but the one the kill interrupted (it was never committed) twice.
        assert set(trained) == {d.key for d in designs(20)} and len(trained) in (20, 21)


def test_pool_rejects_bad_input(flag_dir):
    with pytest.raises(ValueError, match="backend 'threads'"):
        EvaluationPool(Scripted({}, flag_dir), backend="threads")
    with pytest.raises(TypeError, match="not picklable"):
        EvaluationPool(lambda d, t, b, s: None, backend="process")
    with EvaluationPool(Scripted({}, flag_dir), backend="serial") as pool:
        with pytest.raises(ValueError, match="one per design"):
            pool.evaluate(designs(2), [10, 20, 30])
        with pytest.raises(ValueError, match="positive timesteps, got 0"):
            pool.evaluate(designs(1), 0)
        with pytest.raises(TypeError, match="terrain must be"):
            pool.evaluate(designs(1), 10, terrain=3)
        with pytest.raises(TypeError, match="RobotDesign or design JSON"):
            pool.evaluate([42], 10)
        assert pool.evaluate([], []) == []


def test_designs_may_arrive_as_json_and_budgets_as_numpy_ints(flag_dir):
    import numpy as np

    ds = designs(2)
    with EvaluationPool(Scripted({}, flag_dir), backend="serial") as pool:
        results = pool.evaluate([d.to_json() for d in ds], np.array([10, 10]), seed=np.int64(4))
    assert [type(r.budget) for r in results] == [int, int] and results[0].seed == 4
    assert [r.design_key for r in results] == [d.key for d in ds] and all(math.isfinite(r.final_return)
                                                                          for r in results)


# -- the real evaluator through the pool -----------------------------------------------------
def _ppo_and_designs():
    from robonet.envs.presets import ant_v5_design
    from robonet.evaluation.ppo import PPOConfig, PPOEvaluator

    ant = ant_v5_design()
    three_legs = ant.remove((3, 0, 0)).remove((3, 0)).remove((3,))
    return PPOEvaluator(PPOConfig.from_dict(SMALL_PPO)), [ant, three_legs]


def _serial_with_one_thread(evaluator, ds, budgets):
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the workers, so that the floating-point sums agree
    try:
        with EvaluationPool(evaluator, backend="serial") as pool:
            return pool.evaluate(ds, budgets, seed=3)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_process_backend_runs_ppo_and_matches_serial(tmp_path):
    evaluator, ds = _ppo_and_designs()
    budgets = [384, 512]
    with DesignArchive(tmp_path / "ppo.sqlite") as arch, \
            EvaluationPool(evaluator, backend="process", num_workers=2, archive=arch) as pool:
        results = pool.evaluate(ds, budgets, seed=3)
        assert pool.evaluate(ds, budgets, seed=3) == [dataclasses.replace(r, cached=True) for r in results]
    assert all(r.ok for r in results) and pool.total_stats.cache_hits == 2
    serial = _serial_with_one_thread(evaluator, ds, budgets)
    assert [r.returns for r in results] == [r.returns for r in serial]


# -- seeds and cache modes -------------------------------------------------------------------
def test_distinct_seeds_for_one_design_are_replicates_or_an_error(tmp_path):
    d = designs(1)[0]
    flags = tmp_path / "flags"
    flags.mkdir()
    with EvaluationPool(Scripted({}, flags), backend="serial") as pool:
        with pytest.raises(ValueError, match="seeds 11 and 22 in one call.*replicates=k"):
            pool.evaluate([d, d, d], 100, seed=[11, 22, 33])
        assert calls(flags) == []  # refused before anything trained
        same = pool.evaluate([d, d], 100, seed=[5, 5])  # the same seed twice is one evaluation, as before
        assert [r.cached for r in same] == [False, True] and len(calls(flags)) == 1

    with DesignArchive(tmp_path / "a.sqlite") as arch, \
            EvaluationPool(Scripted({}, flags), backend="serial", archive=arch, seed_in_key=True) as pool:
        results = pool.evaluate([d, d, d], 100, seed=[11, 22, 33])
        assert [r.seed for r in results] == [11, 22, 33] and not any(r.cached for r in results)
        assert [r.final_return for r in results] == [score(d, s) for s in (11, 22, 33)]
        assert len(arch) == 3 and len(calls(flags)) == 4
        again = pool.evaluate([d, d], 100, seed=[22, 44])  # each seed is cached under its own key
        assert [r.cached for r in again] == [True, False] and again[0].final_return == score(d, 22)
        assert len(calls(flags)) == 5

    with DesignArchive(tmp_path / "b.sqlite") as arch, \
            EvaluationPool(Scripted({}, flags), backend="serial", archive=arch) as pool:
        two = designs(2)
        reps = pool.evaluate(two, [100, 200], seed=[0, 10], replicates=3)
        assert [(r.design_key, r.budget, r.seed) for r in reps] == [
            (two[0].key, 100, 0), (two[0].key, 100, 1), (two[0].key, 100, 2),
            (two[1].key, 200, 10), (two[1].key, 200, 11), (two[1].key, 200, 12)]
        assert pool.last_stats.evaluated == 6 and len(arch) == 6
        assert all(r.cached for r in pool.evaluate(two[:1], 100, seed=0, replicates=3))
        with pytest.raises(ValueError, match="replicates must be an int >= 1"):
            pool.evaluate(two, 100, replicates=0)


def test_cache_modes_never_serve_what_they_must_not(tmp_path):
    ds = designs(2)
    flags = tmp_path / "flags"
    flags.mkdir()
    path = tmp_path / "a.sqlite"
    with DesignArchive(path, run_id="candidates") as arch, \
            EvaluationPool(Scripted({}, flags), backend="serial", archive=arch) as pool:
        pool.evaluate(ds, 100)
    assert len(calls(flags)) == 2
    with DesignArchive(path, run_id="final") as arch:
        with EvaluationPool(Scripted({}, flags), backend="serial", archive=arch, cache="run") as pool:
            first = pool.evaluate(ds, 100)  # another run's rows are not this run's: trained again
            assert not any(r.cached for r in first) and len(calls(flags)) == 4
            assert all(r.cached for r in pool.evaluate(ds, 100))  # its own rows are (a resumed final stage)
            assert not any(r.cached for r in pool.evaluate(ds, 100, cache="off")) and len(calls(flags)) == 6
        with EvaluationPool(Scripted({}, flags), backend="serial", archive=arch, cache="off") as pool:
            assert not any(r.cached for r in pool.evaluate(ds, 100)) and len(calls(flags)) == 8
            assert all(r.cached for r in pool.evaluate(ds, 100, cache="archive"))
        assert arch.runs() == {"candidates": 2, "final": 6}  # every trained result is committed, whatever the mode
    with pytest.raises(ValueError, match="cache 'never' is not allowed"):
        EvaluationPool(Scripted({}, flags), backend="serial", cache="never")


# -- signals and orphans ---------------------------------------------------------------------
def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_a_worker_ignores_sigint_and_close_kills_a_busy_one_at_once(tmp_path):
    ds = designs(2)
    flags = tmp_path / "flags"
    flags.mkdir()
    with EvaluationPool(Scripted({ds[1].key: "hang"}, flags, delay_s=1.0), backend="process",
                        num_workers=1) as pool:
        pool.evaluate(ds[:1], 10)  # the worker is up
        (worker,) = pool.pids()
        os.kill(worker, signal.SIGINT)  # what Ctrl-C sends to the whole process group
        results = pool.evaluate(ds[:1], 20)
        assert results[0].ok and pool.pids() == [worker] and pool.last_stats.retries == 0  # it went on working

        # A call interrupted while a worker is busy (Ctrl-C lands in the parent) leaves it busy...
        def interrupt(*_):
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGALRM, interrupt)
        signal.setitimer(signal.ITIMER_REAL, 1.5)
        try:
            with pytest.raises(KeyboardInterrupt):
                pool.evaluate(ds[1:], 10)  # the hanging design
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
        start = time.monotonic()
    assert time.monotonic() - start < 2.0 and not _alive(worker)  # ...and close() kills it at once


_ORPHAN_MAKER = """
import sys, time
sys.path.insert(0, sys.argv[1])
from test_pool import Scripted, designs
from robonet.evaluation import EvaluationPool
pool = EvaluationPool(Scripted({designs(2)[1].key: "hang"}, sys.argv[2]), backend="process", num_workers=2)
pool.evaluate(designs(1), 10)
print(*pool.pids(), flush=True)
pool.evaluate(designs(2), 10)  # the second design hangs: its worker is busy when we are killed
"""


def test_workers_exit_soon_after_their_parent_is_killed(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_MAKER, str(Path(__file__).parent), str(tmp_path)],
                              stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert workers and all(_alive(p) for p in workers)
        time.sleep(1.0)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "a worker outlived its killed parent"


@dataclasses.dataclass
class Versioned:
    """A picklable evaluator whose tag and output carry a version: which one a worker holds shows."""

    version: int

    @property
    def tag(self):
        return f"versioned-v{self.version}"

    def __call__(self, design, terrain, budget, seed):
        return EvaluationResult(design.key, design.to_json(), terrain, budget, seed, timesteps=[float(budget)],
                                returns=[float(self.version)], distances=[0.0], episodes=[1],
                                final_return=float(self.version), final_distance=0.0, timesteps_spent=budget)


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_a_new_evaluator_reaches_running_workers_and_keys_the_cache(tmp_path, backend):
    ds = designs(3)
    with DesignArchive(tmp_path / "a.sqlite") as archive, \
            EvaluationPool(Versioned(0), backend=backend, num_workers=2, archive=archive) as pool:
        assert [r.final_return for r in pool.evaluate(ds, 100)] == [0.0, 0.0, 0.0]
        pids = pool.pids() if backend == "process" else []
        pool.set_evaluator(Versioned(1))
        again = pool.evaluate(ds, 100)
        assert [r.final_return for r in again] == [1.0, 1.0, 1.0]            # not the v0 rows from the archive
        assert {r.evaluator for r in again} == {"versioned-v1"} and pool.last_stats.cache_hits == 0
        assert pool.pids() == pids                                           # the same workers, not new ones
        pool.set_evaluator(Versioned(0))
        assert [r.cached for r in pool.evaluate(ds, 100)] == [True, True, True]   # v0's rows are v0's cache
