"""Readers of what a run wrote: ``metrics.csv``, ``summary.json`` and its finally trained designs.

Every file is read through :mod:`robonet.rundir.checks`, so a missing, damaged or foreign file is one
line naming it (a ``ValueError``/``FileNotFoundError``), never a traceback.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

from robonet.core import plugins
from robonet.rundir import checks

if TYPE_CHECKING:   # the command line reads run directories before it needs MuJoCo or torch
    from robonet.envs.design import RobotDesign


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics.csv in {run_dir}")
    text = checks.read_text(path, "metrics file")
    try:
        rows = list(csv.DictReader(text.splitlines()))
    except csv.Error as err:
        raise ValueError(f"metrics file {str(path)!r} is not CSV: {err}") from None
    if rows and "iteration" not in rows[0]:
        raise ValueError(f"metrics file {str(path)!r} has no 'iteration' column; columns: {', '.join(rows[0])}")
    return [{k: _num(v) for k, v in row.items() if k is not None} for row in rows]


def read_summary(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"no summary.json in {run_dir} (has the run finished?)")
    summary = checks.read_json(path, "summary")
    if not isinstance(summary, dict):
        raise ValueError(f"summary {str(path)!r} must hold a JSON object, got {type(summary).__name__}")
    return summary


def read_best(run_dir: str | Path) -> list[tuple[dict, RobotDesign]]:
    """A co-design run's finally trained designs, best first: (summary entry, design) pairs."""
    from robonet.envs.design import RobotDesign

    path = Path(run_dir) / "summary.json"
    best = read_summary(run_dir).get("best")
    if not isinstance(best, list):
        raise ValueError(f"summary {str(path)!r} has no 'best' list of designs: is it a co-design run's?")
    out = []
    for i, entry in enumerate(best):
        try:
            out.append((entry, RobotDesign.from_dict(entry["design"])))
            float(entry["final_return"]), float(entry["final_distance"])
        except (KeyError, TypeError, ValueError, IndexError) as err:
            text = f"missing entry {err}" if isinstance(err, KeyError) else " ".join(str(err).split())
            raise ValueError(f"summary {str(path)!r}: best[{i}] is not a design entry ({text[:160]})") from None
    return out


def _num(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


#: What ``robonet train-design`` records of a training beside its result: the terrain (name and
#: parameters, as a recipe's ``terrain:`` section), the steps, the seed, the PPO settings and the
#: imports that registered its components, so that ``play``, ``render`` and ``report`` of the
#: directory need no ``--import`` (a run directory's ``config.yaml`` does the same for a run).
TRAIN_CONFIG = "train_config.json"


def saved_config(run_dir: Path) -> dict:
    """A run's config.yaml (or a training's train_config.json) as a mapping, its imports imported ({} when
    there is neither)."""
    saved = run_dir / "config.yaml"
    if not saved.is_file():
        saved = run_dir / TRAIN_CONFIG
        if not saved.is_file():
            return {}
    config = checks.read_yaml(saved, "run config") if saved.suffix == ".yaml" else checks.read_json(saved, "training config")
    if not isinstance(config, dict):
        raise ValueError(f"run config {str(saved)!r} must hold a mapping of sections, got {type(config).__name__}")
    imports = config.get("imports") or []
    if not isinstance(imports, list):
        raise ValueError(f"run config {str(saved)!r}: imports must be a list, got {imports!r}")
    plugins.load(imports, base=run_dir, what=f"{saved}: imports entry")
    return config


def run_terrain(run_dir: Path, given: str | None = None):
    """The terrain a run (or a train-design output) was on, for drawing and export: ``given`` (``--terrain``),
    else its config.yaml, summary.json or result.json. Refused in one line when none can tell, never guessed."""
    from robonet.envs.terrains import available_terrains, resolve_terrain, terrain_name

    if given is not None:
        return resolve_terrain(checks.terrain_option(given))
    config = saved_config(run_dir)
    where = run_dir / ("config.yaml" if (run_dir / "config.yaml").is_file() else TRAIN_CONFIG)
    spec = config.get("terrain")
    if spec is None:
        for name in ("summary.json", "result.json"):
            record = checks.read_json(run_dir / name, name[:-5]) if (run_dir / name).is_file() else {}
            spec, where = (record.get("terrain") if isinstance(record, dict) else None), run_dir / name
            if spec is not None:
                break
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ValueError(f"cannot tell the terrain of {str(run_dir)!r}: it has no config.yaml (or summary.json) that "
                         f"names one; give it with --terrain NAME")
    params = spec.get("params") if isinstance(spec.get("params"), dict) else {
        k: v for k, v in spec.items() if k != "name"}
    name = spec["name"]
    if terrain_name(name) in available_terrains():   # a name, or a terrain key with its parameters
        return resolve_terrain({"name": name, **params} if "{" not in name else name)
    imports = config.get("imports") or []
    raise ValueError(f"{where}: terrain {terrain_name(name)!r} is not registered here (available: "
                     f"{', '.join(available_terrains())}; the run's imports: {imports or 'none'}); "
                     f"--import the module or .py file that registers it")


def record_of(design_file: Path, kinds: tuple[str, ...] = ("config.yaml", "summary.json", "result.json")) -> Path | None:
    """The run (``RUN/export/design_1.json``) or train-design output (``OUT/design.json``) a design file
    belongs to: the first of its folder and that folder's parent holding one of ``kinds``."""
    for folder in (design_file.parent, design_file.parent.parent):
        if any((folder / name).is_file() for name in kinds):
            return folder
    return None

