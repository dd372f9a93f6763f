"""The command line: bad input is one line on stderr and exit status 2; export and render work."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _helpers import finished_codesign_run, finished_training

from robonet import cli
from robonet.envs import ant_v5_design

ROOT = Path(__file__).resolve().parents[1]
FLAT = str(ROOT / "recipes" / "flat.yaml")
TOY = str(ROOT / "recipes" / "toy.yaml")
TINY_TOY = ["--set", "generator.iterations=3", "--set", "generator.batch_size=4", "--set", "generator.progress=false",
            "--set", "generator.checkpoint_every=1"]


def _toy_config(path, tiny=False):
    from robonet.core import config as cfg

    overrides = [TINY_TOY[i + 1] for i in range(0, len(TINY_TOY), 2)] if tiny else []
    cfg.save_config(cfg.resolve(TOY, (), overrides), path)


def _checkpoint_bytes():
    import io

    import torch

    buffer = io.BytesIO()
    torch.save({"iteration": 2, "weights": torch.zeros(2000)}, buffer)
    return buffer.getvalue()


def _archive_bytes(tmp):
    from robonet.evaluation import DesignArchive, EvaluationResult

    path = tmp / "scratch.sqlite"
    d = ant_v5_design()
    with DesignArchive(path) as arch:
        for i in range(30):
            arch.add(EvaluationResult(d.key, d.to_json(), "flat", 100 + i, 0, timesteps=[1.0] * 200,
                                      returns=[1.0] * 200, distances=[0.0] * 200, episodes=[1] * 200))
    data = path.read_bytes()
    path.unlink()
    return data


def _inputs(tmp):
    """The bad (and a few good) inputs the table below points at, relative to ``tmp`` (the cwd)."""
    rnd = bytes(range(128, 256)) * 8
    (tmp / "afile").write_text("not a directory\n")
    (tmp / "random.bin").write_bytes(rnd)
    (tmp / "bad.yaml").write_text("a: [1, 2\n")
    (tmp / "list.yaml").write_text("- 1\n- 2\n")
    (tmp / "j.json").write_text('{"a": 1}')
    (tmp / "notjson.json").write_text("{not json")
    (tmp / "design.json").write_text(ant_v5_design().to_json())
    (tmp / "ppo_unknown.yaml").write_text("lrr: 0.1\n")
    (tmp / "adir.png").mkdir()
    for name in ("held", "noconfig", "emptyckpt", "truncckpt", "randckpt", "randarch", "truncarch", "finished",
                 "badconfig", "unknownkey", "garbage_summary", "nobest", "badbest", "trained"):
        (tmp / name).mkdir()
    for name in ("held", "emptyckpt", "truncckpt", "randckpt", "randarch", "truncarch", "finished"):
        _toy_config(tmp / name / "config.yaml")
    (tmp / "held" / "metrics.csv").write_text("iteration,loss_tb\n1,0.5\n")
    (tmp / "noconfig" / "metrics.csv").write_text("iteration\n1\n")
    ckpt = _checkpoint_bytes()
    (tmp / "emptyckpt" / "checkpoint.pt").write_bytes(b"")
    (tmp / "truncckpt" / "checkpoint.pt").write_bytes(ckpt[: len(ckpt) // 2])
    (tmp / "randckpt" / "checkpoint.pt").write_bytes(rnd)
    archive = _archive_bytes(tmp)
    (tmp / "randarch" / "archive.sqlite").write_bytes(rnd * 8)
    (tmp / "truncarch" / "archive.sqlite").write_bytes(archive[: len(archive) // 2])
    best = [{"design": json.loads(ant_v5_design().to_json()), "final_return": 1.0, "final_distance": 0.5}]
    (tmp / "finished" / "summary.json").write_text(json.dumps({"best": best}))   # a toy config: no terrain
    (tmp / "badconfig" / "config.yaml").write_bytes(rnd)
    (tmp / "unknownkey" / "config.yaml").write_text("experiment: toy\ngenerator: {iteratons: 3}\n")
    (tmp / "garbage_summary" / "summary.json").write_text("{oops")
    (tmp / "nobest" / "summary.json").write_text('{"iterations": 1}')
    (tmp / "badbest" / "summary.json").write_text('{"best": [{"design": {"a": 1}}]}')
    (tmp / "trained" / "result.json").write_text("{}")
    (tmp / "boom.py").write_text("1 / 0\n")
    (tmp / "badimports.yaml").write_text("experiment: toy\nimports: [nosuch.py]\n")
    (tmp / "importstext.yaml").write_text("experiment: toy\nimports: mymodule\n")


def _snapshot(root):
    """Every path under ``root`` with its content and modification time (directories: their names)."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        out[rel] = ("dir",) if path.is_dir() else (path.read_bytes(), path.stat().st_mtime_ns)
    return out


TD = ["train-design", "--design", "ant-v5", "--steps", "64"]   # a short one, should a check ever be missing
# (argv, what the line says after "robonet: error: ", [a later part of it])
BAD_INPUTS = [
    (["run", "nope.yaml"], "recipe 'nope.yaml' does not exist"),
    (["run", FLAT, "--profile", "fast"], "unknown profile 'fast'; available: active, paper-algorithm1, quick, random-search, shared-policy, transform2act, vanilla-gflownet"),
    (["run", FLAT, "--set", "generator.lr=abc"], "generator.lr must be float, got 'abc'"),
    (["run", FLAT, "--set", "generator.iteratons=3"], "unknown key 'iteratons' in section 'generator'"),
    (["run", FLAT, "--set", "generator.sampler=greedy"], "generator.sampler must be one of 'gflownet', 'random'"),
    (["run", TOY, "--set", "generator.loss=fm"], "generator.loss must be one of 'tb', 'subtb', 'db', got 'fm'"),
    (["run", FLAT, "--set", "terrain.name=lava"], "unknown terrain 'lava'; available: flat"),
    (["run", FLAT, "--set", "rewards=[{name: rat}]"], "unknown reward component 'rat'"),   # found late: undone
    (["run", FLAT, "--workers", "0"], "run: argument --workers: must be an int >= 1, got '0'"),
    (["run", FLAT, "--seed", "-1"], "run: argument --seed: must be a seed, an int >= 0, got '-1'"),
    (["run", FLAT, "--seed", "abc"], "run: argument --seed: must be a seed, an int >= 0, got 'abc'"),
    (["run", FLAT, "--set", "seed=-1"], "seed must be >= 0, got -1"),
    (["run", FLAT, "--backend", "threads"], "run: argument --backend: invalid choice: 'threads'"),
    (["run", FLAT, "--set", "noequals"], "override 'noequals' must look like section.key=value"),
    (["run", FLAT, "--bogus"], "unrecognized arguments: --bogus"),
    (["run", FLAT, "--resume", "--overwrite"], "run: argument --overwrite: not allowed with argument --resume"),
    (["run", TOY, "--out", "afile"], "--out 'afile' is a file, not a directory"),
    (["run", TOY, "--out", "afile/run"], "--out 'afile/run' cannot be created:", "is a file"),
    (["run", TOY, "--out", "held"], "run directory 'held' holds a run already; `robonet resume held` continues it"),
    (["run", TOY, "--out", "finished"], "run directory 'finished' holds a finished run already"),
    (["run", TOY, "--out", "fresh", "--resume"], "--resume needs a checkpoint, but fresh/checkpoint.pt does not"),
    (["run", TOY, "--out", "truncckpt", "--resume"], "checkpoint 'truncckpt/checkpoint.pt' cannot be read"),
    (["run", "random.bin"], "recipe 'random.bin' is not UTF-8 text"),
    (["run", "bad.yaml"], "recipe 'bad.yaml' is not valid YAML"),
    (["run", "list.yaml"], "recipe 'list.yaml' must be a mapping of sections, got list"),
    (["run", "."], "recipe '.' is not a file"),
    ([], "the following arguments are required: command"),
    (["resume", "no/such/run"], "run directory 'no/such/run' does not exist"),
    (["resume", "afile"], "run directory 'afile' is a file, not a directory"),
    (["resume", "noconfig"], "noconfig/config.yaml does not exist: is 'noconfig' a run directory?"),
    (["resume", "badconfig"], "run config 'badconfig/config.yaml' is not UTF-8 text"),
    (["resume", "unknownkey"], "run config 'unknownkey/config.yaml': unknown key 'iteratons' in section 'generator'"),
    (["resume", "emptyckpt"], "checkpoint 'emptyckpt/checkpoint.pt' is empty (0 bytes)"),
    (["resume", "truncckpt"], "checkpoint 'truncckpt/checkpoint.pt' cannot be read (", "damaged or truncated"),
    (["resume", "randckpt"], "checkpoint 'randckpt/checkpoint.pt' cannot be read ("),
    (["resume", "randarch"], "archive 'randarch/archive.sqlite' is not a SQLite database"),
    (["resume", "truncarch"], "archive 'truncarch/archive.sqlite' is damaged or truncated (SQLite: database disk"),
    (["report", "no/such/run"], "run directory 'no/such/run' does not exist"),
    (["report", "noconfig"], "no summary.json in noconfig (has the run finished?)"),
    (["report", "trained"], "'trained' holds one design's training (result.json), not a co-design run"),
    (["report", "garbage_summary"], "summary 'garbage_summary/summary.json' is not valid JSON"),
    (["report", "nobest"], "summary 'nobest/summary.json' is not a co-design run's summary (no 'total_timesteps'"),
    (["compare", "no/such/run"], "run directory 'no/such/run' does not exist"),
    (["compare", "finished", "--plot", "held"], "--plot 'held' must end in .png"),
    (["compare", "finished", "--plot", "afile/cmp.png"], "--plot 'afile/cmp.png' cannot be created:"),
    (["export", "finished", "--top", "0"], "export: argument --top: must be an int >= 1, got '0'"),
    (["export", "nobest"], "summary 'nobest/summary.json' has no 'best' list of designs"),
    (["export", "badbest"], "summary 'badbest/summary.json': best[0] is not a design entry"),
    (["export", "finished", "--out", "afile"], "--out 'afile' is a file, not a directory"),
    (["export", "finished"], "cannot tell the terrain of 'finished':", "give it with --terrain NAME"),
    (["export", "finished", "--terrain", "lava"], "--terrain: unknown terrain 'lava'"),
    (["report", "finished", "--import", "no_such_module_xyz"], "--import 'no_such_module_xyz': no module named"),
    (["run", TOY, "--import", "missing.py"], "--import '", "missing.py': no such file"),
    (["run", TOY, "--import", "boom.py"], "--import '", "boom.py' failed while it ran: ZeroDivisionError"),
    (["run", "badimports.yaml"], "imports entry '", "nosuch.py': no such file"),
    (["run", "importstext.yaml"], "imports must be a list of module names or .py files, got 'mymodule'"),
    (["resume", "held", "--import", "no_such_module_xyz"], "--import 'no_such_module_xyz': no module named"),
    (["compare", "finished", "--import", "missing.py"], "--import '", "missing.py': no such file"),
    (["render", "missing.json", "-o", "x.png"], "design file 'missing.json' does not exist"),
    (["render", "random.bin", "-o", "x.png"], "design file 'random.bin' is not UTF-8 text"),
    (["render", "notjson.json", "-o", "x.png"], "design file 'notjson.json' is not valid JSON"),
    (["render", "j.json", "-o", "x.png"], "design file 'j.json' is not a valid design: design JSON has no 'space'"),
    (["render", "design.json", "-o", "x.png", "--terrain", "lava"], "--terrain: unknown terrain 'lava'"),
    (["render", "design.json", "-o", "held"], "-o/--output 'held' must end in .png"),
    (["render", "design.json", "-o", "adir.png"], "-o/--output 'adir.png' is a directory, not a file"),
    (["render", "design.json"], "render: the following arguments are required: -o/--output"),
    ([*TD[:3], "--steps", "abc"], "train-design: argument --steps: must be an int >= 1, got 'abc'"),
    ([*TD[:3], "--steps", "0"], "train-design: argument --steps: must be an int >= 1, got '0'"),
    ([*TD, "--terrain", "nope"], "--terrain: unknown terrain 'nope'; available: flat, incline, stairs"),
    ([*TD, "--terrain", 'incline{"angel": 10}'], "terrain 'incline' got unknown parameters ['angel']; allowed: ['angle'"),
    ([*TD, "--terrain", 'incline{"angle": 10'], "--terrain: terrain 'incline{\"angle\": 10' is neither a registered name"),
    ([*TD, "--terrain", "incline", "--terrain-param", "angle=95"], "incline angle 95 is not allowed"),
    ([*TD, "--terrain", "incline", "--terrain-param", "angle"], "--terrain-param 'angle' must be KEY=VALUE"),
    ([*TD, "--terrain", "lava", "--terrain-param", "angle=5"], "--terrain: unknown terrain 'lava'"),
    (["render", "design.json", "-o", "x.png", "--terrain-param", "angle=5"], "--terrain-param 'angle=5' needs --terrain"),
    (["export", "finished", "--terrain", 'stairs{"num_steps": 0}'], "stairs num_steps=0 is not allowed; it must be >= 1"),
    ([*TD, "--out", "afile"], "--out 'afile' is a file, not a directory"),
    ([*TD, "--out", "trained"], "output directory 'trained' holds a result already; --overwrite moves it aside"),
    ([*TD, "--seed", "-1"], "train-design: argument --seed: must be a seed, an int >= 0, got '-1'"),
    (["train-design", "--steps", "64"], "train-design: give exactly one of DESIGN.json or --design"),
    (["train-design", "design.json", "--design", "ant-v5"], "train-design: give exactly one of DESIGN.json"),
    (["train-design", "random.bin", "--steps", "64"], "design file 'random.bin' is not UTF-8 text"),
    ([*TD, "--config", "missing.yaml"], "--config file 'missing.yaml' does not exist"),
    ([*TD, "--config", "bad.yaml"], "--config file 'bad.yaml' is not valid YAML"),
    ([*TD, "--config", "ppo_unknown.yaml"], "--config file 'ppo_unknown.yaml': unknown PPOConfig fields ['lrr']"),
    ([*TD, "--config", "list.yaml"], "--config file 'list.yaml' must map PPOConfig fields to values, got list"),
    (["train-design", "--design", "ant-v4"], "train-design: argument --design: invalid choice: 'ant-v4'"),
    ([*TD, "--import", "boom.py"], "--import '", "boom.py' failed while it ran: ZeroDivisionError"),
    (["render", "design.json", "-o", "x.png", "--import", "no_such_module_xyz"], "--import 'no_such_module_xyz'"),
]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad-inputs")
    _inputs(root)
    return root


CASES = [(argv, says, more[0] if more else "") for argv, says, *more in BAD_INPUTS]


@pytest.mark.parametrize("argv, says, later", CASES,
                         ids=[" ".join(a[:4]).replace(str(ROOT) + "/", "")[:60] for a, _, _ in CASES])
def test_bad_input_is_one_line_status_2_and_changes_nothing(argv, says, later, inputs, capsys, monkeypatch):
    monkeypatch.chdir(inputs)
    before = _snapshot(inputs)
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and err.endswith("\n"), err   # exactly one line
    assert err.startswith(f"robonet: error: {says}") and later in err, err
    assert "Traceback" not in err and out == ""
    assert _snapshot(inputs) == before   # nothing created, changed or removed


def test_the_table_covers_every_command():
    assert len(BAD_INPUTS) >= 30
    assert {a[0] for a, _, _ in CASES if a} == {"run", "resume", "report", "compare", "export", "render",
                                                   "train-design"}


@pytest.mark.parametrize("argv, says", [
    (["train-design", "--design", "ant-v5", "--steps", "abc"], "train-design: argument --steps: must be an int"),
    (["resume", "truncckpt"], "checkpoint 'truncckpt/checkpoint.pt' cannot be read"),
    (["resume", "randarch"], "archive 'randarch/archive.sqlite' is not a SQLite database"),
])
def test_bad_input_through_the_real_command(argv, says, inputs):
    before = _snapshot(inputs)
    done = subprocess.run([sys.executable, "-m", "robonet", *argv], cwd=inputs, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.count("\n") == 1 and done.stderr.startswith(f"robonet: error: {says}"), done.stderr
    assert _snapshot(inputs) == before


def test_a_run_directory_is_never_overwritten_in_silence(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", TOY, *TINY_TOY, "--out", "run"]) == 0
    capsys.readouterr()
    first = _snapshot(tmp_path / "run")
    assert "summary.json" in first and ".lock" not in first   # the lock goes with the process

    assert cli.main(["run", TOY, *TINY_TOY, "--out", "run"]) == 2   # refused: it holds a (finished) run
    assert "holds a finished run already" in capsys.readouterr().err
    assert cli.main(["resume", "run"]) == 0   # finished: says so and changes nothing (summary.json's times too)
    assert capsys.readouterr().out.startswith("run run is finished (its summary.json exists); nothing to resume")
    assert cli.main(["run", TOY, *TINY_TOY, "--out", "run", "--resume"]) == 0   # the same recipe: the same
    assert capsys.readouterr().out.startswith("run run is finished")
    assert _snapshot(tmp_path / "run") == first

    assert cli.main(["run", TOY, *TINY_TOY, "--out", "run", "--overwrite"]) == 0
    (aside,) = tmp_path.glob("run.old-*")
    assert capsys.readouterr().out.startswith(f"moved the run that was in run to {aside.name}")
    assert _snapshot(aside) == first   # the old run, whole, beside the new one
    assert (tmp_path / "run" / "summary.json").is_file()
    # A changed recipe continues a finished run on purpose: two more iterations.
    assert cli.main(["run", TOY, *TINY_TOY, "--set", "generator.iterations=5", "--out", "run", "--resume"]) == 0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["iterations"] == 5


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_it_afresh(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    _toy_config(run / "config.yaml", tiny=True)   # all a run killed at once leaves behind
    assert cli.main(["resume", str(run)]) == 0
    assert json.loads((run / "summary.json").read_text())["iterations"] == 3
    assert (run / "metrics.csv").read_text().count("\n") == 4 and not (run / ".lock").exists()


def test_a_busy_run_directory_is_refused_naming_the_process(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom robonet.rundir import RunDirectory\n"
                               "RunDirectory(sys.argv[1]).lock().acquire()\nprint('locked', flush=True)\n"
                               "time.sleep(600)", str(tmp_path / "run")], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        _toy_config(tmp_path / "run" / "config.yaml")
        for argv in (["resume", str(tmp_path / "run")],
                     ["run", TOY, *TINY_TOY, "--out", str(tmp_path / "run"), "--overwrite"]):
            assert cli.main(argv) == 2
            err = capsys.readouterr().err
            assert err == (f"robonet: error: run directory '{tmp_path / 'run'}' is in use by process {holder.pid} "
                           "(its lock file .lock says so); wait for it to end or stop it\n")
        assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [".lock", "config.yaml"]
    finally:
        holder.kill()
        holder.wait()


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
    (run / "summary.json").write_text(json.dumps({"best": best, "terrain": "flat"}))
    assert cli.main(["export", str(run), "--top", "1"]) == 0
    model = mujoco.MjModel.from_xml_path(str(run / "export" / "design_1.xml"))
    assert model.nu == 8
    assert json.loads((run / "export" / "design_1.json").read_text())["nodes"][0]["path"] == []


def test_compare_pools_runs_that_differ_only_in_seed(tmp_path, capsys):
    finished_codesign_run(tmp_path / "robonet" / "seed0", 0, 300.0, 10.0, workers=2)
    finished_codesign_run(tmp_path / "robonet" / "seed1", 1, 200.0, 6.0, workers=1,    # workers and progress bars
                          overrides=["generator.progress=false"])                       # are not the experiment
    finished_codesign_run(tmp_path / "other" / "seed0", 0, 100.0, 1.0, workers=2, weight=5.0)
    for seed, ret in ((0, 250.0), (1, 150.0)):   # two trainings of one hand-made design, as train-design writes them
        finished_training(tmp_path / "ant" / f"seed{seed}", seed, ret)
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


def test_compare_pools_a_run_recorded_before_a_setting_existed_with_one_at_its_then_value(tmp_path, capsys):
    """A run whose config.yaml predates final.candidates, finalists, quality_seeds and second_look ran
    Algorithm 1's final batch without a second look or quality trainings: it repeats a run recorded with
    those values."""
    import yaml

    then = ["final.candidates=batch", "final.finalists=3", "final.quality_seeds=0", "final.second_look=seed",
            "final.top_k=3"]
    for seed in (0, 1):
        finished_codesign_run(tmp_path / "robonet" / f"seed{seed}", seed, 300.0 - 100 * seed, 10.0, overrides=then)
    old = tmp_path / "robonet" / "seed0" / "config.yaml"   # written before the four settings existed
    written = yaml.safe_load(old.read_text())
    assert [written["final"].pop(k) for k in ("candidates", "finalists", "quality_seeds", "second_look")] \
        == ["batch", 3, 0, "seed"]
    old.write_text(yaml.safe_dump(written, sort_keys=False))
    runs = [str(tmp_path / "robonet" / f"seed{seed}") for seed in (0, 1)]
    assert cli.main(["compare", *runs]) == 0
    pooled = capsys.readouterr().out.split("repeated experiment")[1].splitlines()[1:]
    assert [line.split()[1:5] for line in pooled] == [["2", "250.0", "±", "50.0"]]
    written["final"]["candidates"] = "search"   # a setting that differs is still another experiment
    old.write_text(yaml.safe_dump(written, sort_keys=False))
    assert cli.main(["compare", *runs]) == 0
    assert "repeated experiment" not in capsys.readouterr().out


def test_compare_pools_random_searches_that_differ_only_in_settings_random_search_never_reads(tmp_path, capsys):
    for seed, steps in ((0, 1), (1, 16)):   # generator steps per batch: random search takes none
        finished_codesign_run(tmp_path / "random" / f"seed{seed}", seed, 300.0 - 100 * seed, 10.0,
                              overrides=["generator.sampler=random", f"generator.updates={steps}"])
        finished_codesign_run(tmp_path / "gflownet" / f"seed{seed}", seed, 300.0 - 100 * seed, 10.0,
                              overrides=[f"generator.updates={steps}"])
    runs = [str(tmp_path / m / f"seed{seed}") for m in ("random", "gflownet") for seed in (0, 1)]
    assert cli.main(["compare", *runs]) == 0
    pooled = capsys.readouterr().out.split("repeated experiment")[1].splitlines()[1:]
    rows = {tuple(line.split()[0].split("/")[-2:]) + (line.split()[1],) for line in pooled}
    # TB reads its steps per batch: the two GFlowNet runs are two experiments of one run each
    assert rows == {(tmp_path.name, "random", "2"), ("gflownet", "seed0", "1"), ("gflownet", "seed1", "1")}


def test_a_closed_pipe_is_not_a_traceback(tmp_path):
    """`robonet compare ... | head -1`: the reader leaves early; robonet exits quietly with 141."""
    import subprocess
    import sys

    finished_codesign_run(tmp_path / "run", 0, 300.0, 10.0, workers=1)
    p = subprocess.Popen([sys.executable, "-m", "robonet", "compare", str(tmp_path / "run")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # before robonet has imported anything, so its first print meets a closed pipe
    _, err = p.communicate(timeout=120)
    assert p.returncode == 141 and b"Traceback" not in err, err.decode()


def test_train_design_on_an_exported_design_trains_as_its_run_judged_it(tmp_path, capsys):
    """An exported design trains on its run's terrain and with its run's PPO settings unless told
    otherwise, and a run's config.yaml is a --config too."""
    from robonet.core import config as cfg
    from robonet.evaluation import PPOEvaluator

    run = tmp_path / "run"
    finished_codesign_run(run, 0, 200.0, 5.0, terrain="incline")
    summary = json.loads((run / "summary.json").read_text())
    summary["best"][0]["design"] = json.loads(ant_v5_design().to_json())
    (run / "summary.json").write_text(json.dumps(summary))
    assert cli.main(["export", str(run), "--top", "1"]) == 0
    assert cli.main(["train-design", str(run / "export" / "design_1.json"), "--steps", "64", "--out",
                     str(tmp_path / "td")]) == 0
    assert "comes from the run" in capsys.readouterr().out
    result = json.loads((tmp_path / "td" / "result.json").read_text())
    ppo = cfg.resolve(run / "config.yaml", recorded=True).evaluation.ppo
    assert result["terrain"] == "incline" and result["evaluator"] == PPOEvaluator(ppo).tag
    # told otherwise, it trains as told; a run's config.yaml as --config gives that run's PPO
    assert cli.main(["train-design", "--design", "ant-v5", "--steps", "64", "--terrain", "flat", "--config",
                     str(run / "config.yaml"), "--out", str(tmp_path / "td2"), "--quiet"]) == 0
    other = json.loads((tmp_path / "td2" / "result.json").read_text())
    assert other["terrain"] == "flat" and other["evaluator"] == PPOEvaluator(ppo).tag
