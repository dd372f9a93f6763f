"""The package's layout is its architecture: layers import one way, and no modules import each other in a circle.

Layers, lowest first: ``core``; the components ``envs`` and ``rewards``; the components that build on
them, ``gflownet`` and ``evaluation``; ``rundir`` (a run directory's infrastructure);
``experiments`` (Algorithm 1, the recipe, the toy); ``cli`` (the commands). A module may import its
own layer and those below. Every import counts, deferred and type-checking ones included, because
each is a place where a reader has to know the other module.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import robonet

ROOT = Path(robonet.__file__).parent
LAYERS = {"core": 0, "envs": 1, "rewards": 1, "gflownet": 2, "evaluation": 2, "rundir": 3, "experiments": 4,
          "cli": 5}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The robonet modules ``path`` imports anywhere in its body."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("robonet"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("robonet") and not node.level:
            for a in node.names:   # "from robonet.x import y": y is a module or a name in x
                sub = f"{node.module}.{a.name}"
                found.add(sub if (ROOT.parent / (sub.replace(".", "/") + ".py")).is_file()
                          or (ROOT.parent / sub.replace(".", "/")).is_dir() else node.module)
    return found


GRAPH = {_module_name(p): _imports(p) for p in ROOT.rglob("*.py")}


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def test_top_level_is_the_architecture():
    modules = sorted(p.name for p in ROOT.iterdir() if p.suffix == ".py" or (p.is_dir() and (p / "__init__.py").is_file()))
    assert modules == sorted(["__init__.py", "__main__.py", *LAYERS])


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if _package(m)))
def test_imports_point_down(module):
    own = LAYERS[_package(module)]
    upward = sorted(m for m in GRAPH[module] if _package(m) and LAYERS[_package(m)] > own)
    assert not upward, f"{module} imports a layer above its own: {upward}"


def test_no_import_circles():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:   # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH.get(v, ()):
            if w not in GRAPH or w == v:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    circles = [c for c in circles if not _only_package_reexports(c)]
    assert not circles, f"modules that import each other in a circle: {circles}"


def _only_package_reexports(component: list[str]) -> bool:
    """A circle through a package's ``__init__`` that only re-exports its submodules is how packages work."""
    packages = [m for m in component if (ROOT.parent / m.replace(".", "/") / "__init__.py").is_file()]
    if not packages:
        return False
    rest = [m for m in component if m not in packages]
    return all(any(m.startswith(p + ".") for p in packages) for m in rest) and all(
        not any(q == p or q.startswith(p + ".") for q in GRAPH[m] for p in packages if not m.startswith(p + "."))
        for m in rest)


# The names users import, at the paths the documentation gives them.
PUBLIC = {
    "robonet.envs": ["DesignSpace", "RobotDesign", "DesignEnv", "LocomotionEnv", "LocomotionSettings", "build_model",
                     "export_xml", "ant_v5_design", "ant_v5_space", "random_design", "register_terrain", "make_terrain",
                     "make_gym"],
    "robonet.gflownet": ["GeneratorConfig", "TrajectoryBalanceLoss", "SubTrajectoryBalanceLoss", "DetailedBalanceLoss",
                         "GraphPolicy", "GFlowNetTrainer", "GFlowNetRun", "RewardFunctionRun"],
    "robonet.evaluation": ["PPOEvaluator", "PPOConfig", "SharedPolicyEvaluator", "SharedPolicy", "EvaluationPool",
                           "DesignArchive", "EvaluationResult", "load_policy", "save_policy"],
    "robonet.rewards": ["RateReward", "CostPenalty", "LogReward", "RewardExponent", "BetaSchedule", "RewardTransform",
                        "compose_rewards", "register_reward", "make_temperature", "input_key", "output_key",
                        "result_dtype"],
    "robonet.experiments.recipe": ["Config", "run", "build", "design_space"],
    "robonet.experiments.codesign": ["CoDesign", "CandidateScorer", "results_batch"],
    "robonet.experiments.toy": ["Config", "build", "toy_space"],
    "robonet.rundir": ["RunDirectory", "RunClaim", "RunDirectoryBusy", "RunDirectoryError", "RunLock"],
    "robonet.core.config": ["Component", "resolve", "from_dict", "save_config", "set_threads"],
    "robonet.cli": ["main"],
    "robonet.envs.render": ["render", "render_array"],
}


@pytest.mark.parametrize("module", sorted(PUBLIC))
def test_public_imports(module):
    mod = importlib.import_module(module)
    missing = [name for name in PUBLIC[module] if not hasattr(mod, name)]
    assert not missing, f"{module} lacks {missing}"


@pytest.mark.parametrize("old", sorted(robonet._MOVED))
def test_old_module_paths_still_import(old):
    with pytest.warns(DeprecationWarning, match="moved to"):
        mod = importlib.import_module(old) if old not in __import__("sys").modules else _reimport(old)
    assert mod is importlib.import_module(robonet._MOVED[old])


def _reimport(old: str):
    import sys

    del sys.modules[old]
    return importlib.import_module(old)
