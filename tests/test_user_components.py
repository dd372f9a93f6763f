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


# -- 5. errors of the user's own code keep their place ------------------------------------------------
RUBBLE = '''
import numpy as np
from robonet.envs.terrains import Flat, register_terrain


@register_terrain("test_rubble")
class Rubble(Flat):
    def __init__(self, max_height: float = 0.05):
        super().__init__()
        self.max_height = max_height
        self.heights = np.random.default_rng(0).uniform(0.0, max_height, 4)   # high - low < 0 when negative


@register_terrain("test_boom")
class Boom(Flat):
    def add_to(self, arena):
        raise {error}("the mesh file is missing")

    def height(self, x, y):
        raise {error}("the mesh file is missing")
'''


def test_an_error_in_a_terrains_constructor_names_the_terrain_and_the_parameter(tmp_path):
    from robonet.core import plugins

    (tmp_path / "rubble_terrains.py").write_text(RUBBLE.format(error="RuntimeError"))
    plugins.load([str(tmp_path / "rubble_terrains.py")])
    with pytest.raises(ValueError) as err:
        config.from_dict(Config, {"terrain": {"name": "test_rubble", "max_height": -0.1}})
    assert str(err.value) == "terrain 'test_rubble', parameter max_height=-0.1: ValueError: high - low < 0"
    with pytest.raises(ValueError, match="terrain 'test_boom', parameter friction=1.0: add_to: RuntimeError: the mesh file is missing"):
        config.from_dict(Config, {"terrain": {"name": "test_boom"}})


@pytest.mark.parametrize("error", ["RuntimeError", "ZeroDivisionError"])
def test_an_error_raised_by_user_code_is_one_line_with_its_place_unless_debug(error, tmp_path, monkeypatch, capsys):
    from robonet.envs import ant_v5_design

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ROBONET_DEBUG", raising=False)
    (tmp_path / f"boom_{error}.py").write_text(RUBBLE.format(error=error).replace("test_", f"test_{error}_"))
    (tmp_path / "design.json").write_text(ant_v5_design().to_json())
    argv = ["render", "design.json", "-o", "x.png", "--backend", "matplotlib", "--terrain", f"test_{error}_boom",
            "--import", f"boom_{error}.py"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"robonet: error: {error} in boom_{error}.py:"), err
    assert "the mesh file is missing (--debug prints the traceback)" in err and err.count("\n") == 1
    for debug in ([*argv, "--debug"], ["--debug", *argv]):   # a flag of every command, before or after it
        with pytest.raises(ZeroDivisionError if error == "ZeroDivisionError" else RuntimeError):
            main(debug)


def test_debug_shows_the_traceback_of_a_bad_input_too(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ROBONET_DEBUG", raising=False)
    assert main(["render", "missing.json", "-o", "x.png"]) == 2
    with pytest.raises(FileNotFoundError):
        main(["render", "missing.json", "-o", "x.png", "--debug"])
    assert main(["render", "missing.json", "-o", "x.png"]) == 2   # --debug ended with its command


# -- 6. an unknown name says where one's own come from -------------------------------------------------
def test_an_unknown_terrain_says_that_ones_own_needs_an_import():
    with pytest.raises(ValueError) as err:
        config.from_dict(Config, {"terrain": {"name": "rubble"}})
    assert str(err.value).startswith("unknown terrain 'rubble'; available: flat, incline, stairs")
    assert "--import FILE on the command line, or imports: [FILE] in the recipe" in str(err.value)


# -- 7. a full budget a shrunken recipe left behind ----------------------------------------------------
def test_a_full_budget_far_beyond_k_or_the_cap_is_warned_about():
    from robonet.experiments.recipe import full_budget_warnings

    raw = config.apply_profiles(config.read_recipe("recipes/flat.yaml"), ["quick"])
    assert full_budget_warnings(config.from_dict(Config, raw)) == []          # 100k = K
    smoke = config.deep_merge(raw, {"final": {"budget": 4000}})
    [line] = full_budget_warnings(config.from_dict(Config, smoke))
    assert line.startswith("rewards rate.full_budget 100000 is 25x the final budget K = 4000")
    no_final = config.deep_merge(raw, {"final": {"budget": 0}, "budget": {"cap": 2000}})
    [line] = full_budget_warnings(config.from_dict(Config, no_final))
    assert line.startswith("rewards rate.full_budget 100000 is 50x the candidates' cap budget.cap = 2000")


# -- 8. small things -----------------------------------------------------------------------------------
def test_a_yaml_error_names_the_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "broken.yaml").write_text("seed: [1\nfoo: 2\n")
    assert main(["run", "broken.yaml"]) == 2
    err = capsys.readouterr().err
    assert 'in "broken.yaml", line 1' in err and "<unicode string>" not in err


def test_an_error_after_a_progress_bar_starts_a_line_of_its_own(capsys):
    from tqdm.auto import tqdm

    from robonet.cli.commands import _error_line
    from robonet.rundir.progress import tracking_stderr

    with tracking_stderr():
        bar = tqdm(total=4, desc="gflownet")
        bar.update(1)
        bar.refresh()          # a bar in flight: its line ends in the bar, not in a newline
        _error_line("boom")
        bar.disable = True     # left as the error found it; closing it must not write again
    err = capsys.readouterr().err
    assert "\nrobonet: error: boom\n" in err and not err.startswith("robonet")
