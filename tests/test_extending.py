"""docs/extending.md runs as written: its files are written and its commands run, in an empty directory."""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAGE = (ROOT / "docs" / "extending.md").read_text()
BLOCKS = re.findall(r"```(\w*)\n(.*?)```", PAGE, flags=re.S)
FILES = {m.group(1): text for lang, text in BLOCKS if (m := re.match(r"# file: (\S+)\n", text))}
COMMANDS = [line for lang, text in BLOCKS if lang == "bash" for line in text.splitlines() if line.strip()]


def _run(line: str, cwd: Path, pythonpath: str = str(ROOT)) -> subprocess.CompletedProcess:
    argv = shlex.split(line)
    argv = [sys.executable, *argv[1:]] if argv[0] == "python" else [sys.executable, "-m", "robonet", *argv[1:]]
    env = {**os.environ, "PYTHONPATH": pythonpath, "OMP_NUM_THREADS": "1"}
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=300, env=env)


def test_the_page_has_its_snippets():
    assert {"lab_components.py", "lab_space.py", "lab.yaml", "lab_run.py", "pyproject.toml"} <= set(FILES)
    assert [c.split()[0] for c in COMMANDS] == ["python", "python", "robonet", "robonet", "robonet", "robonet",
                                                "robonet"]


@pytest.mark.slow
def test_every_snippet_of_extending_runs(tmp_path):
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    outputs = []
    for line in COMMANDS:
        done = _run(line, tmp_path)
        assert done.returncode == 0, f"{line}\n{done.stderr[-3000:]}"
        outputs.append(done.stdout)
    assert outputs[0].strip() == "7 nodes, 6 actuators"                       # python lab_space.py
    assert outputs[1].strip().startswith('washboard{"bump_height":0.06}')       # python lab_run.py
    run = tmp_path / "runs" / "lab"
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["imports"] == [str(tmp_path / "lab_components.py")]
    assert len(saved["space"]["kinds"]["torso"]) == 6
    assert yaml.safe_load((tmp_path / "runs" / "lab-python" / "config.yaml").read_text())["imports"] == [
        str(tmp_path / "lab_components.py")]
    xml = (run / "export" / "design_1.xml").read_text()
    assert xml.count('name="bump_') == 8 and "0.02" in re.search(r'name="bump_0"[^>]*', xml).group(0)
    assert "Washboard(bump_height=0.04" in outputs[5] and (run / "design_1.png").is_file()
    assert json.loads((tmp_path / "runs" / "lab-design" / "result.json").read_text())["terrain"] == "washboard"
    assert "best candidates seen over the run" in outputs[3]

    # The pyproject's entry point, as an installed package's metadata: no --import needed anywhere.
    site = tmp_path / "site"
    project = tomllib.loads(FILES["pyproject.toml"])["project"]
    info = site / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    points = project["entry-points"]["robonet.plugins"]
    (info / "entry_points.txt").write_text("[robonet.plugins]\n" + "".join(f"{k} = {v}\n" for k, v in points.items()))
    (site / "lab_components.py").write_text(FILES["lab_components.py"])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    done = _run(f"robonet render {run}/export/design_1.json -o d.png --terrain washboard", elsewhere,
                pythonpath=f"{ROOT}{os.pathsep}{site}")
    assert done.returncode == 0 and "Washboard(" in done.stdout, done.stderr


def test_the_quoted_messages_are_the_real_ones(monkeypatch):
    from robonet.core import config, plugins
    from robonet.experiments.recipe import SpaceConfig

    space = yaml.safe_load(FILES["lab.yaml"])["space"]
    space["kinds"]["torso"][0] = {"yw": 0}
    with pytest.raises(ValueError) as err:
        config.from_dict(SpaceConfig, space, "space")
    assert f"`{err.value}`" in " ".join(PAGE.split())

    class Washboard:
        __module__ = "__main__"

    monkeypatch.setattr(sys.modules["__main__"], "__file__", "<stdin>", raising=False)
    with pytest.raises(ValueError) as err:
        plugins.check_worker_importable(Washboard, "terrain 'washboard'")
    quoted = next(text for lang, text in BLOCKS if lang == "" and "__main__" in text)
    assert " ".join(quoted.split()) == str(err.value)
