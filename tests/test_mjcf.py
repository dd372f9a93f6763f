import os

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robonet.envs import mjcf as robonet_mjcf
from robonet.envs.design import DesignSpace
from robonet.envs.mjcf import (
    SPAWN_CLEARANCE,
    build_model,
    compile_model,
    export_xml,
    model_xml,
    node_name,
    spawn_lift,
)
from robonet.envs.presets import ant_v5_design, random_design
from robonet.envs.terrains import make_terrain

GYM_ANT = os.path.join(os.path.dirname(__import__("gymnasium").__file__), "envs", "mujoco", "assets", "ant.xml")
BAD = [int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQVEL),
       int(mujoco.mjtWarning.mjWARN_BADQACC)]




def _hinges(model):
    """Each hinge as (anchor rel. to the torso, axis, range), canonical in sign, at qpos0 with the torso at the origin."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[:3] = 0
    mujoco.mj_kinematics(model, data)
    out = {}
    for j in np.flatnonzero(model.jnt_type == int(mujoco.mjtJoint.mjJNT_HINGE)):
        axis, (lo, hi) = data.xaxis[j].copy(), model.jnt_range[j]
        if axis[np.flatnonzero(np.abs(axis) > 1e-9)[0]] < 0:  # the same hinge about -axis has range (-hi, -lo)
            axis, lo, hi = -axis, -hi, -lo
        out[j] = tuple(np.round(np.concatenate([data.xanchor[j], axis, [lo, hi]]), 9))
    return out


def test_ant_v5_design_matches_gymnasium_ant():
    ours, gym = compile_model(ant_v5_design()), mujoco.MjModel.from_xml_path(GYM_ANT)
    for attr in ("nq", "nv", "nu", "nbody", "njnt", "ngeom"):
        assert getattr(ours, attr) == getattr(gym, attr), attr
    assert ours.opt.timestep == gym.opt.timestep == 0.01
    assert ours.opt.integrator == gym.opt.integrator == int(mujoco.mjtIntegrator.mjINT_RK4)
    # Same masses and principal inertias, body by body (our link frames are turned, theirs world-aligned).
    key = lambda m: sorted((round(float(m.body_mass[b]), 9), *np.round(np.sort(m.body_inertia[b]), 9))  # noqa: E731
                           for b in range(m.nbody))
    assert key(ours) == key(gym)
    assert ours.body_mass.sum() == pytest.approx(0.91088, abs=1e-5)
    # Same hinges: place, axis and range.
    h_ours, h_gym = _hinges(ours), _hinges(gym)
    assert sorted(h_ours.values()) == sorted(h_gym.values())
    # Same actuators: one motor per hinge, same gear and control range.
    act = lambda m, h: sorted((h[m.actuator_trnid[a, 0]], m.actuator_gear[a, 0], *m.actuator_ctrlrange[a])  # noqa: E731
                              for a in range(m.nu))
    assert act(ours, h_ours) == act(gym, h_gym)
    assert set(ours.actuator_ctrllimited) == {1} and set(ours.actuator_gear[:, 0]) == {150.0}
    # Same joint and contact physics.
    assert sorted(ours.dof_armature) == sorted(gym.dof_armature)
    assert sorted(ours.dof_damping) == sorted(gym.dof_damping)
    for attr in ("geom_friction", "geom_margin", "geom_condim", "geom_conaffinity", "geom_contype"):
        assert sorted(map(tuple, np.atleast_2d(getattr(ours, attr).T).T)) == sorted(
            map(tuple, np.atleast_2d(getattr(gym, attr).T).T)), attr


def test_names_follow_slot_paths_and_actuators_follow_canonical_order():
    space = DesignSpace()
    d = random_design(space, 7, np.random.default_rng(3))
    m = compile_model(d)
    hinged = [p for p in d.paths if p and d.slot(p).joint == "hinge"]
    assert [m.actuator(a).name for a in range(m.nu)] == [f"motor_{node_name(p)[5:]}" for p in hinged]
    assert [m.joint(m.actuator_trnid[a, 0]).name for a in range(m.nu)] == [f"hinge_{node_name(p)[5:]}" for p in hinged]
    assert {m.body(b).name for b in range(1, m.nbody)} == {node_name(p) for p in d.paths}
    assert m.geom("torso_geom").size[0] == space.torso_radius
    for p in d.paths[1:]:
        assert m.geom(f"{node_name(p)}_geom").size[0] == pytest.approx(d.value(p, "size"))
        assert m.actuator(f"motor_{node_name(p)[5:]}").gear[0] == d.value(p, "gear")
    assert node_name((0, 2)) == "link_0_2" and node_name(()) == "torso"


def test_build_model_is_a_pymjcf_arena_and_the_xml_is_cached():
    d = ant_v5_design()
    arena = build_model(d, "incline")
    assert isinstance(arena, robonet_mjcf.mjcf.RootElement)  # dm_control's PyMJCF root
    assert arena.find("joint", "root").type == "free" and arena.find("geom", "floor") is not None
    assert model_xml(d, "incline") == model_xml(d, make_terrain("incline"))
    assert model_xml(d, "incline") != model_xml(d, "flat")
    a, b = compile_model(d), compile_model(d)
    a.opt.timestep = 0.5
    assert b.opt.timestep == 0.01  # every call gives a fresh model


def test_export_xml_is_standalone(tmp_path):
    d = ant_v5_design()
    path = export_xml(d, tmp_path / "designs", terrain="stairs")
    assert path.suffix == ".xml" and path.exists()
    other = export_xml(d, tmp_path / "ant.xml")
    assert other == tmp_path / "ant.xml"
    m = mujoco.MjModel.from_xml_path(str(path))  # what `python -m mujoco.viewer --mjcf=...` does
    data = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, data, m.key("spawn").id)
    mujoco.mj_step(m, data, 50)
    assert m.nu == 8 and np.isfinite(data.qpos).all() and data.qpos[2] > 0.3


@pytest.mark.slow
@settings(max_examples=200, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), num_nodes=st.integers(1, 12))
def test_every_random_design_compiles_spawns_clear_and_steps(seed, num_nodes):
    rng = np.random.default_rng(seed)
    d = random_design(DesignSpace(max_nodes=12), num_nodes, rng)
    terrain = make_terrain(["flat", "incline", "stairs"][seed % 3])
    m = compile_model(d, terrain)
    assert m.nu == sum(1 for p in d.paths if p and d.slot(p).joint == "hinge")
    data = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, data, m.key("spawn").id)
    mujoco.mj_forward(m, data)
    # The spawn pose puts the lowest point exactly SPAWN_CLEARANCE above the ground: nothing starts inside it.
    assert spawn_lift(m, data, terrain, 0.0) == pytest.approx(-SPAWN_CLEARANCE, abs=1e-6)
    assert all(c.dist >= -1e-9 for c in data.contact)
    for _ in range(20):
        data.ctrl[:] = rng.uniform(-1, 1, m.nu)
        mujoco.mj_step(m, data, 5)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
    assert all(data.warning[w].number == 0 for w in BAD)


def test_bad_input_is_named():
    with pytest.raises(TypeError, match="design must be a RobotDesign, got str"):
        build_model("ant")
    with pytest.raises(ValueError, match="unknown terrain 'moon'; available: .*flat"):
        compile_model(ant_v5_design(), "moon")
