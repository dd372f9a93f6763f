"""PPOEvaluator on real MuJoCo: it learns, it is reproducible, and bad designs fail instead of crashing."""

import dataclasses
import json
import logging
import math
import pickle

import pytest
import torch

from robonet.envs.design import DesignSpace
from robonet.envs.presets import ant_v5_design, ant_v5_space
from robonet.evaluation import EvaluationResult, baseline_figures, evaluation_deadline, load_policy, policy_from_state
from robonet.evaluation.networks import GaussianPolicy, RunningNorm
from robonet.evaluation.ppo import PPOConfig, PPOEvaluator, _Run, adam

ANT = ant_v5_design()
SMALL = PPOConfig(num_envs=8, steps_per_env=32, epochs=2, minibatch_size=128)


def test_same_seed_same_curve_and_the_caller_rng_is_untouched():
    ev = PPOEvaluator(SMALL)
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = ev(ANT, "flat", 1024, seed=5)
    after = torch.rand(1)
    b = ev(ANT, "flat", 1024, seed=5)
    c = ev(ANT, "flat", 1024, seed=6)
    assert a.ok and a.timesteps_spent == 1024 and a.evaluator == ev.tag
    assert torch.equal(before, after)  # training ran on a forked RNG
    assert (a.timesteps, a.returns, a.distances, a.episodes) == (b.timesteps, b.returns, b.distances, b.episodes)
    assert a.returns != c.returns


def test_the_runs_adam_steps_as_the_loop_over_tensors_does_to_the_bit():
    torch.manual_seed(0)
    shapes = [(32, 17), (32,), (8, 32), (8,), ()]
    start = [torch.randn(s) for s in shapes]
    grads = [[torch.randn(s) for s in shapes] for _ in range(5)]
    weights = []
    loop = lambda ps: torch.optim.Adam(ps, lr=3e-4, eps=1e-5, foreach=False)  # noqa: E731
    for make, foreach in ((lambda ps: adam(ps, 3e-4), True), (loop, False)):   # the runs' against torch's CPU default
        params = [p.clone().requires_grad_() for p in start]
        opt = make(params)
        for g in grads:
            for p, gp in zip(params, g):
                p.grad = gp.clone()
            torch.nn.utils.clip_grad_norm_(params, 0.5, foreach=foreach)
            opt.step()
        weights.append(torch.cat([p.detach().reshape(-1) for p in params]))
    assert torch.equal(*weights)


def test_fast_path_log_probs_match_the_loss_actor():
    """The collection loop's log-probs must be what ClipPPOLoss recomputes, or the first PPO ratio is not 1."""
    run = _Run(SMALL, ANT, "flat", 1024, seed=0)
    run._build()
    ep_ret = torch.zeros(SMALL.num_envs, dtype=torch.float64)
    batch, *_ = run._collect(run.env.reset(), 16, ep_ret)
    flat = batch.reshape(-1)
    recomputed = run.loss.actor_network(flat.exclude("action_log_prob").clone())
    dist = run.loss.actor_network.get_dist(flat)
    assert flat["action_log_prob"].shape == (SMALL.num_envs * 16,)
    torch.testing.assert_close(dist.log_prob(flat["action"]), flat["action_log_prob"])
    assert recomputed["loc"].shape == flat["action"].shape
    out = run.loss(flat)  # one loss call: ratios are 1 before any update
    assert float(out["mean_ratio"]) == pytest.approx(1.0, abs=1e-5)
    run.close()


def test_budget_is_spent_exactly_and_the_curve_is_sane():
    r = PPOEvaluator(SMALL)(ANT, "flat", 1000, seed=0)  # not a multiple of the 256-frame batch
    assert r.ok and r.timesteps_spent == 1000 and 0 < r.timesteps[-1] <= 1000.0
    assert r.timesteps == sorted(r.timesteps) and all(e >= 1 for e in r.episodes)
    assert math.isfinite(r.final_return) and r.budget == 1000 and r.terrain == "flat"


def test_lone_torso_is_scored_without_training():
    lone = ant_v5_space().initial_design()
    r = PPOEvaluator(SMALL, keep_policy=True)(lone, "flat", 50_000, seed=0)
    assert r.ok and len(r.returns) == 1 and r.episodes == [SMALL.num_envs]
    assert r.timesteps_spent <= SMALL.num_envs * SMALL.env.max_episode_steps and r.policy_state is None


def test_keep_policy_returns_loadable_weights_outside_the_json():
    r = PPOEvaluator(SMALL, keep_policy=True)(ANT, "flat", 512, seed=0)
    state = r.policy_state
    assert set(state) == {"policy", "critic", "obs_norm", "obs_dim", "action_dim", "config"}
    policy = GaussianPolicy(state["obs_dim"], state["action_dim"], SMALL.hidden, SMALL.init_log_std)
    policy.load_state_dict(state["policy"])
    norm = RunningNorm(state["obs_dim"])
    norm.load_state_dict(state["obs_norm"])
    loc, scale = policy(norm(torch.zeros(1, state["obs_dim"])))
    assert loc.shape == (1, 8) and float(norm.count) > 512
    assert "policy_state" not in r.to_dict() and pickle.loads(pickle.dumps(r)).policy_state is not None


def test_policy_dir_saves_the_weights_in_the_worker(tmp_path):
    r = PPOEvaluator(SMALL, policy_dir=str(tmp_path / "policies"))(ANT, "flat", 512, seed=2)
    assert r.ok and r.policy_state is None  # files only: nothing heavy travels back
    (path,) = (tmp_path / "policies").iterdir()
    assert path.name.endswith("-flat-512-s2.pt")
    state = load_policy(path)
    assert state["design_json"] == ANT.to_json() and policy_from_state(state)(torch.zeros(1, state["obs_dim"])).shape == (1, 8)
    assert (state["terrain"], state["seed"], state["timesteps"]) == ("flat", 2, 512) and "path" not in state


def test_time_limit_fails_with_the_partial_curve():
    with evaluation_deadline(0.05):
        r = PPOEvaluator(SMALL)(ANT, "flat", 100_000, seed=0)
    assert r.status == "failed" and "EvaluationTimeout" in r.error
    assert 0 < r.timesteps_spent < 100_000


def test_exploding_physics_is_a_failed_result(caplog):
    # The largest gear a design space allows (OPTION_LIMITS) on 1 cm links: the physics cannot take it.
    space = DesignSpace(options={"length": (0.5,), "size": (0.01,), "gear": (1e6,), "cost": (1.0,)})
    wild = space.initial_design()
    for slot in range(4):
        wild = wild.attach((), slot)
    with caplog.at_level(logging.ERROR):  # MuJoCo's instability warnings are expected here
        r = PPOEvaluator(SMALL)(wild, "flat", 1024, seed=0)
    assert r.status == "failed" and "blew up" in r.error and r.timesteps_spent > 0
    assert isinstance(r, EvaluationResult) and r.check_finite().status == "failed"


def test_baselines_stand_still_or_fall():
    short = {"max_episode_steps": 300}  # random actions fall within ~140 steps; standing lasts to the limit
    zero = baseline_figures(ANT, policy="zero", episodes=4, num_envs=4, env=short)
    random = baseline_figures(ANT, policy="random", episodes=16, num_envs=8, env=short)
    assert zero["length"] == 300 and abs(zero["distance"]) < 0.5 and zero["return"] == pytest.approx(150, rel=0.01)
    assert random["length"] < zero["length"] and random["return"] < zero["return"]
    with pytest.raises(ValueError, match="baseline policy 'greedy'"):
        baseline_figures(ANT, policy="greedy")


def test_config_and_evaluator_validate_input():
    with pytest.raises(ValueError, match="PPOConfig.num_envs must be >= 1, got 0"):
        PPOConfig(num_envs=0)
    with pytest.raises(ValueError, match="PPOConfig.gamma must be <= 1"):
        PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match=r"unknown PPOConfig fields \['lr_decay'\]"):
        PPOEvaluator({"lr_decay": 0.9})
    with pytest.raises(TypeError, match="config must be"):
        PPOEvaluator(3)
    with pytest.raises(ValueError, match="torch_threads must be"):
        PPOEvaluator(SMALL, torch_threads=0)
    with pytest.raises(ValueError, match="budget must be a positive number of timesteps, got 0"):
        PPOEvaluator(SMALL)(ANT, "flat", 0)
    with pytest.raises(TypeError, match="design must be a RobotDesign"):
        PPOEvaluator(SMALL)(42, "flat", 10)


def test_tag_names_the_config_and_the_evaluator_pickles():
    a, b = PPOEvaluator(SMALL), PPOEvaluator(dataclasses.asdict(SMALL))
    assert a.tag == b.tag and a.tag.startswith("ppo-")
    assert PPOEvaluator(SMALL, lr=3e-4).tag != a.tag
    assert PPOEvaluator(SMALL, env={"healthy_reward": 1.0}).tag != a.tag  # reward terms are part of the key
    assert pickle.loads(pickle.dumps(a)).tag == a.tag
    assert PPOConfig.from_dict(a.config.to_dict()) == a.config


@pytest.mark.slow
def test_ppo_learns_on_the_ant():
    """30k timesteps lift the return well above random actions (the 100k distance figure is in docs)."""
    floor_return = baseline_figures(ANT, episodes=32)["return"]
    r = PPOEvaluator()(ANT, "flat", 30_000, seed=0)
    assert r.ok, r.error
    first = r.returns[0]
    assert r.final_return > 2.0 * floor_return and r.final_return > 1.5 * first, (floor_return, first, r.returns)


def test_train_design_writes_curve_plot_and_loadable_policy(tmp_path, capsys):
    import argparse

    from robonet.cli.train_design import add_cli, run_cli

    parser = argparse.ArgumentParser()
    add_cli(parser.add_subparsers(dest="command"))
    config = tmp_path / "ppo.json"
    config.write_text('{"num_envs": 8, "steps_per_env": 32, "epochs": 2, "minibatch_size": 128}')
    args = parser.parse_args(["train-design", "--design", "ant-v5", "--steps", "1024", "--out", str(tmp_path / "run"),
                              "--config", str(config), "--seed", "1"])
    assert run_cli(args) == 0
    out = tmp_path / "run"
    assert {p.name for p in out.iterdir()} == {"design.json", "curve.csv", "curve.png", "policy.pt", "result.json",
                                               "train_config.json"}
    recorded = json.loads((out / "train_config.json").read_text())   # what play and render read back
    assert recorded["terrain"] == {"name": "flat", "params": {}} and recorded["steps"] == 1024 and recorded["seed"] == 1
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0] == "timesteps,return,forward_distance,episodes" and len(rows) >= 2
    assert (out / "curve.png").read_bytes()[:4] == b"\x89PNG"
    state = load_policy(out / "policy.pt")
    policy = policy_from_state(state)
    action = policy(torch.zeros(3, state["obs_dim"]))
    assert action.shape == (3, 8) and float(action.abs().max()) <= 1.0
    assert "final return" in capsys.readouterr().out
    # The design file round-trips through the CLI as well.
    args = parser.parse_args(["train-design", str(out / "design.json"), "--steps", "256", "--out", str(tmp_path / "b"),
                              "--config", str(config), "--quiet"])
    assert run_cli(args) == 0 and (tmp_path / "b" / "policy.pt").exists()
    with pytest.raises(SystemExit, match="exactly one of"):
        run_cli(parser.parse_args(["train-design", "--steps", "10"]))


# -- PPOConfig as a typed recipe section ------------------------------------------------------
# The archive's cache key of these settings before PPOConfig was typed: a change here makes every
# existing archive a cache miss.
DEFAULT_TAG, QUICK_TAG = "ppo-3caf417e77e6", "ppo-4d5d4455e04d"


def test_tags_of_the_default_and_the_quick_settings_are_pinned():
    from robonet.core import config as cfg

    assert PPOEvaluator().tag == PPOEvaluator({}).tag == DEFAULT_TAG
    quick = PPOEvaluator(num_envs=16, steps_per_env=64, init_log_std=-1.6, env={"max_episode_steps": 250})
    assert quick.tag == QUICK_TAG
    for recipe in ("recipes/flat.yaml", "recipes/incline.yaml"):
        assert PPOEvaluator(cfg.resolve(recipe).evaluation.ppo).tag == DEFAULT_TAG
        assert PPOEvaluator(cfg.resolve(recipe, ["quick"]).evaluation.ppo).tag == QUICK_TAG
    # An env option left at its default is not written, so it does not change the key.
    assert PPOEvaluator(env={"frame_skip": 5, "num_threads": 1}).tag == DEFAULT_TAG
    assert PPOEvaluator(env={"frame_skip": 4}).tag != DEFAULT_TAG


def test_a_partial_env_section_merges_over_the_defaults_and_round_trips(tmp_path):
    from robonet.core import config as cfg
    from robonet.envs import LocomotionSettings

    c = cfg.resolve("recipes/flat.yaml", ["quick"], ["evaluation.ppo.lr=3e-4", "evaluation.ppo.hidden=[32, 32]"])
    ppo = c.evaluation.ppo
    assert isinstance(ppo, PPOConfig) and isinstance(ppo.env, LocomotionSettings)
    assert ppo.env == LocomotionSettings(max_episode_steps=250) and ppo.env.healthy_reward == 0.5
    assert (ppo.num_envs, ppo.lr, ppo.hidden, ppo.epochs) == (16, 3e-4, (32, 32), 10)
    saved = cfg.save_config(c, tmp_path / "config.yaml")  # what `robonet resume` reads back
    assert cfg.resolve(saved).evaluation.ppo == ppo
    assert pickle.loads(pickle.dumps(ppo)) == ppo


@pytest.mark.parametrize("override, error, message", [
    ("evaluation.ppo.lr=abc", TypeError, "evaluation.ppo.lr must be float, got 'abc'"),
    ("evaluation.ppo.num_envs=2.5", TypeError, "evaluation.ppo.num_envs must be int, got 2.5"),
    ("evaluation.ppo.normalize_obs=1", TypeError, "evaluation.ppo.normalize_obs must be bool"),
    ("evaluation.ppo.hidden=[64, x]", TypeError, r"evaluation.ppo.hidden\[1\] must be int, got 'x'"),
    ("evaluation.ppo.lr_decay=0.9", ValueError, "unknown key 'lr_decay' in section 'evaluation.ppo'; allowed: "),
    ("evaluation.ppo.env.max_episode_steps=abc", TypeError,
     "evaluation.ppo.env.max_episode_steps must be int, got 'abc'"),
    ("evaluation.ppo.env.healthy_reward=[1]", TypeError, r"evaluation.ppo.env.healthy_reward must be float, got \[1\]"),
    ("evaluation.ppo.env.frameskip=4", ValueError, "unknown key 'frameskip' in section 'evaluation.ppo.env'"),
    ("evaluation.ppo.env.integrator=verlet", ValueError, "unknown integrator 'verlet'; allowed: "),
    ("evaluation.ppo.env.max_episode_steps=0", ValueError, "max_episode_steps=0 is not allowed"),
    ("evaluation.ppo.gamma=1.5", ValueError, r"evaluation.ppo.gamma must be <= 1, got 1.5"),
])
def test_bad_ppo_settings_in_a_recipe_are_one_line_errors(override, error, message):
    from robonet.core import config as cfg

    with pytest.raises(error, match=message) as info:
        cfg.resolve("recipes/flat.yaml", ["quick"], [override])
    assert "\n" not in str(info.value)


def test_ppo_config_checks_values_given_in_python():
    for kwargs, message in [({"lr": "abc"}, "PPOConfig.lr must be a finite number, got 'abc'"),
                            ({"hidden": (64, 0)}, "PPOConfig.hidden must be a list of positive ints"),
                            ({"normalize_obs": "yes"}, "PPOConfig.normalize_obs must be true or false"),
                            ({"env": {"healthy": 1.0}}, "unknown LocomotionEnv settings ['healthy']"),
                            ({"env": 3}, "PPOConfig.env must be a LocomotionSettings or a mapping")]:
        with pytest.raises(ValueError) as info:
            PPOConfig(**kwargs)
        assert message in str(info.value)


def test_policy_files_are_written_atomically_and_only_policy_files_load(tmp_path):
    from robonet.evaluation import save_policy

    r = PPOEvaluator(SMALL, keep_policy=True)(ANT, "flat", 256, seed=0)
    path = save_policy(tmp_path / "deep" / "p.pt", r.policy_state, r)
    assert [p.name for p in path.parent.iterdir()] == ["p.pt"]  # no temporary file left behind
    assert load_policy(path)["timesteps"] == 256
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="is not a robonet policy file"):
        load_policy(tmp_path / "other.pt")
