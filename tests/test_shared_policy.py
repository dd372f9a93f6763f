"""The shared-policy evaluator: fine-tunes on real MuJoCo, versions, exact merges, one-line errors."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _helpers import SMALL_PPO

from robonet.envs import DesignSpace, random_design
from robonet.evaluation import DesignArchive, PPOEvaluator
from robonet.evaluation.graph_ppo import GraphRun
from robonet.evaluation.ppo import PPOConfig
from robonet.evaluation.shared_policy import SharedPolicy, SharedPolicyConfig, SharedPolicyEvaluator, merge_normalizer

PPO = PPOConfig.from_dict(SMALL_PPO)
SPACE = DesignSpace(max_nodes=4)


def designs(n=2, nodes=3):
    return [random_design(SPACE, nodes, np.random.default_rng(i)) for i in range(n)]


def test_a_fine_tune_scores_the_design_and_returns_its_weights(tmp_path):
    policy = SharedPolicy(SharedPolicyConfig(), PPO, SPACE, weights_dir=tmp_path)
    evaluator = policy.evaluator()
    d = designs(1)[0]
    r = evaluator(d, "flat", 256, seed=3)
    assert r.ok and r.timesteps_spent == 256 and math.isfinite(r.final_return) and r.evaluator == evaluator.tag
    assert r.policy_state["version"] == 0
    changed = [k for k, v in r.policy_state["model"].items() if not torch.equal(v, evaluator.weights[k])]
    assert changed, "fine-tuning changed no weight"
    assert Path(evaluator.finetuned_path(r)).parent == tmp_path and Path(evaluator.finetuned_path(r)).is_file()
    again = evaluator(d, "flat", 256, seed=3)                        # deterministic under a seed
    assert again.returns == r.returns


def test_a_merge_makes_a_new_version_whose_scores_are_never_served_from_the_old_cache(tmp_path):
    policy = SharedPolicy(SharedPolicyConfig(), PPO, SPACE, weights_dir=tmp_path / "w")
    old = policy.evaluator()
    results = [old(d, "flat", 256, seed=i) for i, d in enumerate(designs(2))]
    assert policy.merge(results) == 2 and policy.version == 1
    new = policy.evaluator()
    assert new.tag != old.tag and "-v1-" in new.tag
    with DesignArchive(tmp_path / "a.sqlite") as archive:
        archive.add(results[0])
        assert archive.lookup(results[0].design_json, "flat", 256, old.tag) is not None
        assert archive.lookup(results[0].design_json, "flat", 256, new.tag) is None
    # rate 1: the new weights are the mean of the fine-tuned ones
    k = next(k for k in new.weights if k.endswith("weight") and "normalizer" not in k)
    mean = torch.stack([r.policy_state["model"][k] for r in results]).mean(0)
    assert torch.allclose(new.weights[k], mean)
    assert policy.merge(results) == 0                              # an old version's fine-tunes are not merged twice


def test_a_resumed_merge_reads_the_fine_tunes_from_disk(tmp_path):
    config = SharedPolicyConfig(merge_rate=0.5)
    first = SharedPolicy(config, PPO, SPACE, weights_dir=tmp_path)
    results = [first.evaluator()(d, "flat", 256, seed=i) for i, d in enumerate(designs(2))]
    served = [dataclasses.replace(r, policy_state=None) for r in results]   # as the archive serves them
    second = SharedPolicy(config, PPO, SPACE, weights_dir=tmp_path)
    first.merge(results)
    second.merge(served)
    for k, v in first.weights.items():
        assert torch.equal(v, second.weights[k]), k


def test_a_fine_tune_missing_from_disk_is_one_line_and_the_rest_merge(tmp_path, capsys):
    policy = SharedPolicy(SharedPolicyConfig(), PPO, SPACE, weights_dir=tmp_path)
    results = [policy.evaluator()(d, "flat", 256, seed=i) for i, d in enumerate(designs(2))]
    Path(policy.evaluator().finetuned_path(results[0])).unlink()
    torso = policy.evaluator()(SPACE.initial_design(), "flat", 256)    # no actuators: trains nothing, saves nothing
    assert policy.merge([dataclasses.replace(r, policy_state=None) for r in [*results, torso]]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("robonet: warning: 1 fine-tune(s) of shared version 0 are missing from")
    assert err.endswith("merging the 1 found") and policy.version == 1


def test_normaliser_merge_equals_the_statistics_of_all_the_data():
    g = torch.Generator().manual_seed(0)
    prior, parts = torch.randn(50, 3, generator=g, dtype=torch.float64), \
        [torch.randn(n, 3, generator=g, dtype=torch.float64) * 2 + 1 for n in (30, 70)]

    def stats(x):
        return x.mean(0), x.var(0, unbiased=False), torch.tensor(float(len(x)), dtype=torch.float64)

    posts = [stats(torch.cat([prior, p])) for p in parts]
    mean, var, count = merge_normalizer(stats(prior), posts)
    want = stats(torch.cat([prior, *parts]))
    assert torch.allclose(mean, want[0]) and torch.allclose(var, want[1]) and float(count) == 150.0


def test_trunk_transfer_starts_every_fine_tune_from_the_shared_trunk_under_fresh_heads():
    shared = {k: v + 0.5 for k, v in SharedPolicyConfig().make_model(SPACE, PPO).state_dict().items()}
    evaluator = SharedPolicyEvaluator(SharedPolicyConfig(transfer="trunk"), PPO, SPACE, shared)
    torch.manual_seed(7)
    model = evaluator.model().state_dict()
    heads = [k for k in model if k.startswith(("actor.mean.", "actor.log_std", "critic.value."))]
    assert len(heads) == 9 and all(not torch.equal(model[k], shared[k]) for k in heads)
    assert all(torch.equal(model[k], shared[k]) for k in model if k not in heads)   # trunk and normaliser
    assert model["actor.log_std"] == PPO.init_log_std                                # as a fresh policy starts
    torch.manual_seed(7)
    again = evaluator.model().state_dict()
    assert all(torch.equal(v, again[k]) for k, v in model.items())                   # drawn from the seed
    d = designs(1)[0]
    r = evaluator(d, "flat", 256, seed=3)
    assert r.ok and r.returns == evaluator(d, "flat", 256, seed=3).returns


def test_a_minibatch_expands_the_designs_layout_and_the_loss_is_the_gathered_frames_to_the_bit():
    run = GraphRun(PPO, SharedPolicyEvaluator(SharedPolicyConfig(), PPO, SPACE).model(), designs(1)[0], "flat", 256,
                   seed=0)
    run._build()
    batch, *_ = run._collect(run.env.reset(), 8, torch.zeros(PPO.num_envs, dtype=torch.float64))
    run._advantages(batch)
    gathered, frames = batch.reshape(-1), run._frames(batch)
    assert "next" not in frames.keys() and "node_parent" not in frames.keys()
    idx = torch.randperm(gathered.shape[0], generator=torch.Generator().manual_seed(0))[:12]
    with torch.no_grad():
        want, got = run.loss(gathered[idx]), run.loss(run._minibatch(frames, idx))
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        assert torch.equal(want[key], got[key]), key


def test_fine_tune_epochs_are_the_ppo_sections_unless_set_and_a_setting_is_part_of_the_tag(monkeypatch):
    default = SharedPolicyEvaluator(SharedPolicyConfig(), PPO, SPACE)
    assert default.tag == "shared-2b5873d1-v0-8134d246a2"     # the tag runs made before the setting existed have
    five = SharedPolicyEvaluator(SharedPolicyConfig(epochs=5), PPO, SPACE)
    assert five.tag != default.tag and five.tag == SharedPolicyEvaluator(SharedPolicyConfig(epochs=5), PPO, SPACE).tag
    same = SharedPolicyEvaluator(SharedPolicyConfig(epochs=PPO.epochs), PPO, SPACE)
    assert same.tag == default.tag                               # the same training, the same cache key
    seen = []
    monkeypatch.setattr(GraphRun, "_optimise", lambda self, flat, params: seen.append(self.cfg.epochs))
    for evaluator in (default, five):
        assert evaluator(designs(1)[0], "flat", 128, seed=0).ok
    assert seen == [PPO.epochs, 5]


def test_bad_inputs_are_one_clear_line(tmp_path):
    config = SharedPolicyConfig()
    other = SharedPolicyConfig(hidden=8).make_model(SPACE, PPO).state_dict()
    for transfer in ("all", "trunk"):
        with pytest.raises(ValueError, match="the shared weights do not fit this design space's network") as info:
            SharedPolicyEvaluator(dataclasses.replace(config, transfer=transfer), PPO, SPACE, other).model()
        assert "\n" not in str(info.value)
    trunk_only = {k: v for k, v in other.items() if "trunk" in k}   # no normaliser: refused, not half loaded
    with pytest.raises(ValueError, match="do not fit this design space's network: keys normalizer.node.mean"):
        SharedPolicyEvaluator(SharedPolicyConfig(hidden=8, transfer="trunk"), PPO, SPACE, trunk_only).model()
    big = random_design(DesignSpace(max_nodes=8), 6, np.random.default_rng(0))
    with pytest.raises(ValueError, match="budget must be a positive number of timesteps, got 0"):
        SharedPolicyEvaluator(config, PPO, SPACE)(designs(1)[0], "flat", 0)
    with pytest.raises(ValueError, match="design has 6 nodes; the shared network takes at most 4"):
        SharedPolicyEvaluator(config, PPO, SPACE)(big, "flat", 256)
    policy = SharedPolicy(config, PPO, SPACE)
    with pytest.raises(ValueError, match="trained with other settings"):
        policy.load_state_dict(SharedPolicy(SharedPolicyConfig(rounds=2), PPO, SPACE).state_dict())
    torso = SPACE.initial_design()                                 # no actuators: scored standing still
    r = SharedPolicyEvaluator(config, PPO, SPACE)(torso, "flat", 256)
    assert r.ok and r.policy_state is None


@pytest.mark.slow
def test_a_policy_shared_by_a_few_designs_transfers_to_one_it_never_trained_on():
    """Trained on two four-legged designs, then fine-tuned on a third for 4k steps, it beats 4k from scratch."""
    space = DesignSpace(max_nodes=5)

    def star(options):                       # a link with these options on each of the torso's four hips
        d = space.initial_design()
        for hip in range(4):
            d = d.attach_indices((), hip, options)
        return d

    ppo = PPOConfig.from_dict({"num_envs": 16, "steps_per_env": 64, "init_log_std": -1.6,
                               "env": {"max_episode_steps": 250}})   # the quick recipes' settings
    policy = SharedPolicy(SharedPolicyConfig(), ppo, space)
    for k in range(4):
        policy.merge([policy.evaluator()(d, "flat", 8192, seed=k) for d in (star([1, 2, 2, 2]), star([3, 1, 3, 2]))])
    new = star([2, 3, 3, 2])                 # other lengths, sizes and gears
    tuned = policy.evaluator()(new, "flat", 4096, seed=7)
    scratch = PPOEvaluator(ppo)(new, "flat", 4096, seed=7)
    assert tuned.ok and scratch.ok
    assert tuned.final_distance > scratch.final_distance + 0.3 and tuned.final_return > scratch.final_return + 5.0, \
        (tuned.final_distance, scratch.final_distance, tuned.final_return, scratch.final_return)
