"""Algorithm 1 end to end, at a size that runs in seconds: real PPO, real SQLite, real processes."""

import csv
import importlib.util
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _helpers import TINY

from robonet.core import config as cfg
from robonet.envs import DesignSpace
from robonet.evaluation import EvaluationResult
from robonet.experiments.codesign import design_seed, results_batch
from robonet.experiments.recipe import run

ROOT = Path(__file__).resolve().parents[1]



def _config(**sections):
    raw = cfg.deep_merge(TINY, sections)
    return cfg.from_dict(cfg.experiment_module("codesign").Config, raw)


def _check_artefacts(out: Path, iterations: int, loss=("loss_tb", "log_z")):
    for name in ("config.yaml", "archive.sqlite", "metrics.csv", "checkpoint.pt", "summary.json",
                 "reward_per_iteration.png", "best_so_far.png", "top_designs.png"):
        assert (out / name).is_file(), name
    assert cfg.resolve(out / "config.yaml").terrain.key == "flat"   # a run from Python is resumable as it stands
    assert list(out.rglob("events.out.tfevents*")), "no TensorBoard scalars"
    rows = (out / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + iterations
    header = rows[0].split(",")
    for column in (*loss, "temperature", "score_mean", "score_median", "score_max",
                   "distinct_designs", "timesteps_spent", "wall_s"):
        assert column in header, column
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == iterations and summary["best"]
    _check_summary_agrees_with_metrics(out, summary)
    for best in summary["best"]:
        assert best["budget"] == 768 and math.isfinite(best["final_return"])
        assert best["policy"] and (out / best["policy"]).is_file()
    return summary


def _check_summary_agrees_with_metrics(out: Path, summary: dict) -> None:
    """Every count of summary.json is the one metrics.csv and the archive give."""
    with (out / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    assert summary["iterations"] == len(rows) == int(last["iteration"])
    assert summary["candidate_timesteps"] == int(float(last["timesteps_spent"]))
    assert summary["total_timesteps"] == (summary["candidate_timesteps"] + summary["final_batch_timesteps"]
                                          + summary["second_look_timesteps"] + summary["final_training_timesteps"]
                                          + summary["quality_timesteps"] + summary.get("finetune_timesteps", 0))
    with sqlite3.connect(out / "archive.sqlite") as db:
        spent = dict(db.execute("SELECT run_id, SUM(timesteps_spent) FROM evaluations GROUP BY run_id").fetchall())
    seed = summary["seed"]
    assert spent[f"seed{seed}"] == summary["candidate_timesteps"]
    assert spent.get(f"seed{seed}-final-batch", 0) == summary["final_batch_timesteps"]
    assert spent.get(f"seed{seed}-second-look", 0) == summary["second_look_timesteps"]
    assert spent.get(f"seed{seed}-final", 0) == (summary["final_training_timesteps"] + summary["quality_timesteps"]
                                                 + summary["efficiency_timesteps"] + summary.get("finetune_timesteps", 0))
    assert summary["best_candidate_return"] == pytest.approx(float(last["best_return_so_far"]))
    assert summary["best_candidate_return"] == pytest.approx(max(float(r["return_max"]) for r in rows))
    # the best candidates of the whole run, by the score it optimises, beside the final top-k
    seen = summary["best_seen"]
    assert seen and [e["score"] for e in seen] == sorted((e["score"] for e in seen), reverse=True)
    assert seen[0]["score"] == pytest.approx(summary["best_candidate_score"]) == pytest.approx(
        float(last["best_score_so_far"]))
    assert summary["best_candidate_return"] >= max(e["return"] for e in seen)
    assert len({e["key"] for e in seen}) == len(seen) <= 2 and all(1 <= e["iteration"] <= len(rows) for e in seen)


def test_results_batch_pads_curves_and_keeps_failures():
    space = DesignSpace(max_nodes=3)
    d0 = space.initial_design()
    d1 = d0.attach_indices((), 0, (0, 0, 0, 2))
    ok = EvaluationResult(d1.key, d1.to_json(), "flat", 100, 0, timesteps=[10.0, 20.0], returns=[1.0, 3.0],
                          distances=[0.0, 0.1], episodes=[1, 1], timesteps_spent=100)
    bad = EvaluationResult(d0.key, d0.to_json(), "flat", 50, 0, status="failed", error="boom", timesteps_spent=7)
    batch = results_batch([d1, d0], [ok, bad], [100, 50])
    assert batch.batch_size == torch.Size([2])
    assert batch["curve_mask"].tolist() == [[True, True], [False, False]]
    assert batch["timesteps"].tolist() == [100.0, 7.0] and batch["budget"].tolist() == [100.0, 50.0]
    assert batch["cost_codes"].tolist() == [3.0, 0.0] and batch["ok"].tolist() == [True, False]
    assert design_seed(0, type(d1).from_json(d1.to_json())) == design_seed(0, d1) != design_seed(1, d1)


def test_tiny_run_serial_writes_every_artefact(tmp_path, capsys):
    summary = run(_config(final={"video_frames": 3, "quality_seeds": 1, "efficiency_points": [0.5]},
                          generator={"progress": True}), tmp_path / "run")
    _check_artefacts(tmp_path / "run", 2)
    assert summary["sampler"] == "gflownet"
    err = capsys.readouterr().err   # the plan, the measured estimate, the final stage and its utilisation
    heads = [line.split(":")[0] for line in err.replace("\r", "\n").splitlines()]
    assert {"plan", "estimate", "final stage"} <= set(heads)   # (their wording is tests/test_progress.py's)
    # the design quality: the best design's other K-training, which chose nothing
    quality = summary["design_quality"]
    assert quality == summary["best"][0]["quality"] and quality["seeds"] == 1
    assert quality["return_mean"] == pytest.approx(quality["returns"][0]) and quality["return_se"] is None
    assert summary["quality_timesteps"] == 2 * 768 and summary["final_training_timesteps"] == 2 * 768
    assert 0 < summary["final_utilisation"] <= 1.0
    from robonet.cli.report import report_text  # (the report every finished run prints says it too)

    (point,) = summary["sample_efficiency"]       # the best design once half the candidate timesteps were spent
    with (tmp_path / "run" / "metrics.csv").open(newline="") as f:
        spent = [float(r["timesteps_spent"]) for r in csv.DictReader(f)]
    assert point["iteration"] == next(i + 1 for i, t in enumerate(spent) if t >= 0.5 * spent[-1])
    assert (point["fraction"], point["quality"]["seeds"]) == (0.5, 1)
    assert summary["efficiency_timesteps"] == 768
    lines = report_text(tmp_path / "run", tradeoff=False).splitlines()
    assert (f"final stage: 5 K-trainings (4 of the finalists, 1 of the efficiency points), workers busy "
            f"{100 * summary['final_utilisation']:.0f} % of its wall time") in lines
    assert ("best design so far, its quality (sample efficiency): 50 % of the candidate timesteps (iteration "
            f"{point['iteration']}) {point['quality']['return_mean']:.1f}") in lines   # one seed: no s.e.
    try:  # final.video_frames films the best design: best.mp4, or one line where no GL context can be made
        import imageio.v2 as imageio

        with imageio.get_reader(tmp_path / "run" / "best.mp4", format="FFMPEG") as video:
            assert video.get_meta_data()["codec"] == "h264" and sum(1 for _ in video) == 3   # its len() is inf
    except (FileNotFoundError, OSError):
        assert "no video of the best design" in err


def test_tiny_run_with_a_shared_policy_propagates_and_fine_tunes_the_finals(tmp_path):
    out = tmp_path / "run"
    summary = run(_config(evaluation={"policy": "shared", "shared": {"hidden": 8}}), out)
    _check_artefacts(out, 2)
    with (out / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["shared_version"]) for r in rows] == [1, 2] and all(int(r["shared_merged"]) >= 1 for r in rows)
    assert summary["policy"] == "shared" and summary["shared_version"] == 2
    assert len(summary["best_finetuned"]) == len(summary["best"])
    for tuned in summary["best_finetuned"]:
        assert tuned["budget"] == 768 and math.isfinite(tuned["final_return"]) and (out / tuned["policy"]).is_file()
    with sqlite3.connect(out / "archive.sqlite") as db:
        tags = {t for (t,) in db.execute("SELECT DISTINCT evaluator FROM evaluations "
                                         "WHERE run_id IN ('seed0', 'seed0-final-batch')")}
    assert len(tags) == 2 and all("-v" in t for t in tags)         # versions 0 and 1 (the iterations; no final batch)


def test_finalists_come_from_the_whole_search_and_a_second_look_reranks_them(tmp_path):
    """By default the finalists are the best by score of every candidate the run scored; with more
    finalists than top_k each is trained again with another seed and ranked by its two scores' mean."""
    plain = run(_config(final={"budget": 0}), tmp_path / "plain")
    assert "final_batch_distinct" not in plain and plain["final_batch_timesteps"] == 0
    assert [e["key"] for e in plain["best"]] == [e["key"] for e in plain["best_seen"]]
    for e, seen in zip(plain["best"], plain["best_seen"]):   # nothing trained for K: the candidate's own figures
        assert e["candidate_score"] == seen["score"] and e["final_return"] == seen["return"]
        assert e["budget"] == seen["budget"]

    looked = run(_config(final={"budget": 0, "finalists": 4}), tmp_path / "looked")
    assert looked["second_look_timesteps"] > 0 and plain["second_look_timesteps"] == 0
    assert looked["best_seen"] == plain["best_seen"]   # the search itself is the same
    for e in looked["best"]:
        first = next(x["score"] for x in _record(tmp_path / "looked") if x["key"] == e["key"])
        assert e["candidate_score"] == pytest.approx((first + e["second_score"]) / 2)
        assert e["second_score"] != first              # another seed: another training
    _check_summary_agrees_with_metrics(tmp_path / "looked", looked)

    modelled = run(_config(final={"budget": 0, "finalists": 4, "rank_by": "model"}), tmp_path / "modelled")
    assert modelled["best_seen"] == plain["best_seen"] and modelled["second_look_timesteps"] > 0
    assert all(isinstance(e["model_mean"], float) for e in modelled["best"])   # ranked by the model's mean


def test_budget_total_cuts_the_search_so_that_the_run_stays_within_it(tmp_path):
    """budget.total bounds the whole run: the batch that no longer fits beside the most the final
    stage can spend is cut to the candidates that do, in the order sampled, and is the last."""
    free = run(_config(), tmp_path / "free")
    with (tmp_path / "free" / "metrics.csv").open(newline="") as f:
        spent = [int(float(r["timesteps_spent"])) for r in csv.DictReader(f)]
    reserved = 2 * 768   # top_k = 2 K-trainings, no second look, no quality trainings
    total = reserved + spent[0] + (spent[1] - spent[0]) // 2   # half of the second batch fits
    cut = run(_config(budget={"total": total}), tmp_path / "cut")
    assert cut["search_ended_by_budget"] and not free["search_ended_by_budget"]
    assert cut["total_timesteps"] <= total < free["total_timesteps"]
    assert spent[0] <= cut["candidate_timesteps"] < spent[1]
    _check_summary_agrees_with_metrics(tmp_path / "cut", cut)
    first = [e["key"] for e in _record(tmp_path / "free")]
    assert [e["key"] for e in _record(tmp_path / "cut")] == first[: len(_record(tmp_path / "cut"))]
    assert torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)["extra"]["search_ended"]
    from robonet.cli.report import report_text
    assert f"iterations: {cut['iterations']} (budget.total ended the search)" in report_text(tmp_path / "cut")

    with pytest.raises(ValueError, match="budget.total 1,000 leaves the search nothing"):
        _config(budget={"total": 1000})   # refused with the config, before anything is written
    from robonet.experiments.recipe import search_timesteps

    # A shared policy's fine-tune of each top-k counts too.
    assert search_timesteps(_config(budget={"total": 10_000}, evaluation={"policy": "shared"})) == 10_000 - 2 * 2 * 768


def test_a_tiny_run_with_the_active_sampler_logs_its_overhead(tmp_path, capsys):
    """generator.sampler: active end to end: after the first batch the model is fitted and the
    generator trained on its acquisition; each row holds the three parts of that work, which
    benchmarks/active_overhead.py reads as a share of the iteration's wall time."""
    summary = run(_config(generator={"sampler": "active", "active": {"steps": 2}}),
                  tmp_path / "run")
    assert summary["sampler"] == "active" and summary["best"]
    with (tmp_path / "run" / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["iteration"] for r in rows] == ["1", "2"]
    assert float(rows[0]["oversample_s"]) == 0.0                 # the first batch: no model yet to rank by
    assert all(float(r["oversample_s"]) > 0 and float(r["generator_s"]) > 0 for r in rows[1:])
    keys = [e["key"] for e in _record(tmp_path / "run")]
    assert len(keys) == len(set(keys))
    spec = importlib.util.spec_from_file_location("active_overhead", ROOT / "benchmarks" / "active_overhead.py")
    overhead = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(overhead)
    assert overhead.main([str(tmp_path / "run")]) == 0
    assert "share of an iteration's wall time, over 2 iterations" in capsys.readouterr().out


def _record(run_dir: Path) -> list[dict]:
    return torch.load(run_dir / "checkpoint.pt", weights_only=False)["extra"]["record"]["entries"]


def test_paper_algorithm1_takes_the_top_k_of_a_fresh_final_batch(tmp_path):
    summary = run(_config(final={"candidates": "batch"}), tmp_path / "run")
    assert summary["final_batch_distinct"] >= 1
    _check_summary_agrees_with_metrics(tmp_path / "run", summary)
    with sqlite3.connect(tmp_path / "run" / "archive.sqlite") as db:
        batch = {k for (k,) in db.execute("SELECT design_key FROM evaluations WHERE run_id='seed0-final-batch'")}
        scored = {k for (k,) in db.execute("SELECT design_key FROM evaluations WHERE run_id='seed0'")}
    assert {e["key"] for e in summary["best"]} <= batch | scored   # final-batch designs (archive hits included)


@pytest.mark.slow
def test_tiny_run_process_backend_and_random_search(tmp_path):
    summary = run(_config(evaluation={"backend": "process", "workers": 2}, generator={"sampler": "random"}),
                  tmp_path / "run")
    _check_artefacts(tmp_path / "run", 2, loss=())
    assert summary["sampler"] == "random"
    header = (tmp_path / "run" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert not [c for c in header if c.startswith("loss_") or c == "log_z"]   # it learns nothing: no loss logged


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["scratch", "shared"])
def test_resume_after_kill_9_continues_and_loses_no_evaluation(tmp_path, policy):
    recipe = tmp_path / "tiny.yaml"
    import yaml

    recipe.write_text(yaml.safe_dump(cfg.deep_merge(TINY, {"generator": {"iterations": 4},
                                                           "evaluation": {"policy": policy, "shared": {"hidden": 8}}})))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "robonet"]
    proc = subprocess.Popen([*cmd, "run", str(recipe), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:  # kill it once an iteration and more are committed
        rows = (out / "metrics.csv").read_text().count("\n") if (out / "metrics.csv").is_file() else 0
        if rows >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(out / "archive.sqlite") as db:
        before = db.execute("SELECT id, design_hash, budget, evaluator, seed FROM evaluations ORDER BY id").fetchall()
    resumed = subprocess.run([*cmd, "resume", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    with sqlite3.connect(out / "archive.sqlite") as db:
        after = db.execute("SELECT id, design_hash, budget, evaluator, seed FROM evaluations ORDER BY id").fetchall()
    assert after[: len(before)] == before                          # every committed evaluation survived
    # (a shared policy's versions are distinct keys, and so are a design's quality trainings' seeds)
    keys = [(h, b, e, seed) for _, h, b, e, seed in after]
    assert len(keys) == len(set(keys))                             # and none was trained twice
    resumed_summary = _check_artefacts(out, 4)

    # Everything a report shows is what an uninterrupted run of the same recipe shows, row by row:
    # only wall times and the per-session pool counters (an evaluation committed before the kill is
    # a cache hit after it) may differ.
    straight = tmp_path / "straight"   # in this process: `robonet run` is this call behind its command line
    run(cfg.resolve(recipe), straight)
    session = {"wall_s", "evaluated", "cache_hits"}

    def rows(run_dir):
        with (run_dir / "metrics.csv").open(newline="") as f:
            return [{k: v for k, v in r.items() if k not in session} for r in csv.DictReader(f)]

    assert rows(out) == rows(straight)
    with (out / "metrics.csv").open(newline="") as f:
        assert all(int(r["evaluated"]) + int(r["cache_hits"]) >= 1 for r in csv.DictReader(f))
    wall = {"generator_wall_s", "final_wall_s", "wall_s", "session_wall_s", "final_utilisation"}   # timings
    straight_summary = json.loads((straight / "summary.json").read_text())
    assert {k: v for k, v in resumed_summary.items() if k not in wall} == \
        {k: v for k, v in straight_summary.items() if k not in wall}
