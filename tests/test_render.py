import subprocess
import sys

import matplotlib.image
import pytest

from robonet.envs import ant_v5_design
from robonet.envs.render import render


def test_matplotlib_drawing_writes_a_png(tmp_path):
    out = tmp_path / "ant.png"
    assert render(ant_v5_design(), out, backend="matplotlib") == "matplotlib"
    image = matplotlib.image.imread(out)
    assert image.ndim == 3 and image.shape[0] > 100 and image[..., :3].std() > 0.05


def test_auto_falls_back_without_gl(tmp_path):
    # MUJOCO_GL=disable is MuJoCo's own "no GL here": the picture still comes out.
    code = (
        "from robonet.envs import ant_v5_design; from robonet.envs.render import render; "
        f"print(render(ant_v5_design(), {str(tmp_path / 'a.png')!r}))"
    )
    out = subprocess.run([sys.executable, "-c", code], env={"MUJOCO_GL": "disable", "PATH": ""},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "matplotlib"
    assert (tmp_path / "a.png").stat().st_size > 1000


def test_unknown_backend_is_named():
    with pytest.raises(ValueError, match="unknown render backend 'vulkan'"):
        render(ant_v5_design(), "x.png", backend="vulkan")
