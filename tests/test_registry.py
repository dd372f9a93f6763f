"""The one registry type behind terrains, reward transforms, budget rules and experiments."""

import pytest

from robonet.core import config
from robonet.core.registry import Registry
from robonet.envs.terrains import TERRAINS, Terrain
from robonet.rewards import BUDGETS, REWARDS


class Round:
    def __init__(self, radius: float = 1.0):
        self.radius = radius


def test_register_get_make_and_names():
    widgets = Registry("widget")
    assert widgets.register("round", Round) is Round

    @widgets.register("square")
    def square(side: float, *, filled: bool = False):
        return ("square", side, filled)

    assert widgets.names() == ["round", "square"] and "round" in widgets and "oval" not in widgets
    assert ["round"] not in widgets                      # anything unhashable from YAML is simply not a name
    assert widgets.get("round") is Round
    assert widgets.make("round", radius=2.0).radius == 2.0
    assert widgets.make("square", side=3, filled=True) == ("square", 3, True)
    assert repr(widgets) == "Registry('widget': round, square)"


def test_mistakes_are_one_line_naming_the_value_and_the_choices():
    widgets = Registry("widget")
    widgets.register("round", Round)
    widgets.register("square", lambda side: side)
    with pytest.raises(ValueError, match=r"^unknown widget 'oval'; available: round, square$"):
        widgets.make("oval")
    with pytest.raises(ValueError, match=r"^unknown widget 3; available: round, square$"):
        widgets.get(3)
    with pytest.raises(ValueError, match=r"^widget 'round' got unknown parameters \['radus'\]; allowed: \['radius'\]$"):
        widgets.make("round", radus=2)
    with pytest.raises(TypeError, match=r"^widget 'square': missing a required argument: 'side'; parameters: \['side'\]$"):
        widgets.make("square")
    with pytest.raises(ValueError, match="non-empty string"):
        widgets.register("", Round)


def test_names_are_taken_once_unless_overwritten():
    widgets = Registry("widget")
    widgets.register("round", Round)
    widgets.register("round", Round)                      # the same object again: harmless
    with pytest.raises(ValueError, match="^widget 'round' is already registered to .*; pass overwrite=True"):
        widgets.register("round", dict)
    widgets.register("round", dict, overwrite=True)
    assert widgets.get("round") is dict


def test_returns_checks_classes_when_registered_and_the_rest_when_built():
    shapes = Registry("shape", returns=Round)
    with pytest.raises(TypeError, match="^shape 'd': dict is not a Round$"):
        shapes.register("d", dict)
    shapes.register("tiny", lambda: Round(0.1))
    shapes.register("bad", lambda: 3)
    assert shapes.make("tiny").radius == 0.1
    with pytest.raises(TypeError, match="^shape factory 'bad' returned int, not a Round$"):
        shapes.make("bad")


def test_copy_is_independent():
    widgets = Registry("widget")
    widgets.register("round", Round)
    scratch = widgets.copy()
    scratch.register("square", dict)
    assert widgets.names() == ["round"] and scratch.names() == ["round", "square"]


def test_every_kind_of_component_uses_it(monkeypatch):
    assert TERRAINS.kind == "terrain" and TERRAINS.returns is Terrain
    assert REWARDS.kind == "reward component" and BUDGETS.kind == "budget rule"
    assert isinstance(config.EXPERIMENTS, Registry) and config.EXPERIMENTS.names() == ["codesign", "toy"]
    monkeypatch.setattr(config, "EXPERIMENTS", config.EXPERIMENTS.copy())
    config.register_experiment("toy-again", "robonet.experiments.toy")
    assert config.experiment_module("toy-again") is config.experiment_module("toy")
    with pytest.raises(ValueError, match=r"^unknown experiment 'nope'; allowed: codesign, toy, toy-again$"):
        config.experiment_module("nope")
    with pytest.raises(ValueError, match=r"^unknown experiment \['toy'\]; allowed: "):
        config.experiment_module(["toy"])
