"""The full replay, the active sampler and its loop: the replay's top-10 % half, trajectories from P_B,
exact checkpoints, one-line errors, and a small search where the active sampler beats random search."""

import copy
import math

import pytest
import torch

from robonet.envs.design import DesignSpace
from robonet.envs.design_env import DesignEnv
from robonet.gflownet import GFlowNetTrainer, GraphPolicy
from robonet.gflownet.active import ActiveGFlowNet, ScoreFunctionRun
from robonet.gflownet.exactness import SPACES, additive


def trainer(space, seed=0, **kwargs):
    torch.manual_seed(seed)
    env = DesignEnv(space, batch_size=8, seed=seed)
    kwargs = {"updates": 1, "replay": 8, "replay_kind": "full", "lr": 3e-3, **kwargs}
    return GFlowNetTrainer(env, GraphPolicy(env, hidden=16, layers=2), batch_size=8, seed=seed, **kwargs)


def uniform_designs(space, n, seed=0):
    env = DesignEnv(space, batch_size=n, seed=seed)
    return env.terminal_designs(env.grow(None))


def test_full_replay_draws_half_from_the_top_tenth():
    space = DesignSpace(max_nodes=5)
    t = trainer(space, replay=16)
    designs = list({d.key: d for d in uniform_designs(space, 45)}.values())[:40]
    t.replay.add_designs(designs, torch.arange(40.0))            # log R 0..39: the top 10 % are 36..39
    t.replay.add_designs(designs[:1], [10.0])                    # seen again: its mean, (0 + 10) / 2
    assert len(t.replay) == 40 and t.replay.log_reward(designs[0].key) == 5.0
    top = {d.key for d in designs[36:]}
    for _ in range(5):
        drawn = t.replay.draw(t.generator)
        assert sum(k in top for k in drawn) == 8 and len(drawn) == 16


def test_full_replay_trajectories_come_from_the_backward_policy():
    space = SPACES["tree"]()
    t = trainer(space)
    designs = [d for d in uniform_designs(space, 30) if d.num_nodes >= 4][:6]
    td = t.replay.trajectories(designs, torch.Generator().manual_seed(0))
    assert [d.key for d in t.env(len(designs)).terminal_designs(td)] == [d.key for d in designs]
    # log P_B of each transition is -log(removable leaves after it); along a path they never exceed 0
    assert (td.get(("next", "log_pb")) <= 0).all()
    branchy = max(designs, key=lambda d: len(d.removable_leaves()))
    assert len(branchy.removable_leaves()) >= 2
    orders = {tuple(t.replay.backward_actions(branchy, g)) for g in
              (torch.Generator().manual_seed(s) for s in range(20))}
    assert len(orders) > 1                                       # construction orders differ between draws
    t.replay.add_designs(designs, torch.arange(6.0))
    batch = t.replay.sample(t.generator)
    assert math.isfinite(float(t.loss(batch)["loss_tb"].detach()))


def test_trainer_with_full_replay_resumes_exactly():
    space = DesignSpace(max_nodes=4)
    a = trainer(space)
    for _ in range(2):
        a.train_step(*_scored(a))
    state = copy.deepcopy(a.state_dict())          # what a checkpoint file holds, not live tensors
    after = [a.train_step(*_scored(a))["loss_tb"] for _ in range(2)]
    b = trainer(space, seed=5)
    b.load_state_dict(state)
    assert [b.train_step(*_scored(b))["loss_tb"] for _ in range(2)] == after
    assert len(b.replay) == len(a.replay)


def _scored(t):
    trajectories, designs = t.sample()
    return trajectories, torch.tensor([additive(d) for d in designs])


def test_bad_settings_are_one_line():
    space = DesignSpace(max_nodes=3)
    t = trainer(space)
    for kwargs, text in [({"steps": 0}, "steps (N, generator steps per round) must be an int >= 1, got 0"),
                         ({"oversample": 0}, "oversample must be an int >= 1"),
                         ({"kappa": -0.5}, "kappa must be a number >= 0, got -0.5"),
                         ({"acquisition": "pi"}, "unknown acquisition 'pi'; allowed: ucb, ei")]:
        with pytest.raises(ValueError, match=text.replace("(", r"\(").replace(")", r"\)")) as err:
            ActiveGFlowNet(t, **kwargs)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="replay_kind='full'"):
        ActiveGFlowNet(trainer(space, replay_kind="best"))
    with pytest.raises(ValueError, match="unknown replay_kind 'all'; allowed: best, full"):
        trainer(space, replay_kind="all")


def _active(space, seed, **kwargs):
    return ActiveGFlowNet(trainer(space, seed), steps=kwargs.pop("steps", 3), **kwargs)


def test_active_round_returns_new_distinct_designs_and_resumes_exactly():
    space = SPACES["pair"]()
    a = _active(space, 0)
    for _ in range(2):
        _, designs = a.sample()
        a.learn(designs, [additive(d) for d in designs], [additive(d) for d in designs])
    _, fresh = a.sample()
    assert len({d.key for d in fresh}) == len(fresh) == 8
    assert not {d.key for d in fresh} & set(a.evaluated)
    state = copy.deepcopy(a.state_dict())          # what a checkpoint file holds, not live tensors
    nxt = a.learn(fresh, [additive(d) for d in fresh], [additive(d) for d in fresh])
    after = [d.key for d in a.sample()[1]]
    b = _active(space, 3)
    b.load_state_dict(state)
    assert b.learn(fresh, [additive(d) for d in fresh], [additive(d) for d in fresh])["loss_tb"] == nxt["loss_tb"]
    assert [d.key for d in b.sample()[1]] == after


def test_local_edits_join_the_candidates_with_trajectories_that_build_them():
    """local × B one-edit neighbours of the model's best designs compete with the draws; a chosen
    one comes with a P_B trajectory that ends in it, and a checkpoint resumes the edits exactly."""
    space = SPACES["pair"]()
    a = _active(space, 0, oversample=1, local=10)
    for _ in range(2):
        _, designs = a.sample()
        a.learn(designs, [additive(d) for d in designs], [additive(d) for d in designs])
    made = []
    edits = a._edits
    a._edits = lambda n: made.extend(edits(n)) or made[-n:]   # the edits this draw makes
    state = copy.deepcopy(a.state_dict())
    trajectories, chosen = a.sample()
    assert {d.key for d in chosen} & {d.key for d in made}     # 80 edits against 8 draws: some are chosen
    assert [d.key for d in a.trainer.env(len(chosen)).terminal_designs(trajectories)] == [d.key for d in chosen]
    assert len({d.key for d in chosen}) == len(chosen) and not {d.key for d in chosen} & set(a.evaluated)
    b = _active(space, 3, oversample=1, local=10)
    b.load_state_dict(state)
    assert [d.key for d in b.sample()[1]] == [d.key for d in chosen]
    with pytest.raises(ValueError, match="local must be an int >= 0"):
        _active(space, 0, local=-1)


def test_climb_edits_the_best_edits_again_within_climb_links_of_the_evaluated():
    """climb rounds of edits: each round edits the best by acquisition so far, so candidates lie up to
    ``climb`` links from the evaluated designs, and later rounds reach where one edit does not."""
    space = DesignSpace(max_nodes=5)
    a = _active(space, 0, oversample=1, local=10, climb=3)
    for _ in range(2):
        _, designs = a.sample()
        a.learn(designs, [additive(d) for d in designs], [additive(d) for d in designs])
    edits = a._edits(80)
    assert len(edits) == 3 * 80
    evaluated = [d for d, _ in a.evaluated.values()]
    nearest = [min(e.links_differing(d) for d in evaluated) for e in edits]
    assert max(nearest) <= 3 and max(nearest[80:]) >= 2 and max(nearest[:80]) <= 1
    # the climb goes up: the third round's edits are better by acquisition, on average, than the first's
    assert a.acquire(edits[160:]).mean() > a.acquire(edits[:80]).mean()
    with pytest.raises(ValueError, match="climb must be an int >= 1"):
        _active(space, 0, climb=0)


def test_active_beats_random_search_on_a_small_problem():
    """tripod × additive (1,549 designs), 4 rounds of 8 noisy calls: the active sampler's best true score
    beats random search's, summed over two seeds (deterministic under the seeds)."""
    space = SPACES["tripod"]()

    def search(seed, active):
        g = torch.Generator().manual_seed(seed)

        def noisy(designs):
            return torch.tensor([additive(d) for d in designs]) + 0.3 * torch.randn(len(designs), generator=g)

        learner = _active(space, seed, steps=4) if active else trainer(space, seed)
        run = ScoreFunctionRun(learner, noisy, uniform=not active, iterations=4, checkpoint_every=0)
        run.run()
        return max(additive(d) for d, _ in run.history)

    active = sum(search(s, True) for s in range(2))
    rand = sum(search(s, False) for s in range(2))
    assert active > rand + 0.5, (active, rand)
