"""The command line: bad input is one line on stderr and exit status 2; export and render work."""

import json

import pytest

from robonet import cli
from robonet.envs import ant_v5_design

FLAT = "recipes/flat.yaml"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "nope.yaml"], "recipe 'nope.yaml' does not exist"),
        (["run", FLAT, "--profile", "fast"], "unknown profile 'fast'; available: quick, random-search, vanilla-gflownet"),
        (["run", FLAT, "--set", "generator.lr=abc"], "generator.lr must be float, got 'abc'"),
        (["run", FLAT, "--set", "generator.iteratons=3"], "unknown key 'iteratons' in section 'generator'"),
        (["run", FLAT, "--set", "generator.sampler=greedy"], "generator.sampler must be one of 'gflownet', 'random'"),
        (["run", FLAT, "--set", "terrain.name=lava"], "unknown terrain 'lava'"),
        (["run", FLAT, "--set", "rewards=[{name: rat}]"], "unknown reward component 'rat'"),
        (["run", FLAT, "--workers", "0"], "--workers must be >= 1, got 0"),
        (["resume", "no/such/run"], "run directory 'no/such/run' does not exist"),
        (["report", "no/such/run"], "run directory 'no/such/run' does not exist"),
        (["render", "missing.json", "-o", "x.png"], "design file 'missing.json' does not exist"),
        (["train-design", "--design", "ant-v5", "--steps", "0"], "--steps must be a positive number"),
    ],
)
def test_bad_input_is_one_line_and_status_2(argv, message, tmp_path, capsys):
    if argv[0] == "run" and argv[1] == FLAT:
        argv = [*argv, "--out", str(tmp_path / "run")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err, err
    assert "Traceback" not in err


def test_export_requires_a_finished_run(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert cli.main(["export", str(tmp_path / "run")]) == 2
    assert "no summary.json" in capsys.readouterr().err


def test_render_a_design_file(tmp_path, capsys):
    design = tmp_path / "ant.json"
    design.write_text(ant_v5_design().to_json())
    assert cli.main(["render", str(design), "-o", str(tmp_path / "ant.png"), "--backend", "matplotlib"]) == 0
    assert (tmp_path / "ant.png").stat().st_size > 1000
    assert "matplotlib" in capsys.readouterr().out


def test_export_writes_xml_and_json_that_mujoco_loads(tmp_path):
    import mujoco

    run = tmp_path / "run"
    run.mkdir()
    best = [{"design": json.loads(ant_v5_design().to_json()), "final_return": 1.0, "final_distance": 0.5}]
    (run / "summary.json").write_text(json.dumps({"best": best}))
    assert cli.main(["export", str(run), "--top", "1"]) == 0
    model = mujoco.MjModel.from_xml_path(str(run / "export" / "design_1.xml"))
    assert model.nu == 8
    assert json.loads((run / "export" / "design_1.json").read_text())["nodes"][0]["path"] == []


def _codesign_run(path, seed, best_return, best_distance, workers, weight=20.0):
    """A finished run's two files that compare reads, written the way a run writes them."""
    from robonet import config as cfg

    path.mkdir(parents=True)
    c = cfg.resolve(FLAT, ["quick"], [f"seed={seed}", f"evaluation.workers={workers}",
                                       f"rewards=[{{name: rate}}, {{name: cost_penalty, weight: {weight}}}]"])
    cfg.save_config(c, path / "config.yaml")
    best = [{"final_return": best_return, "final_distance": best_distance}]
    (path / "summary.json").write_text(json.dumps({"best": best, "total_timesteps": 1000 + seed, "wall_s": 60.0}))
    rows = [f"{i},{10.0 * i},{best_return / 2}" for i in range(1, 5)]   # median scores 10..40 over 4 iterations
    (path / "metrics.csv").write_text("\n".join(["iteration,score_median,best_return_so_far", *rows]) + "\n")


def test_compare_pools_runs_that_differ_only_in_seed(tmp_path, capsys):
    from robonet.evaluation import EvaluationResult

    _codesign_run(tmp_path / "robonet" / "seed0", 0, 300.0, 10.0, workers=2)
    _codesign_run(tmp_path / "robonet" / "seed1", 1, 200.0, 6.0, workers=1)   # workers are not the experiment
    _codesign_run(tmp_path / "other" / "seed0", 0, 100.0, 1.0, workers=2, weight=5.0)
    for seed, ret in ((0, 250.0), (1, 150.0)):   # two trainings of one hand-made design, as train-design writes them
        design = ant_v5_design()
        r = EvaluationResult(design.key, design.to_json(), "flat", 100_000, seed, evaluator="ppo-x",
                             final_return=ret, final_distance=ret / 50, timesteps_spent=100_000, wall_s=30.0)
        (tmp_path / "ant" / f"seed{seed}").mkdir(parents=True)
        (tmp_path / "ant" / f"seed{seed}" / "result.json").write_text(json.dumps(r.to_dict()))
    runs = [str(tmp_path / d / s) for d, s in (("robonet", "seed0"), ("robonet", "seed1"), ("other", "seed0"),
                                                ("ant", "seed0"), ("ant", "seed1"))]
    assert cli.main(["compare", *runs, runs[0]]) == 0   # a run named twice counts once
    pooled = capsys.readouterr().out.split("repeated experiment")[1].splitlines()[1:]
    # mean ± standard error: (300, 200) -> 250 ± 50, (10, 6) -> 8 ± 2; the other weight stays apart
    assert [line.split()[1:6] for line in pooled] == [["2", "250.0", "±", "50.0", "8.00"],
                                                       ["1", "100.0", "1.00", "50.0", "20"],
                                                       ["2", "200.0", "±", "50.0", "4.00"]]
    assert pooled[0].split()[0].endswith("robonet") and pooled[2].split()[0].endswith("ant")
    # best candidate: the last best_return_so_far, (150, 100) -> 125 ± 25; median score: mean of the first / last 3
    assert pooled[0].split()[8:14] == ["125.0", "±", "25.0", "20", "→", "30"]
    assert cli.main(["compare", *runs, "--markdown"]) == 0
    table = capsys.readouterr().out.split("\n\n")[1].splitlines()
    assert table[1] == "|---|---|---|---|---|---|---|---|" and table[2].endswith("| 2 | 250.0 ± 50.0 | 8.00 ± 2.00 | 125.0 ± 25.0 | 20 → 30 | 1,000 | 60 |")


def test_a_closed_pipe_is_not_a_traceback(tmp_path):
    """`robonet compare ... | head -1`: the reader leaves early; robonet exits quietly with 141."""
    import subprocess
    import sys

    _codesign_run(tmp_path / "run", 0, 300.0, 10.0, workers=1)
    p = subprocess.Popen([sys.executable, "-m", "robonet.cli", "compare", str(tmp_path / "run")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # before robonet has imported anything, so its first print meets a closed pipe
    _, err = p.communicate(timeout=120)
    assert p.returncode == 141 and b"Traceback" not in err, err.decode()
