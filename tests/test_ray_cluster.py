"""An existing Ray cluster of two nodes, started with ``ray start`` as a user would: ``robonet run --backend ray
--set evaluation.address=auto`` runs on it and writes the archive the process backend writes for the same seed,
and the package reaches the workers through the job's runtime_env (the nodes run without it on their path).

Both nodes run on this machine, each with one CPU, in a process group of their own (``ray start --block``),
ended by their process ids in a ``finally``; nothing else's Ray is touched.
"""

import os
import secrets
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from _helpers import SMALL_PPO

from robonet.core import config as cfg

ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"

# One iteration of two candidates with tiny budgets; no final stage: the archive is what is compared.
RECIPE = {
    "experiment": "codesign", "seed": 3,
    "space": {"max_nodes": 3, "lengths": [0.3, 0.5], "sizes": [0.08], "gears": [60, 120], "costs": [1, 3]},
    "generator": {"batch_size": 2, "iterations": 1, "hidden": 16, "layers": 2, "progress": False},
    "evaluation": {"workers": 2, "ppo": SMALL_PPO},
    "budget": {"rule": "cost_coded", "base": 256, "per_cost": 64, "cap": 512, "granularity": 128},
    "rewards": [{"name": "rate", "mode": "projected", "full_budget": 2000},
                {"name": "log_reward", "kind": "exp", "scale": 0.05}],
    "final": {"budget": 0, "top_k": 1},
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Token authentication, Ray's default in the release installed here (2.61: `ray start` refuses to start without a
# token): one token shared by every node and every client of the cluster (a user sets it the same way, or with
# ~/.ray/auth_token). Releases without it ignore these variables.
AUTH = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}


def _node_env() -> dict:
    """The nodes' environment: without this checkout on PYTHONPATH, so their workers get robonet only as the
    job ships it (or as installed, which the worker-side check below tells apart)."""
    return {**{k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RAY_ADDRESS")}, **AUTH}


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([str(RAY), "start", "--block", "--num-cpus=1", "--disable-usage-stats",
                             "--node-ip-address=127.0.0.1", f"--object-store-memory={100 * 2**20}", *args],
                            env=_node_env(), cwd="/", start_new_session=True, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen) -> None:
    """End one ``ray start --block`` (it stops the node's processes), then its process group if anything is left."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("ray")
    if not RAY.is_file():
        pytest.skip(f"no ray command beside {sys.executable}")
    temp = Path(tempfile.mkdtemp(prefix="rn", dir="/tmp"))   # short: Ray's socket paths live under it
    address = f"127.0.0.1:{_free_port()}"
    nodes = [_start(["--head", f"--port={address.split(':')[1]}", "--include-dashboard=false",
                     f"--temp-dir={temp}"], temp / "head.log")]
    try:
        deadline = time.time() + 120
        while subprocess.run([str(RAY), "status", f"--address={address}"], env=_node_env(),
                             capture_output=True).returncode != 0:
            assert nodes[0].poll() is None and time.time() < deadline, (temp / "head.log").read_text()[-2000:]
            time.sleep(1)
        nodes.append(_start([f"--address={address}"], temp / "node.log"))
        yield address
    finally:
        for proc in reversed(nodes):
            _stop(proc)
        shutil.rmtree(temp, ignore_errors=True)


def _scores(run_dir: Path) -> list[tuple]:
    with sqlite3.connect(run_dir / "archive.sqlite") as db:
        return db.execute("SELECT design_key, budget, seed, status, final_return, final_distance, timesteps_spent, "
                          "curve FROM evaluations ORDER BY design_key, budget").fetchall()


def _robonet(*args: str, env: dict, cwd: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "robonet", *args], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=400)
    assert out.returncode == 0, out.stderr[-3000:]


@pytest.mark.slow
def test_a_run_on_an_existing_two_node_cluster_writes_the_process_backends_archive(cluster, tmp_path):
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text(yaml.safe_dump(RECIPE))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": cluster, "OMP_NUM_THREADS": "1", **AUTH}
    _robonet("run", str(recipe), "--backend", "ray", "--set", "evaluation.address=auto", "--out",
             str(tmp_path / "ray"), env=env, cwd=tmp_path)
    _robonet("run", str(recipe), "--backend", "process", "--out", str(tmp_path / "process"), env=env, cwd=tmp_path)
    on_cluster, in_processes = _scores(tmp_path / "ray"), _scores(tmp_path / "process")
    assert len(on_cluster) >= 2 and all(row[3] == "ok" for row in on_cluster), on_cluster   # the batch, the final one
    assert on_cluster == in_processes            # same designs, budgets, seeds, curves and scores
    assert cfg.resolve(tmp_path / "ray" / "config.yaml").evaluation.address == "auto"

    # The cluster's two nodes, and a worker's robonet: the copy the job shipped. Ray puts the driver's current
    # directory on its workers' path, so this driver runs in tmp_path, like the runs above.
    check = (
        "import ray, robonet\n"
        "from robonet.evaluation.backends import package_runtime_env\n"
        "ray.init(address='auto', runtime_env=package_runtime_env(), log_to_driver=False)\n"
        "print(sum(n['Alive'] for n in ray.nodes()), int(ray.cluster_resources()['CPU']))\n"
        "print(ray.get(ray.remote(num_cpus=1)(lambda: __import__('robonet').__file__).remote()))\n"
    )
    out = subprocess.run([sys.executable, "-c", check], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=200)
    assert out.returncode == 0, out.stderr[-3000:]
    counts, where = out.stdout.strip().splitlines()[-2:]
    assert counts == "2 2"                                        # two nodes of one CPU each
    assert "runtime_resources" in where and not where.startswith(str(ROOT)), where


@pytest.mark.slow
def test_a_pool_on_the_cluster_matches_serial_and_takes_a_new_evaluator(cluster, monkeypatch):
    """The pool's Ray backend alone: results in input order, the serial backend's curves for the same seed, and
    an evaluator changed mid-run reaches the running cluster through the object store."""
    import dataclasses

    from test_pool import _ppo_and_designs, _serial_with_one_thread

    from robonet.evaluation import EvaluationPool

    for name, value in AUTH.items():                     # this process is the cluster's client
        monkeypatch.setenv(name, value)
    evaluator, ds = _ppo_and_designs()
    budgets = [512, 384]
    with EvaluationPool(evaluator, backend="ray", address=cluster) as pool:
        assert pool.num_workers == 2                     # the cluster's CPUs, one per node
        results = pool.evaluate(ds, budgets, terrain="flat", seed=3)
        other = type(evaluator)(dataclasses.replace(evaluator.config, lr=3e-3))
        pool.set_evaluator(other)
        changed = pool.evaluate(ds[:1], budgets[:1], terrain="flat", seed=3)
    assert [r.status for r in results] == ["ok", "ok"], [r.error for r in results]
    assert [r.design_key for r in results] == [d.key for d in ds]
    assert [r.timesteps_spent for r in results] == budgets and results[0].evaluator == evaluator.tag
    assert [r.returns for r in results] == [r.returns for r in _serial_with_one_thread(evaluator, ds, budgets)]
    assert changed[0].evaluator == other.tag != evaluator.tag
    assert changed[0].returns == _serial_with_one_thread(other, ds[:1], budgets[:1])[0].returns
