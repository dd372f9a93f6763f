import csv
import json
import math

import pytest

from robonet import cli
from robonet.core import config as cfg
from robonet.envs.presets import ant_v5_design, ant_v5_space
from robonet.experiments.toy import plot_designs, toy_space
from robonet.rewards.chain import chain_length, chain_log_reward, max_chain_length

R2 = math.sqrt(2)


def longest_toy_design(space, slots=(0, 1, 2, 0, 1, 2)):
    d, path = space.initial_design(), (0,)
    for s in slots:
        d = d.attach(path, s, length=space.values("length")[-1], size=space.values("size")[s % 5])
        path += (s,)
    return d


def test_chain_lengths_and_the_computed_maximum():
    space = toy_space(cfg.resolve("recipes/toy.yaml").space)
    assert max_chain_length(space) == pytest.approx(7 * 0.4 * R2)      # the neck and six links at 0.4√2
    best = longest_toy_design(space)
    assert chain_length(best) == pytest.approx(max_chain_length(space))
    assert chain_length(space.initial_design()) == pytest.approx(0.4 * R2)
    assert chain_log_reward([best], scale=10.0, beta=2.0).item() == pytest.approx(2 * math.log(39.598), abs=1e-4)
    # Ant-v5: aux, thigh and shin (which has no slots), so the chain stops at three links whatever max_nodes says.
    assert max_chain_length(ant_v5_space()) == pytest.approx(3 * 0.4 * R2)
    assert chain_length(ant_v5_design()) == pytest.approx(0.8 * R2)


def test_toy_run_writes_its_outputs_and_resumes(tmp_path):
    out = tmp_path / "run"
    args = ["run", "recipes/toy.yaml", "--out", str(out), "--seed", "1", "--profile", "quick",
            "--set", "generator.iterations=12", "--set", "generator.batch_size=8", "--set", "generator.checkpoint_every=6",
            "--set", "generator.progress=false"]
    assert cli.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("max_length", "final_batch_median_length", "final_batch_distinct_optimal", "iterations", "wall_s"):
        assert key in summary
    assert summary["iterations"] == 12 and summary["max_length"] == pytest.approx(7 * 0.4 * R2)
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == list(range(1, 13))
    assert {"loss_tb", "log_z", "median_length", "distinct_optimal", "temperature"} <= set(rows[0])
    assert float(rows[0]["temperature"]) > float(rows[-1]["temperature"]) > 1.0     # the annealed schedule
    for png in ("median_length.png", "optimal_designs.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cfg.resolve(out / "config.yaml").generator.iterations == 12 and cfg.resolve(out / "config.yaml").seed == 1
    # --resume continues from the checkpoint (iteration 12) to the new total
    assert cli.main(args[:-8] + ["--set", "generator.iterations=18", "--set", "generator.batch_size=8",
                                 "--set", "generator.checkpoint_every=6", "--set", "generator.progress=false",
                                 "--resume"]) == 0
    with (out / "metrics.csv").open() as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == list(range(1, 19))


def test_optimal_designs_are_drawn(tmp_path):
    space = toy_space(cfg.resolve("recipes/toy.yaml").space)
    designs = [longest_toy_design(space), longest_toy_design(space, (2, 2, 1, 0, 0, 1))]
    plot_designs(designs, tmp_path / "a.png", max_chain_length(space))
    plot_designs([], tmp_path / "b.png", max_chain_length(space))
    assert (tmp_path / "a.png").stat().st_size > (tmp_path / "b.png").stat().st_size > 0
