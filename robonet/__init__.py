"""robonet: sample-efficient robot co-design with GFlowNets, built from TorchRL components."""

import os as _os
import sys as _sys


def _choose_gl() -> None:
    # MuJoCo picks its GL backend once, when it is imported. On a headless Linux box the default
    # (GLFW) cannot render, while EGL renders offscreen on the CPU through Mesa; choose it only
    # where its library exists, because a backend whose library is missing can break `import mujoco`.
    if _sys.platform.startswith("linux") and "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
        import ctypes.util

        if ctypes.util.find_library("EGL"):
            _os.environ["MUJOCO_GL"] = "egl"


_choose_gl()
__version__ = "0.1.0"


# -- modules that moved when the package was laid out by layer ---------------------------------
# Code written against the earlier flat layout (``from robonet.recipe import run``) and pickles that
# name an old module keep working: the old name imports the module at its new place (the very same
# module object, so isinstance checks and registries agree) with a DeprecationWarning.
_MOVED = {
    "robonet.validate": "robonet.core.validate",
    "robonet.registry": "robonet.core.registry",
    "robonet.plugins": "robonet.core.plugins",
    "robonet.config": "robonet.core.config",
    "robonet.plotting": "robonet.core.plotting",
    "robonet.checks": "robonet.rundir.checks",
    "robonet.progress": "robonet.rundir.progress",
    "robonet.codesign": "robonet.experiments.codesign",
    "robonet.recipe": "robonet.experiments.recipe",
    "robonet.toy": "robonet.experiments.toy",
    "robonet.report": "robonet.cli.report",
    "robonet.play": "robonet.cli.play",
    "robonet.method_table": "robonet.cli.method_table",
    "robonet.method_figure": "robonet.cli.method_figure",
    "robonet.render": "robonet.envs.render",
    "robonet.worker_boot": "robonet.core.worker_boot",
    "robonet.evaluation.train_design": "robonet.cli.train_design",
}


class _MovedModuleFinder:
    """A meta-path finder that resolves :data:`_MOVED`'s old names to the modules at their new place."""

    @staticmethod
    def find_spec(fullname, path=None, target=None):
        if fullname not in _MOVED:
            return None
        import importlib.util

        return importlib.util.spec_from_loader(fullname, _MovedModuleFinder)

    @staticmethod
    def create_module(spec):
        import importlib
        import warnings

        warnings.warn(f"{spec.name} moved to {_MOVED[spec.name]}; import it from there", DeprecationWarning,
                      stacklevel=3)
        return importlib.import_module(_MOVED[spec.name])

    @staticmethod
    def exec_module(module):
        pass  # the module at its new place is already executed


if not any(isinstance(f, type) and f.__name__ == "_MovedModuleFinder" for f in _sys.meta_path):
    _sys.meta_path.append(_MovedModuleFinder)
