"""Every shipped recipe, under every profile combination, resolves to the experiment it resolved to
when tests/data/resolved_recipes.json was written: a refactor of the config layer changes no run."""

import json
from pathlib import Path

import pytest

from robonet import config as cfg
from robonet.evaluation.ppo import PPOEvaluator

EXPECTED = json.loads((Path(__file__).parent / "data" / "resolved_recipes.json").read_text())


def experiment_of(config) -> dict:
    """The resolved config in the layout the snapshot was written in."""
    d = cfg.to_dict(config)
    if d.get("experiment") == "codesign":
        evaluator = PPOEvaluator(config.evaluation.ppo)
        d["evaluation"]["ppo"] = evaluator.config.to_dict()
        d["evaluation"]["ppo_tag"] = evaluator.tag
    return json.loads(json.dumps(d))


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_recipe_resolves_to_the_recorded_experiment(name):
    recipe, *profiles = name.split("+")
    config = cfg.resolve(Path(__file__).parents[1] / "recipes" / f"{recipe}.yaml", profiles)
    assert experiment_of(config) == EXPECTED[name]
