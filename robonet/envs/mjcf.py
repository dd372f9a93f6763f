"""From a :class:`~robonet.envs.design.RobotDesign` to MuJoCo: PyMJCF model, compiled model, XML.

The model is built with dm_control's PyMJCF (readable element objects, standalone export) and
stepped with raw ``mujoco`` (``mjcf.Physics.step`` costs about 0.75x raw ``mj_step``). The
physics defaults are Gymnasium Ant-v5's, so that ``ant_v5_design()`` compiles to the same
bodies, joints, actuators and masses as Gymnasium's ``ant.xml``:

* RK4, timestep 0.01; joints ``armature=1 damping=1 limited=true``; geoms ``condim=3
  conaffinity=0 density=5 friction="1 0.5 0.5" margin=0.01``. ``conaffinity=0`` means robot
  geoms never collide with each other, only with the terrain's geoms (``conaffinity=1``).
* A sphere torso with a free joint ``root``; each link a capsule along its body's +x, hanging
  from its parent's slot by a hinge (or welded for ``joint="fixed"``) driven by one ``motor``
  (gear from the design, ctrlrange [-1, 1]). Actuators follow the canonical path order.

Names come from slot paths: body ``link_0_2``, geom ``link_0_2_geom``, joint ``hinge_0_2``,
actuator ``motor_0_2``; the torso is ``torso`` / ``torso_geom`` / ``root``.

The robot is placed so that its lowest point sits :data:`SPAWN_CLEARANCE` above the terrain in
the *spawn pose* (every hinge at the in-range angle closest to 0), stored as the keyframe
``spawn``, which the locomotion env resets around. In an exported file (:func:`export_xml`) it is
also the default pose ``qpos0``, so tools that start from ``qpos0`` (``gymnasium.make("Ant-v5",
xml_file=...)``, MuJoCo's viewer) start from it.
"""

from __future__ import annotations

import functools
import hashlib
import math
import warnings
from pathlib import Path

import mujoco
import numpy as np

with warnings.catch_warnings():  # headless machines: glfw complains about a missing DISPLAY
    warnings.simplefilter("ignore")
    from dm_control import mjcf

from robonet.envs.design import RobotDesign
from robonet.envs.terrains import Terrain, resolve_terrain

__all__ = ["build_model", "compile_model", "export_xml", "model_xml", "node_name", "spawn_lift", "spawn_qpos",
           "GroundClearance", "SPAWN_CLEARANCE"]

SPAWN_CLEARANCE = 0.01
"""Metres between the robot's lowest point and the ground in the spawn pose."""


def node_name(path) -> str:
    """Readable name of the node at a slot path: ``torso`` or ``link_0_2``."""
    return "link_" + "_".join(str(int(i)) for i in path) if path else "torso"


def _suffix(path) -> str:
    return node_name(path)[len("link_"):]


def _slot_quat(yaw: float, pitch: float) -> np.ndarray:
    """Quaternion of a frame turned by ``yaw`` about z, then ``pitch`` about the new y (degrees)."""
    qz = np.array([math.cos(math.radians(yaw) / 2), 0.0, 0.0, math.sin(math.radians(yaw) / 2)])
    qy = np.array([math.cos(math.radians(pitch) / 2), 0.0, math.sin(math.radians(pitch) / 2), 0.0])
    out = np.empty(4)
    mujoco.mju_mulQuat(out, qz, qy)
    return out


def _spawn_angle(limits) -> float:
    """The in-range hinge angle closest to 0 (degrees): where the spawn pose puts the joint."""
    low, high = float(limits[0]), float(limits[1])
    return min(max(0.0, low), high)


def _turned(quat: np.ndarray, axis, degrees: float) -> np.ndarray:
    """``quat`` followed by a turn of ``degrees`` about ``axis`` (in the turned frame)."""
    axis = np.asarray(axis, dtype=float)
    half = math.radians(degrees) / 2
    turn = np.concatenate([[math.cos(half)], math.sin(half) * axis / np.linalg.norm(axis)])
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(quat, dtype=float), turn)
    return out


def _arena(name: str) -> mjcf.RootElement:
    arena = mjcf.RootElement(model=name)
    arena.compiler.angle = "degree"
    arena.compiler.inertiafromgeom = "true"
    arena.option.timestep = 0.01
    arena.option.integrator = "RK4"
    arena.default.joint.set_attributes(armature=1, damping=1, limited=True)
    arena.default.geom.set_attributes(conaffinity=0, condim=3, density=5.0, friction=[1, 0.5, 0.5], margin=0.01,
                                      rgba=[0.8, 0.6, 0.4, 1])
    arena.asset.add("texture", name="sky", type="skybox", builtin="gradient", rgb1=[0.4, 0.6, 0.8], rgb2=[0, 0, 0],
                    width=100, height=100)
    arena.visual.headlight.set_attributes(ambient=[0.3, 0.3, 0.3], diffuse=[0.5, 0.5, 0.5])
    arena.worldbody.add("light", name="sun", directional=True, pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.6, 0.6, 0.6])
    return arena


def _add_robot(arena: mjcf.RootElement, design: RobotDesign, spawn_as_default: bool = False) -> None:
    space = design.space
    bodies = {(): arena.worldbody.add("body", name="torso", pos=[0, 0, 0])}
    torso = bodies[()]
    torso.add("joint", name="root", type="free", armature=0, damping=0, limited=False, margin=0.01)
    torso.add("camera", name="track", mode="trackcom", pos=[0, -3, 0.3], xyaxes=[1, 0, 0, 0, 0, 1])
    torso.add("geom", name="torso_geom", type="sphere", size=[space.torso_radius])
    for path in design.paths:  # parents come before their children
        if not path:
            continue
        slot = design.slot(path)
        parent = path[:-1]
        # The parent's anchor: the torso's centre, or the tip of the parent link.
        anchor = np.array([design.value(parent, "length"), 0, 0]) if parent else np.zeros(3)
        quat = _slot_quat(slot.yaw, slot.pitch)
        pos = np.empty(3)
        mujoco.mju_rotVecQuat(pos, np.array([slot.offset, 0.0, 0.0]), quat)
        # spawn_as_default: a hinge whose range excludes 0 (Ant-v5's 30-70 degree ankles) gets
        # ``ref`` = its spawn angle and its body is drawn turned by that angle, so a joint angle
        # means the same pose as without ``ref`` and the default pose qpos0 is the spawn pose.
        ref = _spawn_angle(slot.range) if spawn_as_default and slot.joint == "hinge" else 0.0
        if ref:
            quat = _turned(quat, slot.axis, ref)
        body = bodies[parent].add("body", name=node_name(path), pos=anchor + pos, quat=quat)
        bodies[path] = body
        length, radius = design.value(path, "length"), design.value(path, "size")
        body.add("geom", name=f"{node_name(path)}_geom", type="capsule", fromto=[0, 0, 0, length, 0, 0],
                 size=[radius])
        if slot.joint == "hinge":
            joint = body.add("joint", name=f"hinge_{_suffix(path)}", type="hinge", pos=[0, 0, 0], axis=slot.axis,
                             range=slot.range, **({"ref": ref} if ref else {}))
            arena.actuator.add("motor", name=f"motor_{_suffix(path)}", joint=joint, gear=[design.value(path, "gear")],
                               ctrlrange=[-1, 1], ctrllimited=True)


_HINGE_OR_SLIDE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def spawn_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The spawn pose of ``model``'s joints: ``qpos0`` with each limited hinge/slide clipped into its range."""
    qpos = model.qpos0.copy()
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in _HINGE_OR_SLIDE and model.jnt_limited[j]:
            a = model.jnt_qposadr[j]
            qpos[a] = np.clip(qpos[a], *model.jnt_range[j])
    return qpos


class GroundClearance:
    """How far a robot's geoms are above the terrain, for placing it without touching the ground.

    Built once per model (the geom layout is fixed), called per placement with an ``MjData``
    whose geom poses are current (call ``mj_kinematics`` first). Capsules are sampled at 5
    points along their axis, other geoms are bounded by their bounding sphere.
    """

    def __init__(self, model: mujoco.MjModel):
        self.geoms = np.flatnonzero(model.geom_bodyid != 0)
        capsule = model.geom_type[self.geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        radius = model.geom_rbound[self.geoms].copy()
        radius[capsule] = model.geom_size[self.geoms[capsule], 0]
        half = np.where(capsule, model.geom_size[self.geoms, 1], 0.0)
        self.along = half[:, None, None] * np.linspace(-1.0, 1.0, 5)[None, :, None]  # [G, 5, 1]
        self.radius = np.repeat(radius[:, None], 5, axis=1)  # [G, 5]

    def lift(self, data: mujoco.MjData, terrain: Terrain, clearance: float = 0.0) -> float:
        """Vertical shift that puts the lowest point ``clearance`` above ``terrain`` (positive: lift)."""
        if self.geoms.size == 0:
            return 0.0
        axis = data.geom_xmat[self.geoms][:, 2::3]  # column 2 of each row-major rotation: the local z axis
        pts = data.geom_xpos[self.geoms][:, None, :] + self.along * axis[:, None, :]  # [G, 5, 3]
        r = self.radius
        need = terrain.height_near(pts[..., 0], pts[..., 1], r) + r + clearance - pts[..., 2]
        return float(need.max())


def spawn_lift(model: mujoco.MjModel, data: mujoco.MjData, terrain: Terrain, clearance: float = 0.0) -> float:
    """Vertical shift that puts the robot's lowest point ``clearance`` above ``terrain`` (see :class:`GroundClearance`)."""
    return GroundClearance(model).lift(data, terrain, clearance)


def build_model(design: RobotDesign, terrain: str | Terrain = "flat", *,
                spawn_as_default: bool = False) -> mjcf.RootElement:
    """The PyMJCF arena: terrain, Ant-v5 physics defaults and the robot on a free joint.

    The torso is placed at the terrain's ``spawn_xy``, at the height where the spawn pose clears
    the ground by :data:`SPAWN_CLEARANCE`; that pose is the keyframe ``spawn``.

    Args:
        design: the robot.
        terrain: a registered name, a ``Terrain`` or a ``{"name": ..., **params}`` mapping.
        spawn_as_default: also make the spawn pose the model's default pose ``qpos0``, for tools
            that start from ``qpos0`` (``gymnasium.make("Ant-v5", xml_file=...)``): a hinge whose
            range excludes 0 gets its spawn angle as ``ref``, its body turned to match, so every
            joint angle means the same pose. MuJoCo computes its constraint regularisation at
            ``qpos0``, so for such designs contact forces differ very slightly from the default
            model's; designs whose hinge ranges contain 0 compile to the same model either way.
    """
    if not isinstance(design, RobotDesign):
        raise TypeError(f"design must be a RobotDesign, got {type(design).__name__}")
    terrain = resolve_terrain(terrain)
    digest = hashlib.sha1(f"{design.key}|{design.space.to_dict()}".encode()).hexdigest()[:10]
    arena = _arena(f"robonet_{digest}")
    terrain.add_to(arena)
    _add_robot(arena, design, spawn_as_default)
    # Place the spawn pose: compile once at the origin, measure the clearance, move the torso.
    model = mujoco.MjModel.from_xml_string(arena.to_xml_string(), arena.get_assets())
    data = mujoco.MjData(model)
    qpos = spawn_qpos(model)
    x, y = terrain.spawn_xy
    qpos[:3] = [x, y, float(np.asarray(terrain.height(x, y)))]
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    qpos[2] += spawn_lift(model, data, terrain, SPAWN_CLEARANCE)
    arena.find("body", "torso").pos = qpos[:3]
    arena.keyframe.add("key", name="spawn", qpos=qpos)
    return arena


@functools.lru_cache(maxsize=256)
def _cached_xml(design: RobotDesign, terrain: Terrain) -> tuple[str, tuple]:
    arena = build_model(design, terrain)
    return arena.to_xml_string(), tuple(sorted(arena.get_assets().items()))


def model_xml(design: RobotDesign, terrain: str | Terrain = "flat") -> str:
    """The model's XML text (cached per design and terrain)."""
    return _cached_xml(design, resolve_terrain(terrain))[0]


def compile_model(design: RobotDesign, terrain: str | Terrain = "flat") -> mujoco.MjModel:
    """A fresh ``MjModel`` of the design on the terrain; the XML is cached, so repeats cost one compile."""
    xml, assets = _cached_xml(design, resolve_terrain(terrain))
    return mujoco.MjModel.from_xml_string(xml, dict(assets))


def export_xml(design: RobotDesign, path_or_dir: str | Path, terrain: str | Terrain = "flat") -> Path:
    """Write a standalone MJCF file (``*.xml`` path, or a folder for ``<model name>.xml``) and return its path.

    The file's default pose ``qpos0`` is the spawn pose (``build_model(spawn_as_default=True)``),
    also stored as the keyframe ``spawn``: ``python -m mujoco.viewer --mjcf=<path>`` shows it, and
    ``gymnasium.make("Ant-v5", xml_file=<path>)`` resets around it.
    """
    arena = build_model(design, terrain, spawn_as_default=True)
    path = Path(path_or_dir)
    if path.suffix.lower() != ".xml":
        path = path / f"{arena.model}.xml"
    path.parent.mkdir(parents=True, exist_ok=True)
    mjcf.export_with_assets(arena, str(path.parent), path.name)
    return path
