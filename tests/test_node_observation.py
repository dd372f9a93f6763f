import copy
import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import check_env_specs

from robonet.envs import DesignSpace, ant_v5_design, random_design
from robonet.envs.locomotion import LocomotionEnv
from robonet.envs.mjcf import build_model, node_name
from robonet.envs.node_observation import GRAPH_KEYS, NODE_FEATURES, ROOT_FEATURES, NodeObservation

COL = {f: i for i, f in enumerate(NODE_FEATURES)}
ROOT = {f: i for i, f in enumerate(ROOT_FEATURES)}


def cols(*names):
    return [COL[n] for n in names]


def hand_pose(model, data, seed=0):
    """A tilted, moving pose set joint by joint by name (the torso turned about a skew axis)."""
    rng = np.random.default_rng(seed)
    mujoco.mj_resetData(model, data)
    root = model.joint("root")
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    quat = np.r_[math.cos(0.35), math.sin(0.35) * axis]
    data.qpos[root.qposadr[0]:root.qposadr[0] + 7] = [0.1, -0.2, 0.7, *quat]
    data.qvel[root.dofadr[0]:root.dofadr[0] + 6] = rng.uniform(-1, 1, 6)
    angles = {}
    for j in range(model.njnt):
        jt = model.joint(j)
        if jt.name == "root":
            continue
        lo, hi = model.jnt_range[j]
        angles[jt.name] = (rng.uniform(lo, hi), rng.uniform(-2, 2))
        data.qpos[jt.qposadr[0]], data.qvel[jt.dofadr[0]] = angles[jt.name]
    mujoco.mj_forward(model, data)
    return angles


def observe_one(design, model, data):
    nodes = NodeObservation(design, model, 1)
    nodes.record(0, data)
    node_obs, root_obs = nodes.observe(data.qpos[None].copy(), data.qvel[None].copy(), np.array([0.5]))
    return nodes, node_obs[0], root_obs[0]


def expected_row(model, data, path, design):
    """One node's features read straight from MuJoCo's API, in the torso frame."""
    torso = model.body("torso").id
    b = model.body(node_name(path)).id
    R = data.xmat[torso].reshape(3, 3)
    res_b, res_t = np.zeros(6), np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, res_b, 0)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, torso, res_t, 0)
    tip = data.xpos[b] + data.xmat[b].reshape(3, 3)[:, 0] * design.value(path, "length")
    return {
        "pos": R.T @ (data.xpos[b] - data.xpos[torso]), "tip": R.T @ (tip - data.xpos[torso]),
        "lin": R.T @ (res_b[3:] - res_t[3:]), "ang": R.T @ (res_b[:3] - res_t[:3]),
    }


def test_ant_node_observation_matches_hand_read_mjdata():
    design = ant_v5_design()
    env = LocomotionEnv(design, num_envs=1, seed=0, node_observations=True)
    model, data = env.model, mujoco.MjData(env.model)
    angles = hand_pose(model, data)
    nodes, obs, root = observe_one(design, model, data)
    assert nodes.paths == design.paths and obs.shape == (13, len(NODE_FEATURES))
    R = data.xmat[model.body("torso").id].reshape(3, 3)
    for r, path in enumerate(design.paths):
        if not path:
            assert not obs[r].any()  # the torso's row: its features are the root token's
            continue
        hinge = f"hinge_{node_name(path)[5:]}"
        if hinge in angles:
            angle, vel = angles[hinge]
            assert obs[r, COL["joint_angle"]] == pytest.approx(angle, abs=1e-6)
            assert obs[r, COL["joint_velocity"]] == pytest.approx(vel, abs=1e-5)
            assert np.allclose(obs[r, cols("axis_x", "axis_y", "axis_z")], R.T @ data.joint(hinge).xaxis, atol=1e-6)
            assert np.allclose(obs[r, cols("range_low", "range_high")], model.joint(hinge).range, atol=1e-6)
        else:  # the Ant's welded auxiliary segments: no joint, no axis, no range
            assert len(path) == 1 and not obs[r, :2].any() and not obs[r, cols("axis_x", "axis_y", "axis_z")].any()
        exp = expected_row(model, data, path, design)
        assert np.allclose(obs[r, cols("pos_x", "pos_y", "pos_z")], exp["pos"], atol=1e-6)
        assert np.allclose(obs[r, cols("tip_x", "tip_y", "tip_z")], exp["tip"], atol=1e-6)
        assert np.allclose(obs[r, cols("linvel_x", "linvel_y", "linvel_z")], exp["lin"], atol=1e-5)
        assert np.allclose(obs[r, cols("angvel_x", "angvel_y", "angvel_z")], exp["ang"], atol=1e-5)
        assert list(obs[r, cols("length", "size", "gear", "cost")]) == pytest.approx(
            [design.value(path, a) for a in ("length", "size", "gear", "cost")])
    # A welded segment turns with the torso: no angular velocity relative to it.
    assert np.allclose(obs[1, cols("angvel_x", "angvel_y", "angvel_z")], 0.0, atol=1e-6)
    # The root token: gravity, forward and velocities in the torso frame.
    assert np.allclose(root[[ROOT["gravity_x"], ROOT["gravity_y"], ROOT["gravity_z"]]], R.T @ [0, 0, -1], atol=1e-6)
    assert np.allclose(root[[ROOT["forward_x"], ROOT["forward_y"], ROOT["forward_z"]]], R.T @ [1, 0, 0], atol=1e-6)
    assert np.allclose(root[[ROOT["linvel_x"], ROOT["linvel_y"], ROOT["linvel_z"]]], R.T @ data.qvel[:3], atol=1e-6)
    assert np.allclose(root[[ROOT["angvel_x"], ROOT["angvel_y"], ROOT["angvel_z"]]], data.qvel[3:6], atol=1e-6)


def test_the_env_returns_the_state_after_the_step_not_before_its_last_substep():
    design = ant_v5_design()
    env = LocomotionEnv(design, num_envs=2, seed=3, node_observations=True)
    td = env.reset()
    torch.manual_seed(0)
    for _ in range(4):
        td = env.step(env.rand_action(td))["next"].exclude("reward")
    for i in range(2):
        d = copy.copy(env.data(i))
        mujoco.mj_forward(env.model, d)  # MjData after mj_step holds poses of the last substep's start
        R = d.xmat[1].reshape(3, 3)
        for r, path in enumerate(design.paths[1:], start=1):
            exp = expected_row(env.model, d, path, design)
            assert np.allclose(td["node_obs"][i, r, cols("pos_x", "pos_y", "pos_z")].numpy(), exp["pos"], atol=1e-5)
            assert np.allclose(td["node_obs"][i, r, cols("linvel_x", "linvel_y", "linvel_z")].numpy(), exp["lin"],
                               atol=1e-4)
            hinge = f"hinge_{node_name(path)[5:]}"
            if len(path) > 1:
                assert td["node_obs"][i, r, 0].item() == pytest.approx(d.joint(hinge).qpos[0], abs=1e-6)
                assert td["node_obs"][i, r, 1].item() == pytest.approx(d.joint(hinge).qvel[0], abs=1e-5)
        assert td["root_obs"][i, 0].item() == pytest.approx(td["observation"][i, 0].item())
        assert np.allclose(td["root_obs"][i, 1:4].numpy(), R.T @ [0, 0, -1], atol=1e-6)


def test_layout_of_the_ant_v5_design():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, node_observations=True)
    td = env.reset()
    assert td["node_mask"].all() and td["node_obs"].shape == (2, 13, len(NODE_FEATURES))
    assert td["root_obs"].shape == (2, len(ROOT_FEATURES))
    assert td["node_parent"][0].tolist() == [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11]
    assert td["node_type"][0].tolist() == [0] + [2, 1, 1] * 4
    assert td["node_depth"][0].tolist() == [0] + [1, 2, 3] * 4
    assert td["node_slot"][0].tolist() == [-1, 0, 0, 0, 1, 0, 0, 2, 0, 0, 3, 0, 0]
    assert td["actuator_node"][0].tolist() == [2, 3, 5, 6, 8, 9, 11, 12, -1, -1, -1, -1]
    assert td["actuator_mask"][0].tolist() == [True] * 8 + [False] * 4
    # Each actuator's row is the node of the joint it drives (the env's action order).
    paths = ant_v5_design().paths
    for k in range(env.action_dim):
        body = env.model.jnt_bodyid[env.model.actuator_trnid[k, 0]]
        assert env.model.body(body).name == node_name(paths[td["actuator_node"][0, k]])


@pytest.mark.parametrize("terrain, design", [
    ("flat", ant_v5_design()),
    ("incline", ant_v5_design()),
    ("stairs", random_design(DesignSpace(), 6, np.random.default_rng(1))),
    ("flat", DesignSpace().initial_design()),  # a lone torso: no links, no actuators
])
def test_check_env_specs_with_node_observations(terrain, design):
    env = LocomotionEnv(design, terrain, num_envs=2, seed=0, node_observations=True)
    check_env_specs(env, seed=0)
    N = design.space.max_nodes
    spec = env.observation_spec
    assert spec["node_obs"].shape == (2, N, len(NODE_FEATURES)) and spec["root_obs"].shape == (2, len(ROOT_FEATURES))
    assert spec["actuator_node"].shape == (2, N - 1) and spec["node_mask"].dtype == torch.bool
    td = env.reset()
    assert set(GRAPH_KEYS) <= set(td.keys())
    # Rows are the canonical slot-path order (the design env's rows); padded rows are zero and masked out.
    assert env.node_observation.paths == design.paths
    n = design.num_nodes
    assert td["node_mask"][0].tolist() == [True] * n + [False] * (N - n)
    assert not td["node_obs"][:, n:].any() and (td["node_type"][:, n:] == -1).all()
    assert int(td["actuator_mask"][0].sum()) == env.action_dim


def test_flag_off_changes_nothing_and_on_keeps_the_flat_observation():
    design = random_design(DesignSpace(), 5, np.random.default_rng(2))
    off = LocomotionEnv(design, num_envs=3, seed=4)
    on = LocomotionEnv(design, num_envs=3, seed=4, node_observations=True)
    assert off.node_observation is None and not set(GRAPH_KEYS) & set(off.observation_spec.keys())
    torch.manual_seed(5)
    a = off.rollout(30, break_when_any_done=False)
    torch.manual_seed(5)
    b = on.rollout(30, break_when_any_done=False)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert set(b.keys()) - set(a.keys()) == set(GRAPH_KEYS)


def _reversed_siblings_model(design):
    """The design's model with every body's children, and the actuators, in reverse order."""
    arena = build_model(design)
    root = ET.fromstring(arena.to_xml_string())
    for body in root.iter("body"):
        kids = [c for c in body if c.tag == "body"]
        for c in kids:
            body.remove(c)
        body.extend(reversed(kids))
    act = root.find("actuator")
    motors = list(act)
    for m in motors:
        act.remove(m)
    act.extend(reversed(motors))
    root.remove(root.find("keyframe"))  # its qpos is in the other model's joint order
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"), arena.get_assets())


@pytest.mark.parametrize("design", [ant_v5_design(), random_design(DesignSpace(), 8, np.random.default_rng(3))])
def test_two_sibling_orders_agree_up_to_the_permutation(design):
    canonical = LocomotionEnv(design, num_envs=1, node_observations=True).model
    reordered = _reversed_siblings_model(design)
    assert [reordered.body(i).name for i in range(reordered.nbody)] != [canonical.body(i).name
                                                                       for i in range(canonical.nbody)]
    obs = {}
    for name, model in (("canonical", canonical), ("reordered", reordered)):
        data = mujoco.MjData(model)
        mujoco.mj_resetData(model, data)
        for j in range(model.njnt):  # the same physical state, set joint by joint by name
            jt = model.joint(j)
            ref = canonical.joint(jt.name)
            rng = np.random.default_rng(ref.id)
            q = [0.0, 0.0, 0.6, 0.96, 0.1, -0.2, 0.15] if jt.name == "root" else [rng.uniform(*ref.range)]
            data.qpos[jt.qposadr[0]:jt.qposadr[0] + len(q)] = q
            nv = 6 if jt.name == "root" else 1
            data.qvel[jt.dofadr[0]:jt.dofadr[0] + nv] = rng.uniform(-1, 1, nv)
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
        mujoco.mj_forward(model, data)
        nodes, node_obs, root_obs = observe_one(design, model, data)
        t = nodes.tensors(node_obs[None], root_obs[None])
        paths = nodes.paths
        act = [paths[i] for i in t["actuator_node"][0].tolist() if i >= 0]
        motors = [model.actuator(k).name for k in range(model.nu)]
        parent = {paths[r]: (paths[p] if p >= 0 else None) for r, p in enumerate(t["node_parent"][0].tolist())
                  if t["node_mask"][0, r]}
        obs[name] = (paths, node_obs, root_obs, dict(zip(motors, act)), parent, t)
    (pa, oa, ra, aa, par_a, ta), (pb, ob, rb, ab, par_b, tb) = obs["canonical"], obs["reordered"]
    assert pa != pb and sorted(pa) == sorted(pb)  # the rows are permuted ...
    perm = [pb.index(p) for p in pa]
    assert np.allclose(oa[: len(pa)], ob[perm], atol=1e-6)  # ... and agree row for row
    assert np.allclose(ra, rb, atol=1e-6)
    assert aa == ab and par_a == par_b  # each motor drives the same node; the same tree
    for k in ("node_type", "node_depth", "node_slot"):
        assert ta[k][0, : len(pa)].tolist() == tb[k][0, perm].tolist()


def test_a_blown_up_copy_keeps_its_last_node_observation():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, node_observations=True)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.zeros(2, 8)))["next"].exclude("reward")
    last_nodes, last_root = td["node_obs"].clone(), td["root_obs"].clone()
    env.data(0).qvel[:] = 1e30
    nxt = env.step(td.set("action", torch.zeros(2, 8)))["next"]
    assert nxt["terminated"][0].item()
    assert torch.equal(nxt["node_obs"][0], last_nodes[0]) and torch.equal(nxt["root_obs"][0], last_root[0])
    assert torch.isfinite(nxt["node_obs"]).all() and not torch.equal(nxt["node_obs"][1], last_nodes[1])
    # A skipped copy (partial step) keeps its observation too.
    td = nxt.exclude("reward").set("action", torch.ones(2, 8)).set("_step", torch.tensor([[False], [True]]))
    nxt2 = env.step(td)["next"]
    assert torch.equal(nxt2["node_obs"][0], nxt["node_obs"][0])


def test_bad_model_for_node_observations_is_named():
    design = ant_v5_design()
    other = random_design(DesignSpace(), 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="are not the design's nodes"):
        NodeObservation(other, LocomotionEnv(design).model, 1)
