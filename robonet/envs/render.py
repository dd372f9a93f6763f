"""Pictures of designs: MuJoCo's offscreen renderer, or a matplotlib drawing where no GL exists.

MuJoCo renders on the CPU through Mesa with ``MUJOCO_GL=egl`` (or ``osmesa``; importing
:mod:`robonet` picks EGL on a headless Linux machine that has it, before MuJoCo is imported). Shadows,
reflections and multisampling dominate a software-rendered frame, so they are switched off.
When no GL context can be made (a bare container, a CI runner), the same kinematics are drawn
with matplotlib from the compiled model: every capsule as a thick segment, seen from above and
from the side.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from robonet.core.plotting import pyplot
from robonet.envs.design import RobotDesign

BACKENDS = ("auto", "mujoco", "matplotlib")


def _posed(design: RobotDesign, terrain):
    from robonet.envs.mjcf import compile_model  # deferred: rendering is optional for the envs

    model = compile_model(design, terrain)
    data = mujoco.MjData(model)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "spawn")
    if key >= 0:  # the pose the robot starts every episode in (joints clipped into their ranges)
        mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    return model, data


def render_array(design: RobotDesign, terrain="flat", width: int = 480, height: int = 480) -> np.ndarray:
    """An RGB image ``[height, width, 3]`` of the design at its spawn pose on its terrain, by MuJoCo.

    Seen from the side of the terrain's forward direction, which a red arrow on the ground marks,
    and aimed a metre ahead of the robot so that the terrain's features (the first steps of
    ``stairs``, the slope of ``incline``) are in the picture.
    """
    from robonet.envs.camera import FrameRenderer  # deferred: rendering is optional for the envs
    from robonet.envs.terrains import resolve_terrain

    terrain = resolve_terrain(terrain)
    model, data = _posed(design, terrain)
    with FrameRenderer(model, terrain.forward, width, height, track=False, ahead=1.0) as frames:
        return frames(data)


def _segments(model, data):
    """(start, end, radius) of every robot geom; spheres are zero-length segments."""
    out = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        centre, axis = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = model.geom_size[g, 1] if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        out.append((centre - half * axis, centre + half * axis, float(model.geom_size[g, 0])))
    return out


def draw_design(ax_top, ax_side, design: RobotDesign, terrain="flat") -> None:
    """Draw a design on two matplotlib axes (top view x–y, side view x–z)."""
    model, data = _posed(design, terrain)
    for ax, (i, j) in ((ax_top, (0, 1)), (ax_side, (0, 2))):
        if ax is None:
            continue
        for a, b, r in _segments(model, data):
            lw = max(1.0, 120 * r)
            if np.allclose(a, b):
                ax.add_patch(_circle((a[i], a[j]), r))
            else:
                ax.plot([a[i], b[i]], [a[j], b[j]], color="#c8873c", lw=lw, solid_capstyle="round")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xticks([])
        ax.set_yticks([])


def _circle(xy, r):
    from matplotlib.patches import Circle

    return Circle(xy, r, color="#8a5a2b")


def render(design: RobotDesign, path: str | Path, terrain="flat", *, backend: str = "auto",
           width: int = 480, height: int = 480) -> str:
    """Write a PNG of ``design`` to ``path``; returns the backend that drew it."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown render backend {backend!r}; allowed: {list(BACKENDS)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if backend in ("auto", "mujoco"):
        try:
            image = render_array(design, terrain, width, height)
        except Exception as err:  # no GL context here: fall back, unless MuJoCo was asked for
            if backend == "mujoco":
                raise RuntimeError(f"MuJoCo could not render (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {err}") from err
        else:
            import matplotlib.image

            matplotlib.image.imsave(path, image)
            return "mujoco"
    render_grid([design], path, terrain)
    return "matplotlib"


def render_grid(designs: Sequence[RobotDesign], path: str | Path, terrain="flat",
                titles: Sequence[str] | None = None, columns: int = 4) -> None:
    """Draw several designs (top and side views) in one matplotlib figure."""
    plt = pyplot()
    n = max(1, len(designs))
    cols = min(columns, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(2 * rows, cols, figsize=(3 * cols, 5 * rows), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2] * rows})
    for k in range(rows * cols):
        r, c = divmod(k, cols)
        top, side = axes[2 * r][c], axes[2 * r + 1][c]
        if k >= len(designs):
            top.axis("off")
            side.axis("off")
            continue
        draw_design(top, side, designs[k], terrain)
        top.set_title(titles[k] if titles else f"{designs[k].num_nodes} nodes", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
