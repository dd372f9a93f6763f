import csv
import math

import pytest
import torch
from _helpers import check_log_reward_key_moves, small_space, toy_space, worked_rollout

from robonet.envs.design_env import DesignEnv
from robonet.gflownet import (
    ExplorationHead,
    FactorisedCategorical,
    GFlowNetTrainer,
    GraphPolicy,
    RewardFunctionRun,
    TrajectoryBalanceLoss,
)
from robonet.gflownet.policy import _unique_rows, make_actor, uniform_site_logits


def random_logits(B=3, sites=7, C=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, sites, generator=g) < 0.6
    mask[:, 0] = True
    site = torch.where(mask, torch.randn(B, sites, generator=g) * 2, -math.inf)
    return site, torch.randn(B, sites - 1, C, generator=g) * 2, mask


def all_log_probs(dist, n):
    actions = torch.arange(n)[:, None].expand(n, dist.batch_shape[0])
    return dist.log_prob(actions).T          # [B, n]


def test_factorised_categorical_is_a_normalised_exact_distribution():
    site, combo, mask = random_logits()
    dist = FactorisedCategorical(site, combo)
    n = 1 + 6 * 4
    lp = all_log_probs(dist, n)
    legal = torch.cat([mask[:, :1], mask[:, 1:].repeat_interleave(4, 1)], 1)
    assert torch.isinf(lp[~legal]).all() and torch.isfinite(lp[legal]).all()
    assert torch.allclose(lp.logsumexp(-1), torch.zeros(3), atol=1e-5)
    p = lp.exp()
    assert torch.equal(dist.mode, lp.argmax(-1))
    assert torch.allclose(dist.entropy(), -(p * torch.where(legal, lp, 0.0)).sum(-1), atol=1e-5)
    torch.manual_seed(0)
    draws, lp_draws = FactorisedCategorical(site.repeat(20000, 1), combo.repeat(20000, 1, 1)).sample_and_log_prob()
    assert torch.allclose(lp_draws, lp.repeat(20000, 1).gather(1, draws[:, None])[:, 0])
    freq = torch.stack([torch.bincount(draws[b::3], minlength=n).float() / 20000 for b in range(3)])
    assert (0.5 * (freq - p).abs().sum(-1)).max() < 0.03


def test_exploration_head_mixes_exactly():
    site, combo, mask = random_logits(seed=1)
    n, C = 1 + 6 * 4, 4
    base = all_log_probs(FactorisedCategorical(site / 2.0, combo / 2.0), n).exp()   # temperature 2, factor-wise
    legal = torch.cat([mask[:, :1], mask[:, 1:].repeat_interleave(C, 1)], 1).float()
    uniform = legal / legal.sum(-1, keepdim=True)
    mixed = all_log_probs(FactorisedCategorical(*ExplorationHead(2.0, 0.3)(site, combo, mask)), n).exp()
    assert torch.allclose(mixed, 0.7 * base + 0.3 * uniform, atol=1e-6)
    only_uniform = all_log_probs(FactorisedCategorical(*ExplorationHead(1.0, 1.0)(site, combo, mask)), n).exp()
    assert torch.allclose(only_uniform, uniform, atol=1e-6)
    # uniform over legal actions: Stop weighs 1, each free site its C combinations
    weights = torch.where(mask, torch.tensor([1.0] + [float(C)] * (mask.shape[1] - 1)), 0.0)
    assert torch.allclose(uniform_site_logits(mask, C).softmax(-1), weights / weights.sum(-1, keepdim=True))

    class Schedule:
        value = 0.5

    assert ExplorationHead.resolve(Schedule()) == 0.5
    with pytest.raises(ValueError, match="temperature > 0"):
        ExplorationHead(0.0)(site, combo, mask)


def test_graph_policy_is_permutation_invariant():
    env = DesignEnv(toy_space(8), batch_size=4, seed=0)
    state = env.rollout(5, break_when_any_done=False)[:, -1]["next"]
    torch.manual_seed(0)
    policy = GraphPolicy(env, hidden=16, layers=2).eval()
    N, S = env.N, env.S
    perm = torch.randperm(N)
    inv = torch.argsort(perm)
    moved = state.clone()
    for k in ("node_feat", "node_mask", "parent"):
        moved[k] = state[k][:, perm]
    moved["parent"] = torch.where(moved["parent"] >= 0, inv[moved["parent"].clamp(min=0)], -1)
    sites = state["site_mask"][:, 1:].view(-1, N, S)[:, perm].reshape(-1, N * S)
    moved["site_mask"] = torch.cat([state["site_mask"][:, :1], sites], 1)
    keys = ["node_feat", "node_mask", "parent", "site_mask"]
    with torch.no_grad():
        s0, c0, _ = policy(*(state[k] for k in keys))
        s1, c1, _ = policy(*(moved[k] for k in keys))
    assert torch.allclose(s1[:, 0], s0[:, 0], atol=1e-5)
    assert torch.allclose(s1[:, 1:].view(-1, N, S), s0[:, 1:].view(-1, N, S)[:, perm], atol=1e-5)
    assert torch.allclose(c1.view(-1, N, S, env.C), c0.view(-1, N, S, env.C)[:, perm], atol=1e-5)


def test_shortcuts_change_cost_not_values():
    """Duplicate states run once and forced-Stop states skip the network: the logits are those of a plain run."""
    env = DesignEnv(small_space(), batch_size=1)
    init = env.space.initial_design()
    mid = init.attach((), 1, length=0.4)
    full = mid.attach((1,), 0, length=0.2)
    state = env.encode([init, mid, init, full, mid])
    torch.manual_seed(0)
    policy = GraphPolicy(env, hidden=8, layers=2)
    keys = ["node_feat", "node_mask", "parent", "site_mask"]
    site, combo, flow = policy(*(state[k] for k in keys))
    plain_site, plain_combo, plain_flow = policy._logits(*(state[k] for k in keys))
    choice = torch.tensor([True, True, True, False, True])
    # equal up to the float rounding of a different batch shape; the same entries are -inf
    assert torch.allclose(site[choice], plain_site[choice], atol=1e-6)
    assert torch.allclose(combo[choice], plain_combo[choice], atol=1e-6)
    assert site[3].tolist() == [0.0] + [-math.inf] * (env.N * env.S)
    lp = FactorisedCategorical(site, combo).log_prob(torch.zeros(5, dtype=torch.long))
    assert lp[3].item() == 0.0
    rep, inv = _unique_rows(state["node_feat"], state["parent"])
    assert rep.tolist() == [0, 1, 3] and inv.tolist() == [0, 1, 0, 2, 1]


def zero_policy(env, log_z):
    policy = GraphPolicy(env, hidden=8, layers=1)
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()
        policy.log_z.fill_(log_z)
    return policy


def test_trajectory_balance_on_a_worked_example():
    # A zeroed network is uniform: log P(site) = -log(legal sites), log P(combo | site) = -log 2.
    env = DesignEnv(small_space(), batch_size=3)
    policy = zero_policy(env, 0.25)
    td, log_r = worked_rollout(env)
    loss = TrajectoryBalanceLoss(make_actor(policy, env), policy.log_z)
    out = loss(td)
    pf = [-2 * math.log(6), -math.log(3), -2 * math.log(6)]   # 3 legal sites x 2 combos, twice; then Stop is forced
    pb = [0.0, 0.0, -math.log(2)]
    delta = [0.25 + f - r - b for f, r, b in zip(pf, log_r.tolist(), pb)]
    assert out["loss_tb"].item() == pytest.approx(sum(d * d for d in delta) / 3, rel=1e-5)
    assert out["log_z_opt"].item() == pytest.approx(sum(r + b - f for f, r, b in zip(pf, log_r.tolist(), pb)) / 3)
    assert out["traj_len_mean"].item() == pytest.approx(7 / 3)
    assert out["log_reward_mean"].item() == pytest.approx(0.5)
    out["loss_tb"].backward()
    assert policy.log_z.grad.item() == pytest.approx(2 * sum(delta) / 3, rel=1e-5)
    check_log_reward_key_moves(loss, td, "loss_tb")
    with pytest.raises(ValueError, match="every trajectory must end"):
        loss(td[:, :1])


class LinearSchedule(torch.nn.Module):
    """A test temperature schedule: .value, .step(), state_dict() through a buffer."""

    def __init__(self, start=2.0, steps=4):
        super().__init__()
        self.start, self.steps = start, steps
        self.register_buffer("t", torch.zeros((), dtype=torch.int64))

    @property
    def value(self):
        return 1.0 + (self.start - 1.0) * max(0.0, 1 - int(self.t) / self.steps)

    def step(self):
        self.t += 1


def make_run(out_dir, seed=0, init_seed=None, iterations=6):
    space = toy_space(5)
    torch.manual_seed(seed if init_seed is None else init_seed)
    env = DesignEnv(space, batch_size=8)
    policy = GraphPolicy(env, hidden=16, layers=1)
    schedule = LinearSchedule()

    def reward(designs):
        return torch.tensor([float(d.num_nodes) + 0.1 * sum(n.options[0] for n in d.nodes.values() if n.options)
                             for d in designs])

    trainer = GFlowNetTrainer(env, policy, batch_size=8, temperature=schedule, epsilon=0.1, seed=seed)
    return RewardFunctionRun(trainer, reward, metrics=lambda ds: {"mean_nodes": sum(d.num_nodes for d in ds) / len(ds)},
                             iterations=iterations, schedules=[schedule], run_dir=out_dir,
                             checkpoint_every=3 if out_dir else 0)


def rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def test_resume_equals_an_uninterrupted_run(tmp_path):
    straight = make_run(tmp_path / "a")
    straight.run()
    stopped = make_run(tmp_path / "b", iterations=3)
    stopped.run()                                          # writes checkpoint.pt at iteration 3
    resumed = make_run(tmp_path / "b", init_seed=123)      # the trainer draws the initial weights from its seed
    assert resumed.resume()
    assert resumed.iteration == 3 and int(resumed.schedules[0].t) == 3
    resumed.run()
    for k, v in straight.trainer.policy.state_dict().items():
        assert torch.equal(v, resumed.trainer.policy.state_dict()[k]), k
    assert int(resumed.schedules[0].t) == 6
    assert rows(tmp_path / "a" / "metrics.csv") == rows(tmp_path / "b" / "metrics.csv")
    assert [int(r["iteration"]) for r in rows(tmp_path / "b" / "metrics.csv")] == [1, 2, 3, 4, 5, 6]
    temperatures = [float(r["temperature"]) for r in rows(tmp_path / "a" / "metrics.csv")]
    assert temperatures == pytest.approx([2.0, 1.75, 1.5, 1.25, 1.0, 1.0])   # the one each batch was sampled at
    again = make_run(tmp_path / "c")
    again.run()
    assert torch.equal(again.trainer.policy.log_z, straight.trainer.policy.log_z)      # deterministic under a seed
    other = make_run(tmp_path / "d", seed=1)
    other.run()
    assert not torch.equal(other.trainer.policy.log_z, straight.trainer.policy.log_z)


def test_a_torchrl_logger_gets_the_metrics(tmp_path):
    from torchrl.record.loggers import CSVLogger

    run = make_run(None, iterations=2)
    run.logger = CSVLogger("gfn", log_dir=str(tmp_path))
    run.run()
    scalars = tmp_path / "gfn" / "scalars"
    assert {"loss_tb.csv", "log_z.csv", "mean_nodes.csv", "temperature.csv"} <= {p.name for p in scalars.iterdir()}
    assert len((scalars / "loss_tb.csv").read_text().splitlines()) == 2


def test_random_mode_is_uniform_over_legal_actions():
    env = DesignEnv(small_space(), batch_size=4000)
    torch.manual_seed(0)
    trainer = GFlowNetTrainer(env, GraphPolicy(env, hidden=8, layers=1), batch_size=4000, seed=0)
    td, _ = trainer.sample(uniform=True)
    first = td["action"][:, 0]
    # the torso alone: Stop and 2 free slots x 2 lengths, 5 legal actions in all
    freq = torch.bincount(first, minlength=env.num_actions).float() / 4000
    legal = [0] + [env.encode_action(0, s, (o, 0, 0, 0)) for s in (0, 1) for o in (0, 1)]
    assert freq[legal].sum() == 1.0
    assert (freq[legal] - 0.2).abs().max() < 0.03


def test_trainer_rejects_bad_rewards_and_paths(tmp_path):
    env = DesignEnv(small_space(), batch_size=4)
    trainer = GFlowNetTrainer(env, GraphPolicy(env, hidden=8, layers=1), batch_size=4)
    td, designs = trainer.sample()
    with pytest.raises(ValueError, match="log_reward has 3 values for 4 trajectories"):
        trainer.train_step(td, torch.zeros(3))
    with pytest.raises(ValueError, match="log_reward must be finite"):
        trainer.train_step(td, torch.tensor([0.0, -math.inf, 0.0, 0.0]))
    run = RewardFunctionRun(trainer, lambda ds: torch.zeros(len(ds)), iterations=1, checkpoint_every=0)
    with pytest.raises(ValueError, match="no checkpoint path"):
        run.save_checkpoint()
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        run.load_checkpoint(tmp_path / "none.pt")
    with pytest.raises(ValueError, match="checkpoint_every=5 needs a run_dir"):
        RewardFunctionRun(trainer, lambda ds: torch.zeros(len(ds)), iterations=1, checkpoint_every=5)
    with pytest.raises(TypeError, match="has no step"):
        RewardFunctionRun(trainer, lambda ds: torch.zeros(len(ds)), iterations=1, checkpoint_every=0, schedules=[1.0])
    before = {k: v.clone() for k, v in trainer.policy.state_dict().items()}
    metrics = trainer.train_step(td, torch.tensor([0.0, 1.0, 2.0, 3.0]))
    assert set(metrics) >= {"loss_tb", "log_z", "log_reward_mean", "traj_len_mean", "grad_norm"}
    assert all(isinstance(v, float) and math.isfinite(v) for v in metrics.values())
    assert metrics["log_reward_mean"] == pytest.approx(1.5)          # the log-rewards reached the loss
    changed = [k for k, v in trainer.policy.state_dict().items() if not torch.equal(v, before[k])]
    assert "log_z" in changed and len(changed) > 1                   # one optimiser step moved the weights


def test_the_trainer_seeds_the_policy_weights_and_leaves_the_global_rng_alone():
    env = DesignEnv(small_space(), batch_size=2)
    a, b = GraphPolicy(env, hidden=8, layers=1), GraphPolicy(env, hidden=8, layers=1)
    with torch.no_grad():
        b.embed[0].weight.add_(1.0)
    state = torch.get_rng_state()
    GFlowNetTrainer(env, a, seed=5)
    GFlowNetTrainer(env, b, seed=5)
    assert torch.equal(torch.get_rng_state(), state)
    for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(v, w), k
    torch.manual_seed(5)
    assert torch.equal(GraphPolicy(env, hidden=8, layers=1).embed[0].weight, a.embed[0].weight)
    c = GraphPolicy(env, hidden=8, layers=1)
    kept = c.embed[0].weight.clone()
    GFlowNetTrainer(env, c, seed=5, seed_policy=False)
    assert torch.equal(c.embed[0].weight, kept)


def test_replay_keeps_the_best_distinct_designs_and_joins_each_batch():
    from robonet.gflownet.replay import BestDesignReplay

    env = DesignEnv(small_space(), batch_size=12, seed=0)
    trainer = GFlowNetTrainer(env, GraphPolicy(env, hidden=8, layers=1), batch_size=12, seed=0, replay=5,
                              replay_capacity=3, updates=2)
    td, designs = trainer.sample()
    log_r = torch.tensor([float(d.num_nodes) + 0.1 * sum(n.options[0] for n in d.nodes.values() if n.options)
                          for d in designs])
    replay = BestDesignReplay(3, 5, env.max_steps, trainer.loss.in_keys)
    replay.add(td, log_r)
    replay.add(td, log_r)                                  # the same designs again: nothing twice
    best = sorted({d.key: float(r) for d, r in zip(designs, log_r)}.items(), key=lambda kv: -kv[1])[:3]
    assert replay.log_reward.tolist() == pytest.approx([r for _, r in best])
    ids = dict(zip((d.key for d in designs), BestDesignReplay.design_ids(td)))   # equal trees, equal ids
    assert sorted(replay.ids) == sorted(ids[k] for k, _ in best)
    drawn = replay.sample(torch.Generator().manual_seed(0))
    assert drawn.shape == (5, env.max_steps)
    trainer.train_step(td, log_r)                          # the first batch fills the replay
    assert len(trainer.replay) == 3
    td2, designs2 = trainer.sample()
    metrics = trainer.train_step(td2, torch.zeros(12))     # now 12 fresh + 5 replayed trajectories
    assert metrics["traj_len_mean"] > 0 and len(trainer.replay) == 3
    assert trainer.lr_schedule.last_epoch == 4             # two updates per batch


def test_a_random_search_samples_alike_whatever_the_settings_it_does_not_read():
    """`compare` pools random searches that differ only in ``unread_settings()``: they draw the same designs."""
    from dataclasses import fields

    from robonet.gflownet.config import ActiveConfig, BetaScheduleConfig, GeneratorConfig, TemperatureConfig
    from robonet.gflownet.design_ppo import DesignPPOConfig
    from robonet.rewards import make_temperature

    space = toy_space(max_nodes=5)
    plain = GeneratorConfig(sampler="random", batch_size=8)
    other = GeneratorConfig(sampler="random", batch_size=8, lr=0.1, lr_log_z=1.0, lr_decay_to=1.0, grad_clip=None,
                            loss="db", subtb_lambda=0.5, updates=16, replay=0, replay_capacity=8, epsilon=0.3,
                            temperature=TemperatureConfig(BetaScheduleConfig(beta_init=5.0, decay=0.5)),
                            design_ppo=DesignPPOConfig(epochs=1), active=ActiveConfig(steps=3))
    assert {f.name for f in fields(GeneratorConfig) if getattr(plain, f.name) != getattr(other, f.name)} \
        == set(plain.unread_settings())
    a, b = (c.make_trainer(space, 3, make_temperature(c.temperature_spec())) for c in (plain, other))
    for _ in range(2):
        assert [d.key for d in a.sample(uniform=True)[1]] == [d.key for d in b.sample(uniform=True)[1]]
    assert set(GeneratorConfig().unread_settings()) == {"design_ppo", "active"}   # TB reads all the rest
    t2a = set(GeneratorConfig(sampler="transform2act").unread_settings())
    assert "lr" not in t2a and "design_ppo" not in t2a and "updates" in t2a
