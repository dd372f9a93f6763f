import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import check_env_specs

from robonet.envs.design import DesignSpace
from robonet.envs.locomotion import ANT_V5_REWARD, LocomotionEnv
from robonet.envs.mjcf import SPAWN_CLEARANCE, spawn_lift
from robonet.envs.presets import ant_v5_design, random_design
from robonet.envs.terrains import Flat, register_terrain


def zeros_policy(env):
    a = torch.zeros(env.num_envs, env.action_dim)
    return lambda td: td.set("action", a)




@pytest.mark.parametrize("terrain, num_envs, design", [
    ("flat", 3, ant_v5_design()),
    ("incline", 2, ant_v5_design()),
    ("stairs", 2, random_design(DesignSpace(), 5, np.random.default_rng(0))),
    ("flat", 2, DesignSpace().initial_design()),  # a lone torso: no actuators
])
def test_check_env_specs(terrain, num_envs, design):
    env = LocomotionEnv(design, terrain, num_envs=num_envs, seed=0)
    check_env_specs(env, seed=0)
    assert env.batch_size == (num_envs,) and env.action_spec.shape == (num_envs, env.action_dim)
    assert env.observation_spec["observation"].shape == (num_envs, env.obs_dim)


def test_not_wrapped_by_torchrl_frame_skip():
    env = LocomotionEnv(ant_v5_design(), frame_skip=5)
    assert type(env) is LocomotionEnv and env.substeps == 5 and env.dt == pytest.approx(0.05)
    assert env.obs_dim == 27 and env.action_dim == 8  # Ant-v5's 27 = 105 - 78 contact forces


@pytest.mark.parametrize("terrain", ["flat", "incline"])
def test_zero_action_ant_stands_for_the_whole_episode(terrain):
    env = LocomotionEnv(ant_v5_design(), terrain, num_envs=2, seed=0)
    td = env.rollout(1000, zeros_policy(env), break_when_any_done=False)
    nxt = td["next"]
    assert not nxt["terminated"].any()
    assert nxt["truncated"][:, -1].all() and not nxt["truncated"][:, :-1].any()
    assert (nxt["observation"][..., 0] > 0.3).all()  # torso height above the terrain
    assert nxt["forward_distance"][:, -1].abs().max() < 1.0
    ret = nxt["reward"].sum(1).squeeze(-1)
    assert torch.allclose(ret, torch.full((2,), 500.0), atol=20.0)  # healthy 0.5 x 1000 steps, little motion


def test_random_actions_make_the_ant_fall_and_terminate():
    env = LocomotionEnv(ant_v5_design(), num_envs=4, seed=0)
    torch.manual_seed(0)
    nxt = env.rollout(300, break_when_any_done=False)["next"]
    term = nxt["terminated"].squeeze(-1)
    assert term.any(), "random actions should topple the Ant within 300 steps"
    assert not nxt["truncated"].any()
    # At a fall the torso is down (the Ant's torso radius is 0.25 m) and no healthy reward is paid.
    assert (nxt["observation"][..., 0][term] < 0.3).all()
    assert torch.allclose(nxt["reward"].squeeze(-1)[term], nxt["forward_speed"].squeeze(-1)[term])


def test_partial_reset_resets_only_the_masked_rows():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, max_episode_steps=8)
    td = env.reset()
    torch.manual_seed(0)
    for _ in range(5):
        td = env.rand_step(td)
        td = td["next"].exclude("reward")
    before = td["observation"].clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    out = env.reset(td)
    assert torch.equal(out["observation"][1], before[1])
    assert not torch.equal(out["observation"][0], before[0])
    assert out["forward_distance"][0].item() == 0.0
    # Row 1 is 3 steps from its time limit, row 0 starts a new episode.
    td = out.exclude("_reset")
    done_at = []
    for _ in range(8):
        td = env.step(td.set("action", torch.zeros(2, 8)))
        done_at.append(td["next", "truncated"].squeeze(-1).tolist())
        td = td["next"].exclude("reward")
    assert [t for t, d in enumerate(done_at) if d[1]][0] == 2
    assert [t for t, d in enumerate(done_at) if d[0]][0] == 7


@pytest.mark.parametrize("node_observations", [False, True])
def test_step_and_maybe_reset_equals_torchrls_generic_one(node_observations):
    """The env's own step-then-reset gives what EnvBase's gives, key for key, through terminations
    (random actions topple the Ant), time limits and a blow-up."""
    from torchrl.envs import EnvBase

    def rollout(step_and_maybe_reset):
        env = LocomotionEnv(ant_v5_design(), num_envs=4, seed=2, max_episode_steps=25,
                            node_observations=node_observations)
        g, td, steps = torch.Generator().manual_seed(0), env.reset(), []
        for t in range(120):
            if t == 40:
                env.data(1).qvel[:] = 1e30                     # a blow-up ends row 1's episode
            td.set("action", torch.rand(4, 8, generator=g) * 2 - 1)
            out, td = step_and_maybe_reset(env, td)
            steps.append((out.clone(), td.clone()))
        return steps, env.blowups

    (own, own_blowups), (generic, generic_blowups) = rollout(LocomotionEnv.step_and_maybe_reset), \
        rollout(EnvBase._step_and_maybe_reset)
    assert own_blowups == generic_blowups == 1
    assert sum(int(out["next", "terminated"].sum()) for out, _ in own) > 1   # not only the blow-up
    for (out, nxt), (out_g, nxt_g) in zip(own, generic):
        for a, b in ((out, out_g), (nxt, nxt_g)):
            assert set(a.keys(True, True)) == set(b.keys(True, True))
            assert all(torch.equal(a[k], b[k]) for k in a.keys(True, True))


def test_seeding_makes_rollouts_reproducible():
    def run(seed):
        env = LocomotionEnv(ant_v5_design(), num_envs=3, seed=seed)
        torch.manual_seed(1)
        return env.rollout(40, break_when_any_done=False)

    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert not torch.equal(a["observation"][:, 0], c["observation"][:, 0])
    env = LocomotionEnv(ant_v5_design(), num_envs=3)
    env.set_seed(7)
    assert torch.equal(env.reset()["observation"], a["observation"][:, 0])


def test_threads_give_the_same_trajectories():
    acts = torch.rand(30, 4, 8, generator=torch.Generator().manual_seed(0)) * 2 - 1
    outs = []
    for threads in (1, 2):
        env = LocomotionEnv(ant_v5_design(), "incline", num_envs=4, seed=3, num_threads=threads)
        td, obs = env.reset(), []
        for a in acts:
            td = env.step_and_maybe_reset(td.set("action", a))[1]
            obs.append(td["observation"])
        env.close()
        outs.append(torch.stack(obs))
    assert torch.equal(outs[0], outs[1])


@pytest.mark.parametrize("blow_up", ["qvel", "qacc", "nan_qpos", "runaway"])
def test_a_physics_blow_up_ends_the_episode_without_reward(blow_up):
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.zeros(2, 8)))["next"].exclude("reward")
    last = td["observation"].clone()
    d = env.data(0)
    if blow_up == "qvel":
        d.qvel[:] = 1e30
    elif blow_up == "qacc":
        d.qfrc_applied[:] = 1e300
    elif blow_up == "runaway":  # finite and below MuJoCo's warning thresholds, but no robot runs at 2 km/s
        d.qvel[0] = 2000.0
    else:
        d.qpos[7] = np.nan
    nxt = env.step(td.set("action", torch.zeros(2, 8)))["next"]
    assert nxt["terminated"][0].item() and not nxt["terminated"][1].item()
    assert nxt["reward"][0].item() == 0.0 and nxt["forward_speed"][0].item() == 0.0
    assert torch.equal(nxt["observation"][0], last[0])  # the teleported state is never returned
    assert torch.isfinite(nxt["observation"]).all()
    assert nxt["reward"][1].item() == pytest.approx(0.5, abs=0.05)
    assert env.blowups == 1


def test_forward_distance_and_speed_are_measured_along_the_slope():
    env = LocomotionEnv(ant_v5_design(), "incline", num_envs=2, seed=1, reset_noise_scale=0.0)
    torch.manual_seed(2)
    td = env.reset()
    start = np.array([env.data(i).qpos[:3].copy() for i in range(2)])
    speeds = []
    for _ in range(40):
        td = env.step(env.rand_action(td))
        assert not td["next", "done"].any()
        speeds.append(td["next", "forward_speed"].squeeze(-1).double())
        td = td["next"].exclude("reward")
    fwd = np.array([math.cos(math.radians(15)), 0, math.sin(math.radians(15))])
    pos = np.array([env.data(i).qpos[:3] for i in range(2)])
    assert np.allclose(td["forward_distance"].squeeze(-1).numpy(), (pos - start) @ fwd, atol=1e-5)
    assert np.allclose(torch.stack(speeds).sum(0).numpy() * env.dt, (pos - start) @ fwd, atol=1e-4)
    # The height observation is measured from the slope, not from z = 0.
    h = pos[:, 2] - pos[:, 0] * math.tan(math.radians(15))
    assert np.allclose(td["observation"][:, 0].numpy(), h, atol=1e-5)


def test_ant_v5_reward_config_matches_gymnasium_standing_still():
    env = LocomotionEnv(ant_v5_design(), num_envs=1, seed=0, **ANT_V5_REWARD)
    ours = env.rollout(1000, zeros_policy(env), break_when_any_done=False)["next", "reward"].sum().item()
    g = gym.make("Ant-v5")
    g.reset(seed=0)
    theirs = sum(g.step(np.zeros(8))[1] for _ in range(1000))
    assert 980 < ours < 1000 and abs(ours - theirs) < 10  # 1 healthy - ~0.006 contact cost per step


def test_contact_forces_observation():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, include_contact_forces=True)
    check_env_specs(env, seed=0)
    assert env.obs_dim == 27 + 6 * 13  # Ant-v5's full 105
    obs = env.rollout(20, zeros_policy(env))["next", "observation"]
    forces = obs[..., 27:]
    assert forces.abs().max() <= 1.0 and forces.abs().sum() > 0


def test_a_user_registered_terrain_works_end_to_end(registry):
    @register_terrain("diagonal")
    class Diagonal(Flat):
        """Flat ground where forward is the +x+y diagonal and robots start at (1, -1)."""

        @property
        def forward(self):
            return np.array([1.0, 1.0, 0.0]) / math.sqrt(2)

        @property
        def spawn_xy(self):
            return (1.0, -1.0)

    env = LocomotionEnv(ant_v5_design(), "diagonal", num_envs=2, seed=0, reset_noise_scale=0.0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert np.allclose(env.data(0).qpos[:2], [1.0, -1.0])
    torch.manual_seed(0)
    for _ in range(30):
        td = env.step(env.rand_action(td))["next"].exclude("reward")
    d = env.data(1).qpos[:3] - np.array([1.0, -1.0, env.data(1).qpos[2]])
    assert td["forward_distance"][1].item() == pytest.approx((d[0] + d[1]) / math.sqrt(2), abs=1e-5)


def test_partial_steps_leave_skipped_rows_alone():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0)
    td = env.reset().set("action", torch.ones(2, 8))
    td.set("_step", torch.tensor([[True], [False]]))
    nxt = env.step(td)["next"]
    assert torch.equal(nxt["observation"][1], td["observation"][1]) and nxt["reward"][1].item() == 0.0
    assert not torch.equal(nxt["observation"][0], td["observation"][0])


def test_resets_never_start_inside_the_ground():
    space = DesignSpace(max_nodes=10)
    rng = np.random.default_rng(5)
    for k in range(6):
        d = random_design(space, 2 + k, rng)
        terrain = ["flat", "incline", "stairs"][k % 3]
        env = LocomotionEnv(d, terrain, num_envs=4, seed=k, reset_noise_scale=0.3)
        for _ in range(3):
            env.reset()
            for i in range(4):
                data = env.data(i)
                mujoco.mj_kinematics(env.model, data)
                assert spawn_lift(env.model, data, env.terrain, 0.0) <= -SPAWN_CLEARANCE + 1e-9


def test_a_lone_torso_constructs_steps_and_falls_at_once():
    env = LocomotionEnv(DesignSpace().initial_design(), num_envs=2, seed=0)
    assert env.action_dim == 0 and env.obs_dim == 1 + 4 + 6
    term = env.rollout(10, break_when_any_done=False)["next", "terminated"].squeeze(-1)
    assert term[:, :6].any(dim=1).all()  # the torso is the lowest point: it lands within 0.3 s and ends


@pytest.mark.parametrize("kwargs, error, message", [
    ({"terrain": "lava"}, ValueError, "unknown terrain 'lava'; available: "),
    ({"integrator": "verlet"}, ValueError, "unknown integrator 'verlet'; allowed: ['RK4', 'implicitfast'"),
    ({"num_envs": 0}, ValueError, "num_envs=0 is not allowed"),
    ({"frame_skip": 2.5}, ValueError, "frame_skip=2.5 is not allowed"),
    ({"reset_noise_scale": -1}, ValueError, "reset_noise_scale=-1"),
    ({"max_speed": 0}, ValueError, "max_speed=0.0 is not allowed; it must be > 0 (m/s)"),
    ({"healthy_reward": float("nan")}, ValueError, "healthy_reward=nan is not allowed; it must be a finite number"),
    ({"frameskip": 4}, ValueError, "unknown LocomotionEnv settings ['frameskip']; allowed: ['max_episode_steps',"),
    ({"settings": {"max_episode_steps": 8}}, TypeError, "settings must be a LocomotionSettings, got dict"),
])
def test_bad_arguments_are_named(kwargs, error, message):
    with pytest.raises(error) as err:
        LocomotionEnv(ant_v5_design(), **kwargs)
    assert message in str(err.value)
    with pytest.raises(TypeError, match="design must be a RobotDesign, got dict"):
        LocomotionEnv({"nodes": []})


def test_settings_hold_the_defaults_and_keywords_override_them():
    from robonet.envs import LocomotionSettings

    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, settings=LocomotionSettings(max_episode_steps=8),
                        healthy_reward=1.0)
    assert env.settings == LocomotionSettings(max_episode_steps=8, healthy_reward=1.0)
    assert (env.max_episode_steps, env.healthy_reward, env.substeps, env.integrator) == (8, 1.0, 5, "RK4")
    assert LocomotionEnv(ant_v5_design()).settings == LocomotionSettings()  # the one source of the defaults
    assert LocomotionSettings.from_dict({"max_episode_steps": 250}).to_dict() == {
        "max_episode_steps": 250, "healthy_reward": 0.5, "forward_reward_weight": 1.0, "ctrl_cost_weight": 0.0,
        "contact_cost_weight": 0.0, "integrator": "RK4", "reset_noise_scale": 0.1}
    assert LocomotionSettings(include_contact_forces=True).to_dict()["include_contact_forces"] is True


def test_implicitfast_integrator_is_accepted():
    env = LocomotionEnv(ant_v5_design(), num_envs=2, seed=0, integrator="implicitfast")
    assert env.model.opt.integrator == int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    assert not env.rollout(100, zeros_policy(env))["next", "done"].any()
