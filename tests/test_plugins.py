"""User components reach every command and every worker: a recipe's imports:, --import, the
robonet.plugins entry points; the run directory remembers them; __main__ gets one clear line."""

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from _helpers import SMALL_PPO, TINY, needs_gl

from robonet import cli
from robonet.core import config as cfg
from robonet.core import plugins
from robonet.envs import terrains

ROOT = Path(__file__).resolve().parents[1]

WASHBOARD = '''
import numpy as np

from robonet.envs.terrains import Flat, Terrain, register_terrain


@register_terrain("{name}")
class Washboard(Terrain):
    """Flat ground with one bump across the way at x = 1 m."""

    def __init__(self, bump_height: float = 0.03):
        self.bump_height = bump_height

    def add_to(self, arena):
        Flat().add_to(arena)
        arena.worldbody.add("geom", name="bump", type="box", conaffinity=1,
                            pos=[1.0, 0, self.bump_height / 2], size=[0.1, 5, self.bump_height / 2])

    def height(self, x, y):
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return np.where((np.abs(x - 1.0) <= 0.1) & (np.abs(y) <= 5), self.bump_height, 0.0)
'''


def _robonet(*argv, cwd, env=None):
    """The real command in a fresh process (so that nothing this test process imported helps it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "robonet", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.slow
def test_a_terrain_file_with_parameters_goes_through_run_report_export_and_render(tmp_path, registry, monkeypatch,
                                                                                  capsys):
    fresh_registry = registry.copy()
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "washboard.py").write_text(WASHBOARD.format(name="washboard"))
    recipe = cfg.deep_merge(TINY, {"imports": ["washboard.py"],       # relative to the recipe's directory
                                   "terrain": {"name": "washboard", "bump_height": 0.06},
                                   "evaluation": {"backend": "process", "workers": 1},   # a spawned worker
                                   "generator": {"iterations": 1}, "final": {"top_k": 1}})
    (lab / "tiny.yaml").write_text(yaml.safe_dump(recipe))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", "lab/tiny.yaml", "--out", "run"]) == 0
    run = tmp_path / "run"
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["imports"] == [str(lab / "washboard.py")]
    assert saved["terrain"] == {"name": "washboard", "bump_height": 0.06}
    summary = json.loads((run / "summary.json").read_text())
    assert summary["terrain"] == 'washboard{"bump_height":0.06}'
    assert all(b["status"] == "ok" for b in summary["best"]), summary["best"]   # the worker built the terrain

    # A fresh process, told nothing, finds the terrain through config.yaml.
    done = _robonet("export", "run", "--top", "1", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    bump = re.search(r'<geom name="bump"[^>]* size="([^"]+)"', (run / "export" / "design_1.xml").read_text())
    assert bump and float(bump.group(1).split()[2]) == pytest.approx(0.03)   # half the 0.06 m bump's height

    # The same in this process, once it has forgotten the terrain and the file.
    monkeypatch.setattr(terrains, "TERRAINS", fresh_registry)
    monkeypatch.delitem(sys.modules, plugins.module_of_file(str(lab / "washboard.py")))
    monkeypatch.setattr(plugins, "_FILE_MODULES", {})
    monkeypatch.setattr(plugins, "_LOADED", [])
    assert cli.main(["render", "run/export/design_1.json", "-o", "d.png", "--backend", "matplotlib"]) == 0
    assert "Washboard(bump_height=0.06)" in capsys.readouterr().out
    assert cli.main(["report", "run"]) == 0 and "#1: return" in capsys.readouterr().out

    # Without the file, the run's terrain is refused in one line, never replaced by flat ground.
    (lab / "washboard.py").rename(lab / "moved.py")
    done = _robonet("export", "run", "--out", "again", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "washboard.py': no such file" in done.stderr
    assert not (tmp_path / "again").exists()


def test_import_flag_brings_a_module_to_train_design(tmp_path, registry, monkeypatch, capsys):
    (tmp_path / "lab_bumps.py").write_text(WASHBOARD.format(name="bumps"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    argv = ["train-design", "--design", "ant-v5", "--terrain", "bumps", "--steps", "64", "--quiet", "--out", "td",
            "--config", "ppo.yaml"]
    (tmp_path / "ppo.yaml").write_text("{num_envs: 2, steps_per_env: 32, minibatch_size: 32, epochs: 1}\n")
    assert cli.main(argv) == 2                                  # unknown terrain: a usage error, not a failure
    assert "unknown terrain 'bumps'" in capsys.readouterr().err and not (tmp_path / "td").exists()
    assert cli.main([*argv, "--import", "lab_bumps"]) == 0
    assert json.loads((tmp_path / "td" / "result.json").read_text())["terrain"] == "bumps"


def test_a_train_design_directory_remembers_its_imports_and_terrain(tmp_path):
    """``train-design --import FILE --terrain T`` once; ``render`` and ``play`` of its directory, in fresh
    processes, need neither again (train_config.json and policy.pt record them)."""
    (tmp_path / "lab").mkdir()
    (tmp_path / "lab" / "my_terrains.py").write_text(WASHBOARD.format(name="washboard"))
    (tmp_path / "ppo.yaml").write_text("{num_envs: 2, steps_per_env: 32, minibatch_size: 32, epochs: 1}\n")
    done = _robonet("train-design", "--design", "ant-v5", "--import", "lab/my_terrains.py", "--terrain", "washboard",
                    "--terrain-param", "bump_height=0.06", "--steps", "64", "--config", "ppo.yaml", "--quiet",
                    "--out", "td", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    td = tmp_path / "td"
    record = json.loads((td / "train_config.json").read_text())
    assert record["imports"] == [str(tmp_path / "lab" / "my_terrains.py")]
    assert record["terrain"] == {"name": "washboard", "params": {"bump_height": 0.06}}
    assert json.loads((td / "result.json").read_text())["terrain"] == 'washboard{"bump_height":0.06}'

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    done = _robonet("render", str(td / "design.json"), "-o", "d.png", "--backend", "matplotlib", cwd=elsewhere)
    assert done.returncode == 0 and "Washboard(bump_height=0.06)" in done.stdout, done.stderr
    if needs_gl.args[0]:   # no GL context here: the still above is all that can be drawn
        return
    done = _robonet("play", str(td), "-o", "walk.gif", "--frames", "2", "--size", "32x32", "--quiet", cwd=elsewhere)
    assert done.returncode == 0 and "on washboard" in done.stdout, done.stderr
    assert (elsewhere / "walk.gif").is_file()


def test_an_installed_plugin_registers_through_its_entry_point(tmp_path):
    site = tmp_path / "site"
    (site / "demo_robonet_plugin-0.1.dist-info").mkdir(parents=True)
    (site / "demo_robonet_plugin-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: demo-robonet-plugin\nVersion: 0.1\n")
    (site / "demo_robonet_plugin-0.1.dist-info" / "entry_points.txt").write_text(
        "[robonet.plugins]\ndemo = demo_robonet_plugin\n")
    (site / "demo_robonet_plugin.py").write_text(WASHBOARD.format(name="demo-bumps"))
    design = tmp_path / "ant.json"
    from robonet.envs import ant_v5_design

    design.write_text(ant_v5_design().to_json())
    done = _robonet("render", str(design), "-o", "ant.png", "--terrain", "demo-bumps", "--backend", "matplotlib",
                    cwd=tmp_path, env={"PYTHONPATH": f"{ROOT}{os.pathsep}{site}"})
    assert done.returncode == 0 and "Washboard(bump_height=0.03)" in done.stdout, done.stderr


STDIN_SCRIPT = textwrap.dedent('''
    from robonet.envs import ant_v5_design
    from robonet.envs.terrains import Flat, register_terrain
    from robonet.evaluation import EvaluationPool, PPOConfig, PPOEvaluator

    @register_terrain("stdin-ground")
    class StdinGround(Flat):
        pass

    ppo = PPOConfig.from_dict(SMALL_PPO_HERE)
    with EvaluationPool(PPOEvaluator(ppo), backend="process", num_workers=1) as pool:
        try:
            pool.evaluate([ant_v5_design()], 64, terrain="stdin-ground")
        except ValueError as err:
            print("refused:", err)
        print("flat:", pool.evaluate([ant_v5_design()], 64, terrain="flat")[0].status)
''').replace("SMALL_PPO_HERE", repr(SMALL_PPO))


def test_a_terrain_in_main_of_a_script_from_stdin_gets_one_line_and_workers_live(tmp_path):
    done = subprocess.run([sys.executable, "-"], input=STDIN_SCRIPT, cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    refused, flat = done.stdout.strip().splitlines()
    assert refused.startswith("refused: terrain 'stdin-ground' is defined in __main__ of a script read from <stdin>")
    assert "imports:" in refused and "--import" in refused
    assert flat == "flat: ok"                                   # a spawned worker of a stdin script works
    assert "Traceback" not in done.stderr, done.stderr


def test_load_names_what_is_wrong_in_one_line(tmp_path):
    (tmp_path / "boom.py").write_text("raise RuntimeError('no bumps today')\n")
    for specs, says in (([str(tmp_path / "missing.py")], "no such file"), (["no_such_module_xyz"], "no module named"),
                        ([str(tmp_path / "boom.py")], "failed while it ran: RuntimeError: no bumps today"),
                        ("one_string", "must be a list"), ([3], "must be a module name or the path")):
        with pytest.raises(ValueError, match=says):
            plugins.load(specs)
    assert plugins.source_of(cfg.Component) is None            # robonet's own: nothing to import


def test_the_import_flag_and_the_recipe_list_are_recorded_as_absolute_paths(tmp_path, registry, monkeypatch):
    (tmp_path / "lab").mkdir()
    (tmp_path / "lab" / "ridge.py").write_text(WASHBOARD.format(name="ridge"))
    (tmp_path / "lab" / "recipe.yaml").write_text(yaml.safe_dump({**TINY, "terrain": {"name": "ridge"}}))
    monkeypatch.chdir(tmp_path)
    config = cfg.resolve("lab/recipe.yaml", imports=["lab/ridge.py"])
    assert config.imports == [str(tmp_path / "lab" / "ridge.py")] and config.terrain.key == "ridge"
    assert cfg.recorded(config)["imports"] == config.imports
    config.imports = []     # imported by hand: the module of the terrain the run uses is recorded all the same
    assert cfg.recorded(config)["imports"] == [str(tmp_path / "lab" / "ridge.py")]
