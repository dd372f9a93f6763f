import pytest
import yaml

from robonet import cli
from robonet.core import config as cfg
from robonet.experiments.toy import Config

RECIPE = "recipes/toy.yaml"


def write(tmp_path, text, name="r.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_toy_recipe_resolves_with_profiles_then_overrides():
    c = cfg.resolve(RECIPE)
    assert isinstance(c, Config) and c.generator.iterations == 1000 and c.reward.beta == 300.0
    assert cfg.resolve(RECIPE, ["quick"]).generator.iterations == 50
    c = cfg.resolve(RECIPE, ["quick"], ["generator.iterations=7", "generator.lr=1e-3", "seed=3"])
    assert (c.generator.iterations, c.generator.lr, c.seed, c.generator.checkpoint_every) == (7, 1e-3, 3, 25)


def test_profiles_merge_in_order(tmp_path):
    path = write(tmp_path, """
experiment: toy
generator: {iterations: 10, lr: 0.01}
profiles:
  a: {generator: {iterations: 20, batch_size: 4}}
  b: {generator: {iterations: 30}}
""")
    c = cfg.resolve(path, ["a", "b"])
    assert (c.generator.iterations, c.generator.batch_size, c.generator.lr) == (30, 4, 0.01)
    assert cfg.resolve(path, ["b", "a"]).generator.iterations == 20
    with pytest.raises(ValueError, match="unknown profile 'c'; available: a, b"):
        cfg.resolve(path, ["c"])


@pytest.mark.parametrize("text, overrides, error, message", [
    ("experiment: toy\ngenerator: {foo: 1}", [], ValueError,
     "unknown key 'foo' in section 'generator'; allowed: sampler, batch_size, iterations, lr,"),
    ("experiment: toy\ntrainer: {lr: 1}", [], ValueError,
     r"unknown key 'trainer' in the recipe \('trainer' is now 'generator'\); allowed: experiment,"),
    ("experiment: toy", ["generator.iterations=0"], ValueError, "generator.iterations must be >= 1, got 0"),
    ("experiment: toy", ["seed=-1"], ValueError, "seed must be >= 0, got -1"),
    ("experiment: toy", ["generator.epsilon=1.5"], ValueError, "generator.epsilon must be <= 1, got 1.5"),
    ("experiment: toy", ["generator.lr=nan"], TypeError, "generator.lr must be float, got 'nan'"),
    ("experiment: toy", ["generator.temperature={schedule: {decay: 0.1}}"], ValueError,
     "section 'generator.temperature.schedule' lacks beta_init"),
    ("experiment: codesign", ["terrain.name=nope"], ValueError, "unknown terrain 'nope'; available:"),
    ("experiment: codesign\nterrain: {name: flat}", ["terrain.angle=3"], ValueError,
     "terrain 'flat' got unknown parameters"),
    ("experiment: codesign", ["terrain.angle=3"], ValueError, "terrain needs a 'name' \\(a string\\), got None"),
    ("experiment: codesign", ["final.top_k=0"], ValueError, "final.top_k must be >= 1, got 0"),
    ("experiment: codesign", ["budget.cap=0"], ValueError, "budget.cap must be >= 1, got 0"),
    ("experiment: toy\nbar: 1", [], ValueError, "unknown key 'bar' in the recipe; allowed: experiment, imports, seed,"),
    ("experiment: toy", ["generator.lr=abc"], TypeError, "generator.lr must be float, got 'abc'"),
    ("experiment: toy", ["generator.iterations=2.5"], TypeError, "generator.iterations must be int, got 2.5"),
    ("experiment: toy", ["generator.progress=1"], TypeError, r"generator.progress must be bool \(true/false\), got 1"),
    ("experiment: toy", ["space.lengths=[0.2, x]"], TypeError, r"space.lengths\[1\] must be float, got 'x'"),
    ("experiment: toy", ["generator.temperature=hot"], TypeError,
     "generator.temperature must be float or a mapping, got 'hot'"),
    ("experiment: toy", ["trainer"], ValueError, "override 'trainer' must look like section.key=value"),
    ("experiment: toy\nseed: 1", ["seed.x=2"], ValueError, "seed is a value, not a section"),
    ("experiment: nope", [], ValueError, "unknown experiment 'nope'; allowed: codesign, toy"),
    ("seed: 1", [], ValueError, "the recipe has no 'experiment' entry"),
    ("experiment: toy\ngenerator: [1, 2]", [], TypeError, "generator must be a mapping, got"),
    ("[1, 2]", [], ValueError, "must be a mapping of sections, got list"),
    ("experiment: toy\n  bad: [", [], ValueError, "is not valid YAML"),
])
def test_bad_recipes_give_one_line_errors(tmp_path, text, overrides, error, message):
    with pytest.raises(error, match=message) as info:
        cfg.resolve(write(tmp_path, text), overrides=overrides)
    assert "\n" not in str(info.value)


def test_floats_accept_ints_and_yaml_1_1_exponents(tmp_path):
    c = cfg.resolve(write(tmp_path, "experiment: toy\ngenerator: {lr: 1e-3, lr_log_z: 2, grad_clip: null}"))
    assert (c.generator.lr, c.generator.lr_log_z, c.generator.grad_clip) == (1e-3, 2.0, None)
    assert isinstance(c.generator.lr_log_z, float)


def test_missing_recipe():
    with pytest.raises(FileNotFoundError, match="recipe 'nowhere.yaml' does not exist"):
        cfg.resolve("nowhere.yaml")


def test_saved_config_round_trips(tmp_path):
    c = cfg.resolve(RECIPE, ["quick"], ["generator.temperature=1.5"])
    path = cfg.save_config(c, tmp_path / "config.yaml")
    assert cfg.from_dict(Config, yaml.safe_load(path.read_text())) == c


def test_cli_reports_bad_input_in_one_line_with_status_2(tmp_path, capsys):
    assert cli.main(["run", RECIPE, "--out", str(tmp_path), "--set", "generator.lr=abc"]) == 2
    err = capsys.readouterr().err
    assert err == "robonet: error: generator.lr must be float, got 'abc'\n"
    assert cli.main(["run", "missing.yaml"]) == 2
    assert "recipe 'missing.yaml' does not exist" in capsys.readouterr().err
    assert cli.main(["run", RECIPE, "--out", str(tmp_path), "--resume"]) == 2
    assert "--resume needs a checkpoint" in capsys.readouterr().err


def test_named_component_lists_merge_by_name():
    base = {"rewards": [{"name": "rate", "mode": "projected", "window": 0.5}, {"name": "cost", "weight": 2.0},
                        {"name": "log_reward", "kind": "exp", "scale": 0.02}], "lengths": [0.1, 0.2]}
    out = cfg.deep_merge(base, {"rewards": [{"name": "log_reward"}, {"name": "rate", "mode": "final"},
                                            {"name": "new", "x": 1}], "lengths": [0.3]})
    # members and order from the update, missing fields from the same-named base entry
    assert out["rewards"] == [{"name": "log_reward", "kind": "exp", "scale": 0.02},
                              {"name": "rate", "mode": "final", "window": 0.5}, {"name": "new", "x": 1}]
    assert out["lengths"] == [0.3]                                   # plain lists still replace
    assert base["rewards"][0]["mode"] == "projected"                 # the base is not mutated


def test_the_vanilla_profile_keeps_the_quick_log_reward_scale():
    quick = cfg.resolve("recipes/flat.yaml", ["quick"]).rewards
    vanilla = cfg.resolve("recipes/flat.yaml", ["quick", "vanilla-gflownet"])
    assert [r["name"] for r in vanilla.rewards] == ["rate", "log_reward"] and vanilla.budget.rule == "fixed"
    assert vanilla.rewards[0]["mode"] == "final" and vanilla.rewards[1] == quick[2]   # exp, scale 0.02
    assert cfg.resolve("recipes/incline.yaml", ["vanilla-gflownet"]).rewards[1]["scale"] == 0.01  # paper scale


@pytest.mark.parametrize("recipe", ["recipes/flat.yaml", "recipes/incline.yaml"])
def test_the_transform2act_profile_ends_with_everyones_final_stage(recipe):
    quick = cfg.resolve(recipe, ["quick"])
    t2a = cfg.resolve(recipe, ["quick", "transform2act"])
    assert t2a.generator.sampler == "transform2act" and t2a.evaluation.policy == "shared"
    assert (t2a.evaluation.shared.epochs, t2a.evaluation.ppo.epochs) == (5, 10)   # the final stage's PPO: 10 epochs
    assert t2a.budget.rule == "fixed" and [r["mode"] for r in t2a.rewards if r["name"] == "rate"] == ["final"]
    # everyone's final stage (finalists from scratch for the quick K, the best measured), with no fine-tune
    # of the shared weights beside it
    assert (t2a.final.budget, t2a.final.finalists, t2a.final.second_look, t2a.final.top_k, t2a.final.shared_finetune) \
        == (quick.final.budget, quick.final.finalists, "full", 1, False)
    assert cfg.resolve(recipe, ["quick", "shared-policy"]).final.shared_finetune


def test_overrides_address_named_components_by_name():
    c = cfg.resolve("recipes/flat.yaml", ["quick"], ["rewards.rate.mode=final", "rewards.log_reward.scale=0.5"])
    assert c.rewards[0]["mode"] == "final" and c.rewards[2]["scale"] == 0.5 and c.rewards[1]["weight"] == 20.0
    for bad in ["rewards.nope.scale=1", "rewards.rate=final"]:
        with pytest.raises(ValueError, match="rewards is a list of components; name one of rate, cost_penalty, "
                                             "log_reward and a field, or set the whole list") as info:
            cfg.resolve("recipes/flat.yaml", ["quick"], [bad])
        assert "\n" not in str(info.value)
