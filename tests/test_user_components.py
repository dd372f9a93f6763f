"""A user's own components that cannot work are refused before any training, in one line that names them.

Each test writes the mistake a user made with only the docs (a reward chain in the wrong order, a
component that writes a bad score, a body plan that falls at once, a floor that does not collide)
and checks the line that names it, with the real components.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch
from tensordict.utils import NestedKey

from robonet.cli import main
from robonet.core import config
from robonet.experiments.recipe import Config
from robonet.experiments.scoring import trial_batch, trial_designs
from robonet.rewards import RewardTransform, compose_rewards, input_key, output_key, register_reward
from robonet.rewards.pipeline import check_chain, dry_run
from tests._helpers import small_space

RATE = {"name": "rate", "mode": "final"}
LOG = {"name": "log_reward"}
COST = {"name": "cost_penalty", "weight": 1.0}


# -- 1. the chain's order, when the recipe is read ---------------------------------------------------
@pytest.mark.parametrize("chain, says", [
    ([RATE, LOG, COST], "rewards[2] (cost_penalty) writes 'score' after rewards[1] (log_reward) has turned it into"),
    ([LOG, RATE], "rewards[0] (log_reward) reads ['score'], which neither the batch nor an entry before it writes"),
    ([RATE, COST], "the last entry of rewards, rewards[1] (cost_penalty), must write 'log_reward'"),
    ([], "rewards is empty"),
])
def test_a_chain_in_the_wrong_order_is_refused_when_the_recipe_is_read(chain, says):
    with pytest.raises(ValueError) as err:
        config.from_dict(Config, {"rewards": chain})
    assert str(err.value).startswith(says), err.value


def test_a_chain_in_the_right_order_passes_with_an_exponent_after_log_reward():
    check_chain([RATE, COST, LOG, {"name": "reward_exponent"}])
    with pytest.raises(ValueError, match="no entry of rewards writes 'score'"):   # moved keys are followed
        check_chain([{"name": "rate", "mode": "final", "out_keys": ["raw"]}, {"name": "log_reward", "in_keys": ["raw"]}])


# -- 2. the dry run, when the run is built -----------------------------------------------------------
@register_reward("test_wide_score")
class WideScore(RewardTransform):
    """Writes a [B, 3] score: a per-design value that is not one number."""

    @dataclass
    class _AcceptedKeys:
        score: NestedKey = input_key("score")
        wide: NestedKey = output_key("score")

    def _call(self, td):
        td.set(self.tensor_keys.wide, self._per_row(td, self.tensor_keys.score)[:, None].expand(-1, 3).clone())
        return td


@register_reward("test_distance_bonus_nan")
class NaNDistanceBonus(RewardTransform):
    """score + distance, forgetting that a failed evaluation's distance is NaN (the docs' bonus without nan_to_num)."""

    @dataclass
    class _AcceptedKeys:
        score: NestedKey = input_key("score")
        distance: NestedKey = input_key("final_distance")
        bonus: NestedKey = output_key("score")

    def _call(self, td):
        keys = self.tensor_keys
        self._write(td, keys.bonus, self._per_row(td, keys.score) + self._per_row(td, keys.distance), torch.float64)
        return td


@register_reward("test_forgets_to_write")
class ForgetsToWrite(RewardTransform):
    @dataclass
    class _AcceptedKeys:
        score: NestedKey = input_key("score")
        bonus: NestedKey = output_key("bonus")

    def _call(self, td):
        return td


def _dry(chain):
    space = small_space()
    designs = trial_designs(space)
    return dry_run(compose_rewards(chain), [c["name"] for c in chain], trial_batch(designs, [1000] * len(designs)))


@pytest.mark.parametrize("component, says", [
    ("test_wide_score", "rewards[1] (test_wide_score) wrote 'score' of shape [3, 3]; allowed: [3] or [3, 1]"),
    ("test_distance_bonus_nan", "rewards[1] (test_distance_bonus_nan) wrote a non-finite 'score' for trial rows [2]"),
    ("test_forgets_to_write", "rewards[1] (test_forgets_to_write) declares out_keys ['bonus'] but did not write"),
])
def test_the_dry_run_names_the_component_that_wrote_the_bad_value(component, says):
    with pytest.raises(ValueError) as err:
        _dry([RATE, {"name": component}, LOG])
    assert str(err.value).startswith(says), err.value
    assert "LogReward" not in str(err.value)


def test_the_dry_run_of_a_good_chain_gives_every_row_a_number_and_leaves_the_chain_as_it_was():
    td = _dry([RATE, {**COST, "reference": 1000.0}, LOG])
    assert td["log_reward"].shape == (3,) and torch.isfinite(td["log_reward"]).all()
    assert not td["ok"][-1] and math.isnan(float(td["final_distance"][-1]))   # the failed trial row
    assert td["num_nodes"].tolist() == sorted(td["num_nodes"].tolist()) and len(set(td["num_nodes"].tolist())) > 1


def test_the_dry_run_stops_robonet_run_before_anything_is_on_disk(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "r.yaml").write_text(
        "experiment: codesign\nevaluation: {backend: serial}\n"
        "rewards: [{name: rate, mode: final}, {name: test_distance_bonus_nan}, {name: log_reward}]\n")
    assert main(["run", "r.yaml", "--out", "runs/x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("robonet: error: rewards[1] (test_distance_bonus_nan) wrote a non-finite 'score'")
    assert err.count("\n") == 1 and not (tmp_path / "runs").exists()


# -- 3. a body plan whose torso is down at once -------------------------------------------------------
def test_a_torso_too_large_for_its_legs_is_refused_naming_torso_radius_and_the_steps():
    from robonet.envs import DesignSpace, Slot, check_body_plan

    hips = [Slot(yaw=a, pitch=20.0, offset=0.25, axis=(0, 0, 1), range=(-30, 30)) for a in range(0, 360, 60)]
    plan = {"kinds": {"torso": hips, "link": [Slot(pitch=30.0, axis=(0, 1, 0), range=(-30, 30))]},
            "options": {"length": (0.2, 0.3, 0.4), "size": (0.06,)}}
    assert check_body_plan(DesignSpace(max_nodes=4, torso_radius=0.25, **plan)) > 2   # the docs' smoke hexapod stands
    with pytest.raises(ValueError) as err:
        check_body_plan(DesignSpace(max_nodes=4, torso_radius=0.5, **plan))
    assert str(err.value).startswith("space.torso_radius 0.5: the design with the widest stance this space allows "
                                     "(3 links, length 0.4) ends its episode after 1 step with zero actions"), err.value


def test_robonet_run_refuses_the_body_plan_before_training(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "r.yaml").write_text("experiment: codesign\nevaluation: {backend: serial}\n"
                                     "space: {max_nodes: 3, torso_radius: 0.9}\n")
    assert main(["run", "r.yaml", "--out", "runs/x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("robonet: error: space.torso_radius 0.9: ") and "after 1 step" in err, err
    assert not (tmp_path / "runs").exists()


# -- 4. a floor that does not collide ----------------------------------------------------------------
def _leaky_floor(registry):
    from robonet.envs.terrains import Flat, register_terrain

    @register_terrain("leaky")
    class Leaky(Flat):
        """A floor without conaffinity=1: the mistake, as a user makes it."""

        def add_to(self, arena):
            arena.worldbody.add("geom", name="floor", type="plane", size=[40, 40, 40])


def test_check_terrain_refuses_a_floor_that_does_not_collide_and_a_height_that_lies(registry):
    from robonet.envs import check_terrain
    from robonet.envs.terrains import Flat, register_terrain

    for shipped in ("flat", "incline", "stairs", {"name": "incline", "angle": -10.0}):
        check_terrain(shipped)
    _leaky_floor(registry)
    with pytest.raises(ValueError, match=r"terrain 'leaky': geom 'floor' under \(-4.00, -4.00\) does not collide "
                                         r"with the robot \(conaffinity=0, contype=1\)"):
        check_terrain("leaky")

    @register_terrain("liar")
    class Liar(Flat):
        def height(self, x, y):
            return super().height(x, y) + 0.1

    with pytest.raises(ValueError, match=r"terrain 'liar': height\(-4.00, -4.00\) = 0.100 m but its geoms' surface"):
        check_terrain("liar")


def test_a_recipe_with_a_leaky_floor_is_refused_when_read(registry):
    _leaky_floor(registry)
    with pytest.raises(ValueError, match="terrain 'leaky': geom 'floor' .* does not collide"):
        config.from_dict(Config, {"terrain": {"name": "leaky"}})


def test_falling_through_the_floor_fails_the_step_with_the_reason(registry):
    from robonet.envs import LocomotionEnv, ant_v5_design
    from robonet.envs.locomotion import FellThroughFloor

    _leaky_floor(registry)
    env = LocomotionEnv(ant_v5_design(), "leaky", num_envs=2, seed=0)
    td = env.reset()
    with pytest.raises(FellThroughFloor, match=r"the torso is 1\.\d m below the height\(\) of terrain 'leaky'"):
        for _ in range(100):   # free fall: about 12 steps to a metre
            td = env.step(td.set("action", torch.zeros(env.action_spec.shape)))["next"]
    flat = LocomotionEnv(ant_v5_design(), "flat", num_envs=2, seed=0)
    assert flat.rollout(30, lambda td: td.set("action", torch.zeros(flat.action_spec.shape))).shape[-1] == 30
