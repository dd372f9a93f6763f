"""Every script in benchmarks/ and studies/ answers ``--help``: nothing else runs them, so this is
what notices one that no longer imports. Found by glob, so a new script is covered by itself.

Part of the default run (CI's ``pytest -q``) and fast: a script's ``--help`` answers before its
heavy imports, and the test checks that it does (no torch imported), so each takes a fraction of
a second.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = sorted([*ROOT.glob("benchmarks/*.py"), *ROOT.glob("studies/*.py"),
                  *ROOT.glob("benchmarks/*.sh"), *ROOT.glob("studies/*.sh")])


#: Scripts whose module level is built on the library (synthetic scores and models as torch code): their
#: --help imports it, a few seconds each.
LIBRARY_AT_IMPORT = {"search_efficiency.py", "score_model_cv.py"}


def test_the_scripts_are_found():
    names = {p.name for p in SCRIPTS}
    assert {"env_throughput.py", "final_from_search.py", "table1_study.sh"} <= names


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_help(script: Path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    if script.suffix == ".sh":
        command = ["bash", str(script), "--help"]
    else:   # -X importtime lists every module the script imported on stderr
        command = [sys.executable, "-X", "importtime", str(script), "--help"]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("usage:"), done.stdout[:500]
    assert len(done.stdout.split()) > 40, f"{script.name}: --help says too little about what it measures"
    if script.suffix == ".py" and script.name not in LIBRARY_AT_IMPORT:
        imported = {line.rsplit("|", 1)[-1].strip() for line in done.stderr.splitlines() if "|" in line}
        assert "torch" not in imported, f"{script.name} imports torch before answering --help"


def test_quality_spread_splits_a_rows_variance_into_trainings_and_designs(tmp_path):
    """studies/quality_spread.py on records made up so that each part is known: three designs whose
    trainings spread by exactly 10, and whose means are 100, 110, 120."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("quality_spread", ROOT / "studies" / "quality_spread.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for seed, mean in enumerate([100.0, 110.0, 120.0]):
        run = tmp_path / "flat-robonet" / f"seed{seed}"
        run.mkdir(parents=True)
        returns = [mean - 10.0, mean, mean + 10.0]   # variance 100: σ_training 10
        run.joinpath("summary.json").write_text(json.dumps({"design_quality": {"return_mean": mean, "returns": returns}}))
    (row,) = module.spread(sorted((tmp_path / "flat-robonet").iterdir()), target=5.0)
    assert row["seeds"] == 3 and row["mean"] == 110.0 and row["sd_training"] == 10.0
    assert row["sd_seeds"] == 10.0 and abs(row["sd_design"] ** 2 - (100.0 - 100.0 / 3)) < 1e-9
    assert abs(row["seeds_needed"] - 100.0 / 25.0) < 1e-9   # (σ²_design + σ²_training / 3) / 5²
    assert module.main([str(tmp_path / "nothing"), "--target", "20"]) == 2
