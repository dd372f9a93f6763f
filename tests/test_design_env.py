import math

import pytest
import torch
from _helpers import scripted, small_space, toy_space
from torchrl.envs import check_env_specs

from robonet.envs.design_env import DesignEnv
from robonet.envs.presets import ant_v5_space
from robonet.gflownet import GFlowNetTrainer, GraphPolicy


def replay_and_check(env, rollout):
    """Replay every trajectory on RobotDesign objects: each action must be legal, and the env's state and
    log_pb at every step must equal what the tree says."""
    B, T = rollout.shape
    done = rollout["next", "done"].squeeze(-1)
    for b in range(B):
        design = env.space.initial_design()
        for t in range(T):
            a = int(rollout["action"][b, t])
            if a == 0:
                assert float(rollout["next", "log_pb"][b, t]) == 0.0
                assert bool(done[b, t])
                break
            assert not bool(done[b, t])
            idx = a - 1
            site, combo = divmod(idx, env.C)
            row, slot = divmod(site, env.S)
            opts = [(combo // int(env.stride[i])) % int(env.radix[i]) for i in range(env.A)]
            design = design.attach_indices(design.paths[row], slot, opts)    # raises if illegal
            expected = env.encode([design])
            got = rollout[b, t]["next"]
            for k in expected.keys() - {"log_pb"}:            # log_pb belongs to the transition, not the state
                assert torch.equal(got[k], expected[k][0]), (k, b, t)
            assert math.isclose(float(got["log_pb"]), -math.log(len(design.removable_leaves())), abs_tol=1e-6)
        else:
            pytest.fail(f"trajectory {b} did not stop within {T} steps")
        assert env.terminal_designs(rollout[b:b + 1])[0] == design


@pytest.mark.parametrize("space", [toy_space(), ant_v5_space(), small_space()], ids=["toy", "ant", "small"])
def test_check_env_specs(space):
    check_env_specs(DesignEnv(space, batch_size=4, seed=0), seed=0)


@pytest.mark.parametrize("space", [toy_space(), ant_v5_space()], ids=["toy", "ant"])
def test_random_rollouts_are_legal_and_match_the_tree(space):
    env = DesignEnv(space, batch_size=48, seed=1)
    replay_and_check(env, env.rollout(env.max_steps, break_when_any_done=False, break_when_all_done=True))
    # An untrained policy stops at any time, so trajectories of every length are checked too.
    torch.manual_seed(0)
    trainer = GFlowNetTrainer(env, GraphPolicy(env, hidden=16, layers=1), batch_size=48, seed=2)
    for kwargs in ({}, {"temperature": 3.0}, {"uniform": True}, {"epsilon": 0.5}):
        td, designs = trainer.sample(**kwargs)
        replay_and_check(env, td)
        assert len(designs) == 48


def test_node_limit_allows_only_stop():
    env = DesignEnv(small_space(), batch_size=1)
    a = env.encode_action(0, 0, (1, 0, 0, 0))
    td = env.rollout(3, scripted([[a, env.encode_action(0, 1, (0, 0, 0, 0))]]), break_when_any_done=False,
                     break_when_all_done=True)
    full = td[0, 1]["next"]
    assert int(full["num_nodes"]) == 3
    assert full["site_mask"].tolist() == [True] + [False] * (env.N * env.S)
    with pytest.raises(ValueError, match="illegal design action"):
        env.step(full.clone().set("action", torch.tensor([a])).unsqueeze(0))


def test_two_orders_reach_the_same_state_and_key():
    env = DesignEnv(toy_space(), batch_size=2)
    x, y, z = (3, 1, 0, 0), (0, 4, 0, 0), (2, 2, 0, 0)
    # Row 0 is the torso, row 1 the neck (0,). Order A: torso slot 1, neck slot 2, then (1,) slot 0.
    a = [env.encode_action(0, 1, x), env.encode_action(1, 2, y), env.encode_action(3, 0, z)]
    # Order B: neck slot 2 first, then torso slot 1, then (1,) slot 0 (now row 3, after (0,) and (0,2)).
    b = [env.encode_action(1, 2, y), env.encode_action(0, 1, x), env.encode_action(3, 0, z)]
    td = env.rollout(5, scripted([a, b]), break_when_any_done=False, break_when_all_done=True)
    s0, s1 = td[0, -1]["next"], td[1, -1]["next"]
    for k in env.observation_spec.keys():
        assert torch.equal(s0[k], s1[k]), k
    d0, d1 = env.terminal_designs(td)
    assert d0 == d1 and d0.key == d1.key
    assert sorted(d0.paths) == [(), (0,), (0, 2), (1,), (1, 0)]


def test_log_pb_counts_removable_leaves():
    env = DesignEnv(toy_space(), batch_size=1)
    o = (0, 0, 0, 0)
    # neck tip, torso slot 1, torso slot 2: leaves (0,0), (1,), (2,) -> 1, 2, 3 removable, the neck is fixed
    acts = [env.encode_action(1, 0, o), env.encode_action(0, 1, o), env.encode_action(0, 2, o)]
    td = env.rollout(5, scripted([acts]), break_when_any_done=False, break_when_all_done=True)
    assert td["next", "log_pb"][0, :, 0].tolist() == pytest.approx([0.0, -math.log(2), -math.log(3), 0.0])
    assert td["next", "num_removable"][0, :, 0].tolist() == [1, 2, 3, 3]


def test_encode_decode_round_trip_and_finished_rows_stay_put():
    env = DesignEnv(toy_space(), batch_size=2)
    acts = [[0], [env.encode_action(1, 1, (4, 4, 0, 0)), env.encode_action(2, 0, (1, 3, 0, 0))]]
    td = env.rollout(5, scripted(acts), break_when_any_done=False, break_when_all_done=True)
    assert td.shape == (2, 3)
    assert td["next", "done"][0, :, 0].tolist() == [True, True, True]
    assert torch.equal(td[0, 1]["next", "node_feat"], td[0, 0]["next", "node_feat"])   # copies of the stop frame
    designs = env.terminal_designs(td)
    assert designs[0] == env.space.initial_design()
    back = env.encode(designs)
    assert env.designs(back) == designs


def test_bad_input():
    with pytest.raises(TypeError, match="space must be a DesignSpace"):
        DesignEnv("toy")
    with pytest.raises(ValueError, match="batch_size must be one positive int"):
        DesignEnv(toy_space(), batch_size=(2, 3))
    env = DesignEnv(toy_space(), batch_size=1)
    with pytest.raises(ValueError, match="unknown length option index 7"):
        env.encode_action(0, 1, (7, 0, 0, 0))
    with pytest.raises(ValueError, match="illegal design action 1 in row 0"):
        env.rollout(2, scripted([[1]]))          # torso slot 0 holds the neck
    with pytest.raises(ValueError, match="another design space"):
        env.encode([small_space().initial_design()])


def test_attach_action_names_a_node_by_its_path():
    """Rows are canonical (sorted paths), so a path, not an insertion order, says where to attach."""
    env = DesignEnv(small_space(), batch_size=1)
    design = env.space.initial_design().attach((), 1, length=0.4)
    assert env.row(design, ()) == 0 and env.row(design, (1,)) == 1
    action = env.attach_action(design, (1,), 0, (0, 0, 0, 0))
    assert action == env.encode_action(1, 0, (0, 0, 0, 0))
    td = env.encode([design])
    td["action"] = torch.tensor([action])
    grown = env.designs(env.step(td)["next"])[0]
    assert grown == design.attach((1,), 0, length=0.2)
    with pytest.raises(ValueError, match=r"no node at path \[0\]"):
        env.attach_action(design, (0,), 0, (0, 0, 0, 0))


def test_an_env_grows_any_number_of_designs_per_call():
    env = DesignEnv(small_space(), batch_size=4, seed=0)
    for n in (1, 4, 37):
        td = env.grow(None, n)
        assert td.shape[0] == n and len(env.terminal_designs(td)) == n
        assert td["next", "done"].any(-2).all()
    assert env.resized(37) is env.resized(37) and env.resized(4) is env
