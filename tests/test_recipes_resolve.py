"""Every shipped recipe, under every profile combination, resolves to the experiment it resolved to
when tests/data/resolved_recipes.json was written: a refactor of the config layer changes no run."""

import json
from pathlib import Path

import pytest

from robonet.core import config as cfg
from robonet.evaluation.ppo import PPOEvaluator
from robonet.gflownet.config import ActiveConfig
from robonet.gflownet.design_ppo import DesignPPOConfig

EXPECTED = json.loads((Path(__file__).parent / "data" / "resolved_recipes.json").read_text())


def _temperature(t):
    """offset and scale were implicit (1, 1) when the snapshot was written; the step counts were ints."""
    if not isinstance(t, dict):
        return float(t)
    return {"offset": 1.0, "scale": 1.0, **t, "schedule": {k: float(v) for k, v in t["schedule"].items()}}


def old_layout(config, profiles=()) -> dict:
    """The resolved config in the layout the snapshot was written in (sections since renamed mapped back)."""
    d = cfg.to_dict(config)
    assert d.pop("imports") == []                       # recipes name no imports (added later, empty by default)
    g = d.pop("generator")
    assert g.pop("design_ppo") == cfg.to_dict(DesignPPOConfig())   # the Transform2Act-style learner came later
    assert g.pop("active") == cfg.to_dict(ActiveConfig())         # and so did the active sampler
    assert (g.pop("loss"), g.pop("subtb_lambda")) == ("tb", 0.9)   # more objectives came later; TB was the one
    later = {k: g.pop(k) for k in ("lr_decay_to", "updates", "replay", "replay_capacity")}   # so did these
    if d["experiment"] == "toy":     # toy's policy and trainer sections are now the shared generator section
        assert g.pop("sampler") == "gflownet"
        d["policy"] = {k: g.pop(k) for k in ("hidden", "layers", "joint_rank")}
        d["trainer"] = g
    else:
        assert g.pop("checkpoint_every") == 1            # co-design always checkpointed every iteration
        # co-design's steps as they were, but the quick profile's 16 steps on each batch and a replay, which came later
        steps = (16, 16) if "quick" in profiles else (1, 0)
        assert (later["lr_decay_to"], later["updates"], later["replay"]) == (1.0, *steps)
        d["generator"] = g
        terrain = d["terrain"]
        d["terrain"] = {"name": terrain.pop("name"), "params": terrain}
        body = {k: d["space"].pop(k) for k in ("kinds", "root_kind", "torso_radius", "initial")}
        assert body == {"kinds": None, "root_kind": "torso", "torso_radius": 0.25, "initial": None}   # added later
        assert d["evaluation"].pop("policy") == "scratch"          # the shared policy came later, off by default
        d["evaluation"].pop("shared")
        assert d["final"].pop("video_frames") == 0                 # the best design's video came later, off by default
        assert d["final"].pop("video_format") == "mp4"             # and its format (H.264) later still
        # Finalists from the whole search came later, and became the default final stage with their second
        # look and quality trainings; the paper's Algorithm 1 (the snapshot's final stage) is a profile now.
        final = {k: d["final"].pop(k) for k in ("candidates", "finalists", "quality_seeds", "efficiency_points")}
        assert final == {"candidates": "search", "finalists": 10, "quality_seeds": 3, "efficiency_points": []}
        with_algorithm1 = cfg.resolve(Path(__file__).parents[1] / "recipes" / f"{d['terrain']['name']}.yaml",
                                      [*profiles, "paper-algorithm1"]).final
        assert (with_algorithm1.candidates, with_algorithm1.finalists, with_algorithm1.top_k,
                with_algorithm1.second_look, with_algorithm1.distinct) == ("batch", 3, 3, "seed", 0)
        assert d["final"].pop("shared_finetune") is True           # and the switch for the shared fine-tune of the finals
        assert (d["final"].pop("rank_by"), d["final"].pop("model")) == ("score", "gp")   # then ranking by a model, off
        assert d["final"].pop("distinct") == 3                     # then finalists kept three links apart
        # Then a K-training as the second look (every finalist trained for K, the best of them measured),
        # which made the top-k that is measured one design; the snapshot's top-k was the three trained for K.
        assert (d["final"].pop("second_look"), d["final"]["top_k"]) == ("full", 1)
        d["final"]["top_k"] = 3
        # and a bound on the whole run's timesteps, which the quick profile sets to the 5M of Table I
        assert d["budget"].pop("total") == (5_000_000 if "quick" in profiles else None)
        evaluator = PPOEvaluator(config.evaluation.ppo)
        d["evaluation"]["ppo"] = evaluator.config.to_dict()
        d["evaluation"]["ppo_tag"] = evaluator.tag
    return d


def _normalised(d: dict) -> dict:
    d = json.loads(json.dumps(d))
    section = d.get("generator") or d.get("trainer")
    section["temperature"] = _temperature(section["temperature"])
    return d


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_recipe_resolves_to_the_recorded_experiment(name):
    recipe, *profiles = name.split("+")
    config = cfg.resolve(Path(__file__).parents[1] / "recipes" / f"{recipe}.yaml", profiles)
    assert _normalised(old_layout(config, profiles)) == _normalised(EXPECTED[name])
