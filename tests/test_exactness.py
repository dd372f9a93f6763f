"""The trained sampler matches R(x)/Z on a design space small enough to enumerate.

This is the proof that the canonical states and the uniform backward policy over removable leaves
are right: with either wrong (insertion-ordered states, a miscounted P_B), Trajectory Balance
converges to a different distribution. The training sampler is off-policy on purpose (temperature
1.5 and ε = 0.05): the loss must still use the model's own log-probabilities, and log Z must come
out right under exploration.
"""


import pytest
import torch

from robonet.envs.design import DesignSpace, RobotDesign, Slot
from robonet.envs.design_env import DesignEnv
from robonet.gflownet import GFlowNetTrainer, GraphPolicy, RewardFunctionRun
from robonet.gflownet.policy import make_actor
from robonet.rewards.chain import chain_length

SPACE = DesignSpace(
    max_nodes=4,
    kinds={"torso": (Slot(yaw=0, offset=0.25), Slot(yaw=180, offset=0.25)), "link": (Slot(pitch=30, axis=(0, 1, 0)),)},
    options={"length": (0.2, 0.4), "size": (0.05, 0.1), "gear": (30.0,), "cost": (1.0,)},
)


def log_reward_one(d: RobotDesign) -> float:
    """A wide range (about 9 nats) and no shortcut: the longest chain, a length-size interaction, a bare-torso penalty."""
    lr = 4.0 * chain_length(d)
    lr += sum(0.8 for p in d.paths if p and d.node(p).options[0] == d.node(p).options[1])
    return lr - (2.0 if d.num_nodes == 1 else 0.0)


def log_reward(designs):
    return torch.tensor([log_reward_one(d) for d in designs])


def children(env, d):
    """(action, child) for every legal attach action of ``d``."""
    if d.num_nodes >= SPACE.max_nodes:
        return []
    out = []
    for row, p in enumerate(d.paths):
        for s in d.free_slots(p):
            for c in range(env.C):
                opts = [(c // int(env.stride[a])) % int(env.radix[a]) for a in range(env.A)]
                out.append((env.encode_action(row, s, opts), d.attach_indices(p, s, opts)))
    return out


def enumerate_designs(env):
    level = {SPACE.initial_design().key: SPACE.initial_design()}
    found = dict(level)
    while level:
        level = {c.key: c for d in level.values() for _, c in children(env, d)}
        found.update(level)
    return list(found.values())


def exact_terminal_distribution(env, actor, designs):
    """P(x) = P(reach x) · P_F(stop | x), propagating P_F over the DAG of states in order of size."""
    index = {d.key: i for i, d in enumerate(designs)}
    with torch.no_grad():
        dist = actor.get_dist(env.encode(designs))
        lp = dist.log_prob(torch.arange(env.num_actions)[:, None].expand(-1, len(designs))).T.double()
    reach = torch.zeros(len(designs), dtype=torch.float64)
    reach[index[SPACE.initial_design().key]] = 1.0
    for i in sorted(range(len(designs)), key=lambda i: designs[i].num_nodes):
        for action, child in children(env, designs[i]):
            reach[index[child.key]] += reach[i] * lp[i, action].exp()
    return reach * lp[:, 0].exp()


def total_variation(p, q):
    return 0.5 * (p - q).abs().sum().item()


def train(iterations=(300, 400)):
    """Train on SPACE off-policy (temperature 1.5, ε = 0.05), then a tenth of the learning rate."""
    torch.manual_seed(0)
    env = DesignEnv(SPACE, batch_size=64, seed=0)
    policy = GraphPolicy(env, hidden=64, layers=2)
    trainer = GFlowNetTrainer(env, policy, batch_size=64, lr=3e-3, lr_log_z=0.1, temperature=1.5, epsilon=0.05, seed=0)
    run = RewardFunctionRun(trainer, log_reward, iterations=iterations[0], checkpoint_every=0)
    run.run()
    for group in trainer.optimizer.param_groups:
        group["lr"] *= 0.1
    run.iterations += iterations[1]
    run.run()
    return env, policy, trainer


@pytest.mark.slow
def test_trained_sampler_matches_reward_distribution():
    env, policy, trainer = train()
    designs = enumerate_designs(env)
    assert 100 <= len(designs) <= 400
    log_r = log_reward(designs).double()
    assert log_r.max() - log_r.min() > 9.0
    target = torch.softmax(log_r, 0)

    # (a) exact: P_F propagated over the enumerated DAG
    p = exact_terminal_distribution(env, make_actor(policy, env), designs)
    assert p.sum().item() == pytest.approx(1.0, abs=1e-6)
    tv_exact = total_variation(p, target)
    assert tv_exact < 0.03, tv_exact

    # (b) empirical: 20,000 fresh on-policy samples, against the noise floor of a perfect sampler
    n = 20_000
    index = {d.key: i for i, d in enumerate(designs)}
    _, sampled = trainer.sample(n, temperature=1.0, epsilon=0.0)
    counts = torch.bincount(torch.tensor([index[d.key] for d in sampled]), minlength=len(designs)).double()
    tv_sampled = total_variation(counts / n, target)
    g = torch.Generator().manual_seed(1)
    floor = sum(total_variation(torch.bincount(torch.multinomial(target, n, True, generator=g),
                                               minlength=len(designs)).double() / n, target) for _ in range(5)) / 5
    assert tv_sampled <= 1.5 * floor, (tv_sampled, floor)

    # (c) the learned partition function
    true_log_z = torch.logsumexp(log_r, 0).item()
    assert abs(policy.log_z.item() - true_log_z) < 0.1
    print(f"designs={len(designs)} tv_exact={tv_exact:.4f} tv_sampled={tv_sampled:.4f} floor={floor:.4f} "
          f"log_z={policy.log_z.item():.4f} true={true_log_z:.4f}")


@pytest.mark.slow
def test_a_wrong_backward_policy_is_caught(monkeypatch):
    """The negative control: P_B ≡ 1 (right only for insertion-ordered states) must miss the target."""
    step = DesignEnv._step

    def tree_pb(self, td):
        out = step(self, td)
        return out.set("log_pb", torch.zeros_like(out.get("log_pb")))

    monkeypatch.setattr(DesignEnv, "_step", tree_pb)
    env, policy, _ = train((300, 100))
    designs = enumerate_designs(env)
    log_r = log_reward(designs).double()
    tv = total_variation(exact_terminal_distribution(env, make_actor(policy, env), designs), torch.softmax(log_r, 0))
    print(f"tree P_B: tv_exact={tv:.4f} log_z={policy.log_z.item():.4f} true={torch.logsumexp(log_r, 0).item():.4f}")
    assert tv > 0.1
