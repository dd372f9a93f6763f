import json
import textwrap

import pytest

from robonet.envs import DesignSpace, RobotDesign, Slot, ant_v5_design


def _link(space, d, parent, slot, i=0):
    n = space.num_options
    return d.attach_indices(parent, slot, tuple(min(i, k - 1) for k in n))


def test_order_independent_equality_and_key():
    space = DesignSpace()
    root = space.initial_design()
    a = _link(space, _link(space, root, (), 0, 1), (0,), 2, 3)
    a = _link(space, a, (), 3, 2)
    b = _link(space, _link(space, root, (), 3, 2), (), 0, 1)
    b = _link(space, b, (0,), 2, 3)
    assert a == b and hash(a) == hash(b) and a.key == b.key
    assert a != _link(space, _link(space, root, (), 0, 1), (0,), 1, 3)


def test_json_round_trip_including_space():
    for d in (ant_v5_design(), _link(DesignSpace(), DesignSpace().initial_design(), (), 1, 4)):
        text = d.to_json()
        back = RobotDesign.from_json(text)
        assert back == d and back.space == d.space
        assert json.loads(text)["nodes"][0]["path"] == []


def test_leaves_and_removable_leaves_exclude_initial_links():
    space = DesignSpace(initial=(((0,), (0, 0, 0, 0)),))
    d = space.initial_design()
    assert d.num_nodes == 2 and d.leaves() == [(0,)] and d.removable_leaves() == []
    d = _link(space, _link(space, d, (0,), 0), (), 1)
    assert sorted(d.removable_leaves()) == [(0, 0), (1,)]
    assert d.remove((1,)).remove((0, 0)) == space.initial_design()


def test_ant_design_shape():
    d = ant_v5_design()
    assert d.num_nodes == 13
    assert sorted(d.removable_leaves()) == [(i, 0, 0) for i in range(4)]
    assert {d.slot(p).joint for p in d.paths if len(p) == 1} == {"fixed"}


@pytest.mark.parametrize(
    "action, message",
    [
        (lambda d: d.attach((), 0, length=0.2, size=0.04, gear=30, cost=1), "occupied; free slots: [1, 2, 3]"),
        (lambda d: d.attach((), 1, length=0.7, size=0.04, gear=30, cost=1), "unknown length option 0.7; allowed"),
        (lambda d: d.attach((), 1, length=0.2, size=0.04, gear=30), "'cost' is required"),
        (lambda d: d.attach((), 9, length=0.2, size=0.04, gear=30, cost=1), "slot 9 does not exist"),
        (lambda d: d.attach((5,), 0, length=0.2, size=0.04, gear=30, cost=1), "no node at path [5]"),
        (lambda d: d.attach_indices((), 1, (0, 0, 7, 0)), "unknown gear option index 7; allowed: 0..4"),
    ],
)
def test_bad_input_names_the_value(action, message):
    d = DesignSpace().initial_design().attach((), 0, length=0.2, size=0.04, gear=30, cost=1)
    with pytest.raises(ValueError, match=None) as err:
        action(d)
    assert message in str(err.value)


def test_node_limit():
    space = DesignSpace(max_nodes=2)
    d = _link(space, space.initial_design(), (), 0)
    with pytest.raises(ValueError, match="max_nodes=2"):
        _link(space, d, (), 1)


def test_space_validation():
    with pytest.raises(ValueError, match="child_kind"):
        DesignSpace(kinds={"torso": (Slot(child_kind="wing"),)})
    with pytest.raises(ValueError, match="unknown design space keys"):
        DesignSpace.from_dict({"max_nodez": 3})
    assert DesignSpace.from_dict(DesignSpace().to_dict()) == DesignSpace()


def test_design_json_is_unchanged():
    """The design JSON is part of the archive's cache key: its text must not drift."""
    import hashlib

    import numpy as np

    from robonet.envs import random_design

    sha = lambda d: hashlib.sha1(d.to_json().encode()).hexdigest()  # noqa: E731
    assert sha(ant_v5_design()) == "6d8415e21a85c60579ceb4bf331b5fc194e68654"
    assert sha(random_design(DesignSpace(), 5, np.random.default_rng(0))) == "38357747273617f86585d4e37a1065c2442e0c5b"


@pytest.mark.parametrize("attribute, value, message", [
    ("length", -0.3, "length option -0.3 is not allowed; length options must lie in (0, 5] (m)"),
    ("length", 0.0, "length option 0.0 is not allowed"),
    ("length", 50.0, "length option 50.0 is not allowed"),
    ("size", 0, "size option 0 is not allowed; size options must lie in (0, 1] (m)"),
    ("gear", -150.0, "gear option -150.0 is not allowed; gear options must lie in (0, 1e+06]"),
    ("gear", float("inf"), "gear option must be a finite number, got inf"),
    ("cost", -1.0, "cost option -1.0 is not allowed; cost options must lie in [0, 1e+06] (budget code)"),
    ("cost", "cheap", "cost option must be a finite number, got 'cheap'"),
    ("length", True, "length option must be a finite number, got True"),
])
def test_option_values_out_of_bounds_are_rejected(attribute, value, message):
    options = {a: (v,) for a, v in (("length", 0.3), ("size", 0.05), ("gear", 30.0), ("cost", 1.0))}
    with pytest.raises(ValueError) as err:
        DesignSpace(options={**options, attribute: (value,)})
    assert str(err.value) == message or str(err.value).startswith(message)
    assert DesignSpace(options={**options, "cost": (0.0,)}).values("cost") == (0.0,)  # a free link is fine


def _ant_json(**change):
    """Ant-v5's design JSON as a dict, with ``change`` applied by a callable on it."""
    d = json.loads(ant_v5_design().to_json())
    for edit in change.values():
        edit(d)
    return d


def _set(*keys, value):
    def edit(d):
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return edit


@pytest.mark.parametrize("text, message", [
    ("{", "design JSON is not valid JSON: "),
    ("[1, 2]", "a design must be an object with 'space' and 'nodes', got list"),
    (json.dumps({"space": DesignSpace().to_dict()}), "design JSON has no 'nodes' list"),
    (json.dumps({"space": DesignSpace().to_dict(), "nodes": None}), "design 'nodes' must be a list, got None"),
    (json.dumps({"nodes": []}), "design JSON has no 'space' and none was given"),
    (json.dumps(_ant_json(e=_set("space", value=3))), "a design space must be a mapping of max_nodes,"),
    (json.dumps(_ant_json(e=_set("nodes", 1, value=7))), "design node 1 must be an object with 'path'"),
    (json.dumps(_ant_json(e=_set("nodes", 1, "path", value=["a"]))),
     "design node 1's path must be a list of indices (ints >= 0), got ['a']"),
    (json.dumps(_ant_json(e=_set("nodes", 1, "path", value=None))),
     "design node 1's path must be a list of indices (ints >= 0), got None"),
    (json.dumps(_ant_json(e=_set("nodes", 1, "lenght", value=0.2))), "design node [0] has unknown keys ['lenght']"),
    (json.dumps(_ant_json(e=_set("nodes", 2, "path", value=[0]))), "design node [0] is listed twice"),
    (json.dumps(_ant_json(e=_set("nodes", 1, "length", value="long"))),
     "design node [0]: unknown length option 'long'; allowed: "),
    (json.dumps(_ant_json(e=_set("nodes", 1, "kind", value="wing"))),
     "design node [0] has kind 'wing', but its slot holds a 'aux'"),
    (json.dumps(_ant_json(e=_set("nodes", 3, "path", value=[7, 0]))), "design node [7, 0]: no node at path [7]"),
    (json.dumps(_ant_json(e=_set("space", "options", "length", value=[-0.28, 0.56]))),
     "length option -0.28 is not allowed"),
    (json.dumps(_ant_json(e=_set("space", "options", "gear", value=150))), "the gear options must be a list, got 150"),
    (json.dumps(_ant_json(e=_set("space", "max_nodes", value="13"))), "max_nodes must be an int >= 1, got '13'"),
    (json.dumps(_ant_json(e=_set("space", "kinds", "aux", 0, "yawn", value=1))),
     "slot 0 of kind 'aux' has unknown fields ['yawn']; allowed: yaw, pitch,"),
    (json.dumps(_ant_json(e=_set("space", "kinds", "aux", 0, "axis", value=[0, 0]))),
     "slot axis must be 3 numbers, got [0, 0]"),
    (json.dumps(_ant_json(e=_set("space", "kinds", "torso", value=None))), "the slots of kind 'torso' must be a list"),
    (json.dumps(_ant_json(e=_set("space", "torso_radius", value=-0.25))), "torso_radius -0.25 is not allowed"),
])
def test_malformed_design_json_is_one_clear_line(text, message):
    with pytest.raises(ValueError) as err:
        RobotDesign.from_json(text)
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


def test_a_custom_body_plan_lists_its_designs():
    """The DesignSpace docstring's example, run as written: three kinds, attributes with one value left out."""
    example = DesignSpace.__doc__.split("::", 1)[1].split("\n\n    Args:")[0]
    scope = {}
    exec(textwrap.dedent(example), scope)
    space = scope["space"]
    assert scope["designs"] == space.enumerate()
    assert space.values("size") == (0.08,) and space.values("cost") == (3.0,)
    designs = space.enumerate()
    assert len(designs) == len({d.key for d in designs}) == 441
    # by hand: 4 option pairs per link; a hip holds nothing, a thigh (4) or a thigh and its shin (16):
    # 21 legs per hip, and two full legs are 5 nodes, within max_nodes
    assert len(designs) == 21 * 21
    assert {d.num_nodes for d in designs} == {1, 2, 3, 4, 5}
    with pytest.raises(ValueError, match="unknown design space options"):
        DesignSpace(options={"colour": [1.0]})
