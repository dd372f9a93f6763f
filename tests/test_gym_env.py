"""A found design in Gymnasium: robonet's own env passes check_env and steps like LocomotionEnv; an exported
XML starts Gymnasium's Ant-v5 from the spawn pose."""

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from robonet.envs import GYM_ID, DesignSpace, LocomotionEnv, ant_v5_design, export_xml, make_gym, random_design
from robonet.envs.mjcf import build_model


def test_registered_env_passes_gymnasiums_checker():
    env = gym.make(GYM_ID, design=ant_v5_design().to_json(), terrain={"name": "incline", "angle": 10})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # also makes it again with render_mode="rgb_array" and renders a frame
    # Unbounded observations, like Ant-v5's, are the only remarks.
    assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
    assert env.unwrapped.terrain.angle == 10 and env.observation_space.dtype == np.float32
    env.close()


def test_a_step_matches_locomotion_env_for_the_same_seed_and_actions():
    design = ant_v5_design()
    gym_env = make_gym(design, "incline", max_episode_steps=30)
    torch_env = LocomotionEnv(design, "incline", num_envs=1, seed=11, max_episode_steps=30)
    obs, info = gym_env.reset(seed=11)
    td = torch_env.reset()
    assert np.array_equal(obs, td["observation"][0].numpy()) and info["forward_distance"] == 0.0
    rng = np.random.default_rng(0)
    for t in range(30):
        action = rng.uniform(-1, 1, gym_env.action_space.shape).astype(np.float32)
        obs, reward, terminated, truncated, info = gym_env.step(action)
        td = torch_env.step(td.set("action", torch.from_numpy(action)[None]))["next"]
        assert np.array_equal(obs, td["observation"][0].numpy()), t
        assert reward == float(td["reward"][0, 0]) and terminated == bool(td["terminated"][0, 0])
        assert truncated == bool(td["truncated"][0, 0]) == (t == 29)
        assert info["forward_distance"] == pytest.approx(float(td["forward_distance"][0, 0]))
        if terminated:
            break


def test_bad_design_or_render_mode_is_one_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="design file 'nowhere.json' does not exist"):
        make_gym("nowhere.json")
    with pytest.raises(ValueError, match="render_mode 'human' is not allowed"):
        make_gym(ant_v5_design(), render_mode="human")


def test_exported_xml_starts_ant_v5_from_the_spawn_pose(tmp_path):
    design = ant_v5_design()  # ankles limited to 30-70 degrees: qpos0 = 0 lies outside their range
    path = export_xml(design, tmp_path / "ant.xml")
    model = mujoco.MjModel.from_xml_path(str(path))
    spawn = model.key_qpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "spawn")]
    np.testing.assert_allclose(model.qpos0, spawn, atol=1e-9)
    assert np.all((model.qpos0[7:] >= model.jnt_range[1:, 0] - 1e-9) & (model.qpos0[7:] <= model.jnt_range[1:, 1] + 1e-9))
    env = gym.make("Ant-v5", xml_file=str(path))
    env.reset(seed=0)
    for t in range(100):  # from qpos0 with the ankles at 0 it terminated at step 4
        _, _, terminated, _, _ = env.step(np.zeros(env.action_space.shape))
        assert not terminated, f"Ant-v5 terminated at step {t + 1}"
    env.close()


def test_spawn_as_default_keeps_every_joint_angles_pose():
    """``ref`` turns the body by the spawn angle: the same qpos gives the same geometry in both models."""
    design = ant_v5_design()
    plain, moved = (mujoco.MjModel.from_xml_string(build_model(design, spawn_as_default=s).to_xml_string())
                    for s in (False, True))
    rng = np.random.default_rng(1)
    for _ in range(3):
        qpos = plain.key_qpos[0] + np.concatenate([np.zeros(7), rng.uniform(-0.2, 0.2, plain.nq - 7)])
        poses = []
        for m in (plain, moved):
            d = mujoco.MjData(m)
            d.qpos[:] = qpos
            mujoco.mj_kinematics(m, d)
            poses.append(d.geom_xpos.copy())
        np.testing.assert_allclose(poses[0], poses[1], atol=1e-9)
    # A design whose hinge ranges contain 0 compiles to the very same model.
    other = random_design(DesignSpace(), 5, np.random.default_rng(3))
    assert build_model(other).to_xml_string() == build_model(other, spawn_as_default=True).to_xml_string()
