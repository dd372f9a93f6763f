import json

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
