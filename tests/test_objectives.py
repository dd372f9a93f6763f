"""Sub-Trajectory and Detailed Balance against a reference written as plain loops, and how a recipe picks a loss."""

import math

import pytest
import torch
from _helpers import check_log_reward_key_moves, small_space, worked_rollout

from robonet.envs.design_env import DesignEnv
from robonet.gflownet import DetailedBalanceLoss, GFlowNetTrainer, GraphPolicy, SubTrajectoryBalanceLoss
from robonet.gflownet.config import GeneratorConfig
from robonet.gflownet.loss import make_loss
from robonet.gflownet.policy import make_actor


def worked_batch(flow=0.7, log_z=0.25):
    """Three trajectories of the small space under a zeroed (uniform) network whose state flow is ``flow``."""
    env = DesignEnv(small_space(), batch_size=3)
    policy = GraphPolicy(env, hidden=8, layers=1)
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()
        policy.log_z.fill_(log_z)
        policy.flow_out[-1].bias.fill_(flow)
    td, log_r = worked_rollout(env)
    return env, policy, td, log_r


def reference(policy, env, td, log_r, weight):
    """Per trajectory: the points u_0 = log Z, u_k = log F(s_k), u_end = log R (a design at the node limit is
    its own end), and Σ weight(i, j) · residual² / Σ weight over the pairs i < j <= end."""
    actor = make_actor(policy, env)
    with torch.no_grad():
        lp = actor.get_dist(td).log_prob(td["action"])
    flows = td["log_flow"]
    per_traj, residuals = [], []
    for b in range(td.shape[0]):
        L = int(td["next", "done"][b, :, 0].long().argmax()) + 1
        forced = not td["site_mask"][b, L - 1, 1:].any()
        end = L - int(forced)
        u = [policy.log_z.item()] + [flows[b, k].item() for k in range(1, end)] + [log_r[b].item()]
        d = [lp[b, t].item() - td["next", "log_pb"][b, t, 0].item() for t in range(end)]
        num = den = 0.0
        for i in range(end + 1):
            for j in range(i + 1, end + 1):
                r = u[i] + sum(d[i:j]) - u[j]
                w = weight(i, j)
                num, den = num + w * r * r, den + w
                if j == i + 1:
                    residuals.append(r)
        per_traj.append(num / den)
    return per_traj, residuals


def test_sub_trajectory_balance_on_a_worked_example():
    env, policy, td, log_r = worked_batch()
    loss = SubTrajectoryBalanceLoss(make_actor(policy, env), policy.log_z, lamda=0.5)
    out = loss(td)
    per_traj, _ = reference(policy, env, td, log_r, lambda i, j: 0.5 ** (j - i))
    assert out["loss_subtb"].item() == pytest.approx(sum(per_traj) / 3, rel=1e-5)
    # Stop at once: one pair, log Z + log P(Stop | s0) - log R, with Stop one of three legal sites
    assert per_traj[1] == pytest.approx((0.25 - math.log(3) + 1.0) ** 2, rel=1e-5)
    # The first design is at the node limit: its Stop is forced, so its own flow is its reward:
    # the points are log Z, F(s1) = 0.7 and log R = 2 (two transitions of log P_F = -log 6, log P_B = 0).
    a, b, c = 0.25 - math.log(6) - 0.7, 0.7 - math.log(6) - 2.0, 0.25 - 2 * math.log(6) - 2.0
    assert per_traj[0] == pytest.approx((0.5 * a * a + 0.5 * b * b + 0.25 * c * c) / 1.25, rel=1e-5)
    assert set(out.keys()) >= {"loss_subtb", "log_z", "log_z_opt", "delta_abs_mean"}
    out["loss_subtb"].backward()
    assert policy.log_z.grad is not None and policy.flow_out[-1].bias.grad.abs().item() > 0
    with pytest.raises(ValueError, match="lamda > 0"):
        SubTrajectoryBalanceLoss(make_actor(policy, env), policy.log_z, lamda=0.0)


def test_detailed_balance_on_a_worked_example():
    env, policy, td, log_r = worked_batch()
    loss = DetailedBalanceLoss(make_actor(policy, env), policy.log_z)
    out = loss(td)
    _, residuals = reference(policy, env, td, log_r, lambda i, j: 1.0)
    assert len(residuals) == 2 + 1 + 2     # both two-link designs are at the node limit: a forced Stop is no transition
    assert out["loss_db"].item() == pytest.approx(sum(r * r for r in residuals) / len(residuals), rel=1e-5)
    check_log_reward_key_moves(loss, td, "loss_db")


def test_a_bad_loss_name_is_one_line_listing_the_allowed_ones():
    env = DesignEnv(small_space(), batch_size=2)
    policy = GraphPolicy(env, hidden=8, layers=1)
    with pytest.raises(ValueError, match=r"unknown GFlowNet loss 'fm'; allowed: tb, subtb, db"):
        GFlowNetTrainer(env, policy, loss="fm")
    with pytest.raises(ValueError, match=r"unknown GFlowNet loss 'x'; allowed: tb, subtb, db"):
        make_loss("x", make_actor(policy, env), policy.log_z)


@pytest.mark.parametrize("loss", ["tb", "subtb", "db"])
def test_each_loss_trains_from_a_config(loss):
    cfg = GeneratorConfig(loss=loss, batch_size=8, iterations=3, hidden=8, layers=1)
    trainer = cfg.make_trainer(small_space(), seed=0, temperature=1.0)
    td, designs = trainer.sample()
    metrics = trainer.train_step(td, torch.tensor([float(d.num_nodes) for d in designs]))
    assert math.isfinite(metrics[f"loss_{loss}"]) and metrics["grad_norm"] > 0
    # log Z and the state flow's offset both start at the first batch's best log Z
    assert trainer.policy.flow_out[-1].bias.item() == pytest.approx(metrics["log_z_opt"], abs=0.1)
