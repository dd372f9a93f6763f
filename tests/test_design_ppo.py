"""The Transform2Act-style design stage: PPO on the design policy, rewarded by the designs' scores."""

import copy
import csv
import statistics

import pytest
import torch
from _helpers import small_space
from test_codesign import _check_artefacts, _config

from robonet.envs.design_env import DesignEnv
from robonet.experiments.recipe import run
from robonet.gflownet.design_ppo import DesignPPOConfig, DesignPPOTrainer
from robonet.gflownet.policy import GraphPolicy


def make_trainer(seed=0, **kwargs):
    torch.manual_seed(seed)
    env = DesignEnv(small_space(), batch_size=16, seed=seed)
    kwargs = {"batch_size": 16, "lr": 3e-3, **kwargs}
    return DesignPPOTrainer(env, GraphPolicy(env, hidden=16, layers=2), seed=seed, **kwargs)


def test_ppo_on_the_scores_moves_the_designs_towards_what_scores_well():
    trainer = make_trainer()
    nodes = []
    for _ in range(25):
        trajectories, designs = trainer.sample()
        n = [d.num_nodes for d in designs]
        nodes.append(statistics.fmean(n))
        metrics = trainer.train_step(trajectories, [float(-k) for k in n])   # fewer links score higher
    assert statistics.fmean(nodes[:3]) > 2.0 and statistics.fmean(nodes[-3:]) < 1.3, nodes
    assert set(metrics) >= {"loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction",
                            "kl_approx", "grad_norm"}


def test_the_state_dict_resumes_the_same_samples_and_steps():
    a = make_trainer()
    traj, designs = a.sample()
    a.train_step(traj, [float(d.num_nodes) for d in designs])
    state = copy.deepcopy(a.state_dict())       # as a checkpoint holds it
    ta, da = a.sample()
    ma = a.train_step(ta, [float(d.num_nodes) for d in da])
    b = make_trainer(seed=1)
    b.load_state_dict(state)
    tb, db = b.sample()
    mb = b.train_step(tb, [float(d.num_nodes) for d in db])
    assert torch.equal(ta["action"], tb["action"]) and ma == pytest.approx(mb)


def test_bad_scores_and_checkpoints_are_one_clear_line():
    trainer = make_trainer()
    traj, _ = trainer.sample()
    with pytest.raises(ValueError, match="score has 3 values for 16 trajectories"):
        trainer.train_step(traj, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"score must be finite, got \[nan\]"):
        trainer.train_step(traj, [float("nan")] + [0.0] * 15)
    with pytest.raises(ValueError, match="not trained by PPO"):
        trainer.load_state_dict({"policy": trainer.policy.state_dict()})
    with pytest.raises(ValueError, match="batch_size must be >= 1, got 0"):
        make_trainer(batch_size=0)


def test_a_tiny_transform2act_run_learns_from_the_shared_policys_returns(tmp_path):
    out = tmp_path / "run"
    summary = run(_config(generator={"sampler": "transform2act", "temperature": 1.0, "epsilon": 0.0,
                                     "design_ppo": DesignPPOConfig(epochs=2).__dict__},
                          evaluation={"policy": "shared", "shared": {"hidden": 8}}, budget={"rule": "fixed"},
                          rewards=[{"name": "rate", "mode": "final"}, {"name": "log_reward"}],
                          final={"shared_finetune": False}), out)   # as the transform2act profile
    _check_artefacts(out, 2, loss=("loss_objective", "loss_critic"))
    with (out / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["entropy"]) > 0 for r in rows) and [int(r["shared_version"]) for r in rows] == [1, 2]
    assert summary["sampler"] == "transform2act" and summary["best"]
    # the others' final stage: the top-k from scratch for K, and no fine-tune of the shared weights beside it
    assert summary["best_finetuned"] == [] and not list((out / "shared").glob("*-768-*.pt"))
    assert summary["final_training_timesteps"] == sum(b["budget"] for b in summary["best"])
