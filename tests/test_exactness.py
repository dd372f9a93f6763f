"""The trained sampler matches R(x)/Z on design spaces small enough to enumerate.

The suite's pairs (``robonet.gflownet.exactness``: spaces × rewards) train at the recipe
defaults, one per objective here (the whole grid is ``studies/exactness.py``). The
off-policy test below is the proof that the canonical states and the uniform backward policy over removable leaves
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
from robonet.gflownet.config import GeneratorConfig
from robonet.gflownet.exact import DesignDAG, noise_floor, total_variation
from robonet.gflownet.exactness import REWARDS, SPACES, batched, check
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


def train(iterations=700):
    """Train on SPACE off-policy (temperature 1.5, ε = 0.05), the learning rates falling to a tenth."""
    env = DesignEnv(SPACE, batch_size=64, seed=0)
    policy = GraphPolicy(env, hidden=64, layers=2)
    trainer = GFlowNetTrainer(env, policy, batch_size=64, lr=3e-3, lr_log_z=0.1, temperature=1.5, epsilon=0.05, seed=0,
                              lr_decay_steps=iterations, lr_decay_to=0.1, updates=1, replay=0)
    RewardFunctionRun(trainer, log_reward, iterations=iterations, checkpoint_every=0).run()
    return env, policy, trainer


def test_the_exact_distribution_is_what_the_sampler_draws():
    """The DAG's exact terminal distribution of an (untrained, far from uniform) policy: it sums to 1, and
    20,000 draws of the same policy land on it within the noise floor."""
    env = DesignEnv(SPACE, batch_size=1)
    policy = GraphPolicy(env, hidden=16, layers=2).reset_parameters(3)
    with torch.no_grad():
        policy.stop_out[-1].bias.fill_(-1.5)
        policy.combo_out.weight.mul_(8.0)
    trainer = GFlowNetTrainer(env, policy, seed=0, seed_policy=False)
    dag = DesignDAG(env)
    assert len(dag) == 313 and len(dag) == len(SPACE.enumerate())
    exact = dag.terminal_distribution(policy)
    assert exact.sum().item() == pytest.approx(1.0, abs=1e-9)
    assert total_variation(exact, torch.full_like(exact, 1 / len(dag))) > 0.3
    _, drawn = trainer.sample(20_000)
    assert total_variation(dag.empirical(drawn), exact) <= 1.2 * noise_floor(exact, 20_000)


def test_enumerate_refuses_a_space_too_large_in_one_line():
    with pytest.raises(ValueError, match=r"more than 500 designs, too many to enumerate; allowed: at most limit=500"):
        DesignSpace(max_nodes=4).enumerate(limit=500)


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["tb", "subtb", "db"])
def test_a_fast_suite_pair_meets_the_targets_at_the_recipe_defaults(loss):
    """The targets (exact TV <= 0.03, 10k samples within 1.5x the noise floor, log Z within 0.1, within
    1,000 iterations) on the suite's quickest pair, in 150 iterations; the grid is studies/exactness.py."""
    space = SPACES["pair"]()
    cfg = GeneratorConfig(loss=loss, iterations=150)
    out = check(cfg.make_trainer(space, 0, cfg.temperature), batched(REWARDS["additive"](space)), cfg.iterations)
    print(loss, {k: round(v, 4) for k, v in out.items()})
    assert out["tv_exact"] <= 0.03 and out["tv_samples"] <= 1.5 * out["noise_floor"], out
    assert abs(out["log_z_error"]) <= 0.1, out


@pytest.mark.slow
def test_trained_sampler_matches_reward_distribution():
    """Off-policy (temperature 1.5, ε = 0.05) on a reward with a 9-nat range: still R/Z, and log Z."""
    env, policy, trainer = train()
    dag = DesignDAG(env)
    log_r = log_reward(dag.designs).double()
    assert log_r.max() - log_r.min() > 9.0
    out = check(trainer, log_reward, 0, samples=20_000, dag=dag)
    print(out)
    assert out["tv_exact"] < 0.03 and out["tv_samples"] <= 1.5 * out["noise_floor"], out
    assert abs(out["log_z_error"]) < 0.1, out


@pytest.mark.slow
def test_a_wrong_backward_policy_is_caught(monkeypatch):
    """The negative control: P_B ≡ 1 (right only for insertion-ordered states) must miss the target."""
    step = DesignEnv._step

    def tree_pb(self, td):
        out = step(self, td)
        return out.set("log_pb", torch.zeros_like(out.get("log_pb")))

    monkeypatch.setattr(DesignEnv, "_step", tree_pb)
    env, policy, trainer = train(400)
    out = check(trainer, log_reward, 0, samples=1000)
    print(f"tree P_B: {out}")
    assert out["tv_exact"] > 0.1
