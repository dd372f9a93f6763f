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
