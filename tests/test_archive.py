"""EvaluationResult's JSON form and the SQLite DesignArchive: caching, resuming, and surviving kill -9."""

import json
import math
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import textwrap

import pytest

from robonet.envs.presets import ant_v5_design
from robonet.evaluation import ArchiveError, DesignArchive, EvaluationResult
from robonet.evaluation.archive import archived_rows, design_hash
from robonet.evaluation.result import final_figures

ANT = ant_v5_design()


def make_result(**kw):
    base = dict(design_key=ANT.key, design_json=ANT.to_json(), terrain="flat", budget=1000, seed=3,
                timesteps=[200.0, 400.0], returns=[1.5, 2.5], distances=[0.1, 0.3], episodes=[2, 1],
                final_return=2.5, final_distance=0.3, timesteps_spent=1024, wall_s=1.25, evaluator="ppo-test")
    base.update(kw)
    return EvaluationResult(**base)


# -- EvaluationResult ------------------------------------------------------------------------
def test_result_json_roundtrip_and_pickle():
    r = make_result()
    d = r.to_dict()
    text = json.dumps(d, allow_nan=False)  # strictly JSON
    back = EvaluationResult.from_dict(json.loads(text))
    assert back == r
    assert pickle.loads(pickle.dumps(r)) == r


def test_failed_result_has_nan_finals_that_survive_json():
    r = make_result(timesteps=[], returns=[], distances=[], episodes=[], final_return=float("nan"),
                    final_distance=float("nan")).failed("RuntimeError: boom")
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["final_return"] is None and d["status"] == "failed" and d["error"] == "RuntimeError: boom"
    back = EvaluationResult.from_dict(d)
    assert math.isnan(back.final_return) and not back.ok


def test_result_rejects_bad_input():
    with pytest.raises(ValueError, match="status 'done'"):
        make_result(status="done")
    with pytest.raises(ValueError, match="equal lengths"):
        make_result(returns=[1.0])
    with pytest.raises(ValueError, match="unknown EvaluationResult fields"):
        EvaluationResult.from_dict({**make_result().to_dict(), "reward": 1.0})


def test_check_finite_flags_nan_curves():
    assert make_result().check_finite().ok
    bad = make_result(returns=[1.0, float("nan")]).check_finite()
    assert bad.status == "failed" and "non-finite" in bad.error
    assert bad.returns[1] != bad.returns[1]  # the partial curve is kept for the record


def test_final_figures_weights_the_last_window_by_episodes():
    # budget 1000, window 10%: the points at t >= 900 count, weighted by episodes (1 and 3).
    ret, dist = final_figures([500.0, 900.0, 1000.0], [0.0, 2.0, 6.0], [0.0, 1.0, 3.0], [5, 1, 3], 1000, 0.1)
    assert ret == pytest.approx((2.0 * 1 + 6.0 * 3) / 4) and dist == pytest.approx((1.0 + 9.0) / 4)
    assert math.isnan(final_figures([], [], [], [], 1000)[0])


# -- DesignArchive ---------------------------------------------------------------------------
def test_archive_is_wal_and_roundtrips(tmp_path):
    with DesignArchive(tmp_path / "a.sqlite", run_id="run1") as arch:
        row = arch.add(make_result())
        assert row == 1 and len(arch) == 1
        mode = arch._conn.execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"
        got = arch.lookup(ANT.to_json(), "flat", 1000, "ppo-test")
        assert got == make_result()
        assert arch.results(run_id="run1") == [make_result()]


def test_lookup_key_is_design_terrain_budget_evaluator_not_seed(tmp_path):
    with DesignArchive(tmp_path / "a.sqlite") as arch:
        arch.add(make_result())
        text = ANT.to_json()
        assert arch.lookup(text, "flat", 1000, "ppo-test") is not None
        assert arch.lookup(text, "incline", 1000, "ppo-test") is None
        assert arch.lookup(text, "flat", 2000, "ppo-test") is None
        assert arch.lookup(text, "flat", 1000, "other-config") is None
        other = ANT.remove((0, 0, 0))
        assert arch.lookup(other.to_json(), "flat", 1000, "ppo-test") is None
        # Whitespace and key order do not change the design's identity.
        assert arch.lookup(json.dumps(json.loads(text), indent=2), "flat", 1000, "ppo-test") is not None


def test_lookup_returns_the_latest_and_can_skip_failures(tmp_path):
    with DesignArchive(tmp_path / "a.sqlite") as arch:
        arch.add(make_result(final_return=1.0))
        arch.add(make_result().failed("boom"))
        assert arch.lookup(ANT.to_json(), "flat", 1000, "ppo-test").status == "failed"
        assert arch.lookup(ANT.to_json(), "flat", 1000, "ppo-test", include_failed=False).final_return == 1.0


def test_a_later_run_resumes_from_the_file(tmp_path):
    path = tmp_path / "a.sqlite"
    with DesignArchive(path, run_id="first") as arch:
        arch.add(make_result())
        arch.add(make_result(budget=2000, timesteps_spent=2048))
    with DesignArchive(path, run_id="second") as arch:
        assert arch.lookup(ANT.to_json(), "flat", 2000, "ppo-test").timesteps_spent == 2048
        arch.add(make_result(terrain="incline"))
        assert arch.runs() == {"first": 2, "second": 1}
        assert arch.timesteps_spent("first") == 1024 + 2048
        assert [r.terrain for r in arch.results()] == ["flat", "flat", "incline"]


def test_archive_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="in-memory"):
        DesignArchive(":memory:")
    with DesignArchive(tmp_path / "a.sqlite") as arch:
        with pytest.raises(TypeError, match="EvaluationResult"):
            arch.add({"design_key": "x"})
        with pytest.raises(TypeError, match="not picklable"):
            pickle.dumps(arch)


def test_design_hash_ignores_formatting():
    text = ANT.to_json()
    assert design_hash(text) == design_hash(json.dumps(json.loads(text), indent=1, sort_keys=True))
    assert design_hash(text) != design_hash(ANT.remove((0, 0, 0)).to_json())


_WRITER = textwrap.dedent("""
    import sys
    from robonet.envs.presets import ant_v5_design
    from robonet.evaluation import DesignArchive, EvaluationResult
    d = ant_v5_design()
    arch = DesignArchive(sys.argv[1], run_id="victim")
    n = 4000  # big rows, so that the kill is likely to land inside a write
    i = 0
    while True:
        r = EvaluationResult(d.key, d.to_json(), "flat", 1000 + i, i, timesteps=[float(t) for t in range(n)],
                             returns=[float(i)] * n, distances=[0.5] * n, episodes=[1] * n, final_return=float(i),
                             final_distance=0.5, timesteps_spent=i, wall_s=0.1)
        row = arch.add(r)
        print(row, i, flush=True)
        i += 1
""")


def test_archive_survives_kill_9_mid_write(tmp_path):
    path = tmp_path / "crash.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    committed = []
    try:
        for line in proc.stdout:
            row, i = map(int, line.split())
            committed.append((row, i))
            if len(committed) >= 25:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and len(committed) == 25
    with DesignArchive(path, run_id="after") as arch:
        assert arch.integrity_check() == "ok"
        rows = {r.seed: r for r in arch.results(run_id="victim")}
        assert len(rows) >= 25  # rows committed after the last line we read may be there too
        for _row, i in committed:
            r = rows[i]
            assert r.budget == 1000 + i and r.final_return == float(i) and len(r.returns) == 4000
            assert r.returns[-1] == float(i) and r.timesteps[-1] == 3999.0
        assert sorted(rows) == list(range(len(rows)))  # no gap, no half row
        assert arch.add(make_result()) > max(row for row, _ in committed)  # the file is writable again
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA quick_check").fetchone()[0] == "ok"
    con.close()


def test_lookup_by_seed_and_by_run(tmp_path):
    path = tmp_path / "a.sqlite"
    with DesignArchive(path, run_id="first") as arch:
        arch.add(make_result(seed=1, final_return=1.0))
        arch.add(make_result(seed=2, final_return=2.0))
    with DesignArchive(path, run_id="second") as arch:
        text = ANT.to_json()
        assert arch.lookup(text, "flat", 1000, "ppo-test").final_return == 2.0  # the latest, any seed
        assert arch.lookup(text, "flat", 1000, "ppo-test", seed=1).final_return == 1.0
        assert arch.lookup(text, "flat", 1000, "ppo-test", seed=3) is None
        assert arch.lookup(text, "flat", 1000, "ppo-test", run_id=arch.run_id) is None  # not this run's rows
        arch.add(make_result(seed=1, final_return=5.0))
        assert arch.lookup(text, "flat", 1000, "ppo-test", run_id="second").final_return == 5.0
        assert arch.lookup(text, "flat", 1000, "ppo-test", seed=2, run_id="second") is None


def _files(directory):
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in directory.iterdir()}


def _sound_archive(path, rows=40):
    with DesignArchive(path, run_id="sound") as arch:
        for i in range(rows):
            arch.add(make_result(budget=1000 + i, timesteps=[float(t) for t in range(300)], returns=[1.0] * 300,
                                 distances=[0.1] * 300, episodes=[1] * 300))
    return path.read_bytes()


@pytest.mark.parametrize("damage, message", [
    ("random", "is not a SQLite database"),
    ("truncated", "is damaged or truncated (SQLite: database disk image is malformed)"),
    ("header_only", "is damaged or truncated"),
    ("foreign", "has an 'evaluations' table without the columns"),
    ("directory", "is a directory"),
])
def test_a_bad_archive_file_is_one_line_and_left_untouched(tmp_path, damage, message):
    path = tmp_path / "archive.sqlite"
    if damage == "directory":
        path.mkdir()
    elif damage == "foreign":
        con = sqlite3.connect(path)
        con.execute("CREATE TABLE evaluations (id INTEGER, note TEXT)")
        con.commit()
        con.close()
    else:
        data = _sound_archive(tmp_path / "sound.sqlite")
        (tmp_path / "sound.sqlite").unlink()
        path.write_bytes({"random": os.urandom(len(data)), "truncated": data[: len(data) // 2],
                          "header_only": data[:100]}[damage])
    before = _files(tmp_path) if damage != "directory" else {}
    with pytest.raises(ArchiveError) as err:
        DesignArchive(path)
    text = str(err.value)
    assert message in text and str(path) in text and "\n" not in text
    if damage != "directory":
        assert _files(tmp_path) == before  # not modified, and no -wal/-shm side files either


def test_an_empty_file_is_a_new_archive(tmp_path):
    path = tmp_path / "archive.sqlite"
    path.write_bytes(b"")
    with DesignArchive(path) as arch:
        arch.add(make_result())
        assert len(arch) == 1
    assert archived_rows(path) == 1
