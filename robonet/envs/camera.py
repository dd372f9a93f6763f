"""Pictures of a robot on its terrain: a side-on camera that frames the ground ahead, and a forward arrow.

:class:`FrameRenderer` turns an ``MjData`` into an RGB frame with MuJoCo's offscreen renderer. Its
camera looks at the robot from the side of its forward direction (the terrain's ``forward``) and a
little from above, aimed at a point ``ahead`` metres in front of the torso, so a still shows
what the robot is about to walk on (the first steps of ``stairs``, the slope of ``incline``) and
a video keeps the robot in frame as it walks (``track=True``). An arrow on the ground at the
spawn point shows which way forward is.

On a machine without a display MuJoCo renders through Mesa with ``MUJOCO_GL=egl`` (importing
:mod:`robonet` picks it where it exists). Shadows, reflections and multisampling dominate a
software-rendered frame, so they are switched off: a 480x360 frame then costs about 6-13 ms on
one CPU core (docs/performance.md).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

__all__ = ["FrameRenderer", "robot_extent"]

ARROW_RGBA = (0.9, 0.2, 0.15, 1.0)


def robot_extent(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Radius (m) of the robot around its torso: the farthest robot geom's centre plus its size."""
    robot = np.flatnonzero(model.geom_bodyid != 0)
    if robot.size == 0:
        return 0.5
    reach = np.linalg.norm(data.geom_xpos[robot] - data.xpos[1], axis=1)
    return float(reach.max() + model.geom_rbound[robot].max())


class FrameRenderer:
    """RGB frames ``[height, width, 3]`` of one model, seen from the side of its forward direction.

    Args:
        model: the compiled model (a design on a terrain); its offscreen buffer is enlarged if needed.
        forward: the terrain's forward direction (a 3-vector); the camera looks across it.
        width, height: the frame size in pixels.
        track: follow the torso from frame to frame (a video); otherwise the camera is placed once,
            at the first frame (a still).
        ahead: metres in front of the torso the camera aims at, so the ground ahead is in view.
        arrow: draw the forward arrow at the spawn point.
    """

    def __init__(self, model: mujoco.MjModel, forward, width: int = 480, height: int = 360, *,
                 track: bool = True, ahead: float = 0.5, arrow: bool = True):
        forward = np.asarray(forward, dtype=float).reshape(3)
        self.forward = forward / np.linalg.norm(forward)
        self.model, self.track, self.ahead, self.arrow = model, track, float(ahead), arrow
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, int(width))
        model.vis.global_.offheight = max(model.vis.global_.offheight, int(height))
        model.vis.quality.shadowsize = 0
        self._renderer = mujoco.Renderer(model, int(height), int(width))
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        heading = math.degrees(math.atan2(self.forward[1], self.forward[0]))
        self.camera.azimuth, self.camera.elevation = heading + 90.0, -18.0  # from the robot's right side
        self._start: np.ndarray | None = None    # the torso at the first frame: the arrow's tail
        self._placed = False

    def _aim(self, data: mujoco.MjData) -> None:
        torso = data.xpos[1]
        if not self._placed:
            extent = robot_extent(self.model, data)
            # Wide enough for the robot and the ground `ahead` of it: MuJoCo's 45° vertical field of
            # view sees about 0.45 x distance to either side of the centre in a 4:3 frame.
            self.camera.distance = (self.ahead + extent) / 0.4 + 0.3
            self._arrow_len = max(0.6, 2.0 * extent)
            self._placed = True
        self.camera.lookat[:] = torso + self.ahead * self.forward

    def __call__(self, data: mujoco.MjData) -> np.ndarray:
        """The frame of ``data``'s current state (call ``mj_forward`` first for a state set by hand)."""
        if self._start is None:  # the arrow's tail: below the torso at the first frame, at the robot's lowest geom
            robot = self.model.geom_bodyid != 0
            self._start = data.xpos[1].copy()
            if robot.any():
                self._start[2] = float(data.geom_xpos[robot, 2].min())
        if self.track or not self._placed:
            self._aim(data)
        self._renderer.update_scene(data, camera=self.camera)
        scene = self._renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        if self.arrow and scene.ngeom < scene.maxgeom:
            self._add_arrow(scene, data)
        return self._renderer.render()

    def _add_arrow(self, scene: mujoco.MjvScene, data: mujoco.MjData) -> None:
        tail = self._start
        head = tail + self._arrow_len * self.forward
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, int(mujoco.mjtGeom.mjGEOM_ARROW), np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                            np.asarray(ARROW_RGBA, dtype=np.float32))
        mujoco.mjv_connector(geom, int(mujoco.mjtGeom.mjGEOM_ARROW), 0.05, tail, head)
        geom.category = int(mujoco.mjtCatBit.mjCAT_DECOR)
        scene.ngeom += 1

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
