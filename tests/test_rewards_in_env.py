"""The reward transforms inside a real TorchRL ``TransformedEnv``: specs declared, values as offline."""

import re
from pathlib import Path

import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from robonet.rewards import BetaSchedule, CostPenalty, LogReward, RateReward, RewardExponent, compose_rewards
from robonet.rewards import registry as reward_registry

CURVE_KEYS = ["curve_timesteps", "curve_return", "curve_mask", "budget", "timesteps", "ok"]
REWARDS_MD = Path(__file__).resolve().parents[1] / "docs" / "rewards.md"


class LearningCurveEnv(EnvBase):
    """Each step evaluates one design per row and emits its learning curve, as ``results_batch`` does.

    The action (in [0, 1]) sets how fast the row's return grows; each row gets a budget of 200
    to 1000 timesteps and, with probability 1/4, fails before its first point (an empty curve).
    A reset emits empty curves. The env's own reward is the last return, ``[B, 1]``.
    """

    def __init__(self, batch: int = 5, points: int = 6, seed: int = 0):
        super().__init__(batch_size=torch.Size([batch]))
        self.points = points
        float64 = dict(shape=(batch,), dtype=torch.float64)
        self.observation_spec = Composite(
            curve_timesteps=Unbounded(shape=(batch, points), dtype=torch.float64),
            curve_return=Unbounded(shape=(batch, points), dtype=torch.float64),
            curve_mask=Binary(n=points, shape=(batch, points), dtype=torch.bool),
            budget=Unbounded(**float64), timesteps=Unbounded(**float64),
            ok=Categorical(2, shape=(batch,), dtype=torch.bool), shape=(batch,))
        self.action_spec = Bounded(0.0, 1.0, shape=(batch, 1), dtype=torch.float64)
        self.reward_spec = Unbounded(shape=(batch, 1), dtype=torch.float64)
        self.set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(seed or 0)

    def _curves(self, rate: torch.Tensor | None) -> TensorDict:
        b, n = self.batch_size[0], self.points
        if rate is None:       # a reset: nothing evaluated yet
            budget = torch.zeros(b, dtype=torch.float64)
            mask = torch.zeros(b, n, dtype=torch.bool)
        else:
            budget = torch.randint(200, 1001, (b,), generator=self.rng).double()
            mask = (torch.rand(b, generator=self.rng) >= 0.25).unsqueeze(-1).expand(b, n).clone()
        t = budget.unsqueeze(-1) * torch.linspace(0, 1, n, dtype=torch.float64)
        slope = 0.0 if rate is None else rate
        r = slope * t + torch.randn(b, n, generator=self.rng, dtype=torch.float64)
        spent = torch.where(mask[:, 0], budget, 0.5 * budget)
        return TensorDict(curve_timesteps=t, curve_return=torch.where(mask, r, 0.0), curve_mask=mask,
                          budget=budget, timesteps=spent, ok=mask[:, 0] | (rate is None), batch_size=self.batch_size)

    def _reset(self, tensordict=None, **kwargs):
        out = self._curves(None)
        out.update(self.full_done_spec.zero())
        return out

    def _step(self, tensordict):
        out = self._curves(tensordict["action"].double())
        out["reward"] = out["curve_return"][:, -1:]
        out.update(self.full_done_spec.zero())
        return out


def reward_chain(log_reward_key="log_reward"):
    return Compose(RateReward(full_budget=2000), CostPenalty(10.0, 1000.0),
                   LogReward("exp", scale=0.01, out_keys=[log_reward_key]),
                   RewardExponent(BetaSchedule(2.0, 0.1, 10, 50), in_keys=[log_reward_key],
                                  out_keys=[log_reward_key]))


def test_the_reward_chain_declares_its_specs_in_a_transformed_env():
    env = TransformedEnv(LearningCurveEnv(), reward_chain())
    check_env_specs(env, seed=0)
    spec = env.observation_spec
    for key in ("score", "log_reward"):
        assert spec[key].shape == (5,) and spec[key].dtype == torch.float64
    assert env.reward_spec.shape == (5, 1)                       # the env's own reward is untouched


def test_in_an_env_the_chain_gives_what_it_gives_offline():
    env = TransformedEnv(LearningCurveEnv(), reward_chain())
    env.set_seed(1)
    rollout = env.rollout(4, break_when_any_done=False)
    assert (~rollout["next", "curve_mask"]).all(-1).any() and rollout["next", "curve_mask"].any()  # failures too
    offline = reward_chain()(rollout["next"].select(*CURVE_KEYS).clone())
    assert torch.equal(rollout["next", "score"], offline["score"])
    assert torch.equal(rollout["next", "log_reward"], offline["log_reward"])
    # at reset the curves are empty: score = empty_score 0, log R = 2 * 0.01 * 0
    assert torch.equal(rollout["score"][:, 0], torch.zeros(5, dtype=torch.float64))


def test_log_reward_can_become_the_env_reward():
    env = TransformedEnv(LearningCurveEnv(), reward_chain(log_reward_key="reward"))
    check_env_specs(env, seed=0)
    assert env.reward_spec.shape == (5, 1) and "log_reward" not in env.observation_spec.keys()
    rollout = env.rollout(3, break_when_any_done=False)
    assert rollout["next", "reward"].shape == (5, 3, 1)
    offline = reward_chain()(rollout["next"].select(*CURVE_KEYS).clone())
    assert torch.equal(rollout["next", "reward"].squeeze(-1), offline["log_reward"])


def test_a_missing_input_is_named_when_the_env_is_built():
    env = TransformedEnv(LearningCurveEnv(), Compose(LogReward()))     # no RateReward: nothing writes "score"
    with pytest.raises(ValueError, match="LogReward needs key 'score'; the env's specs have"):
        env.observation_spec  # noqa: B018 - the spec is built on first access


def test_clones_have_their_own_keys():
    rate = RateReward("final")
    twin = rate.clone().set_keys(score="final_return")
    assert rate.out_keys == ["score"] and twin.out_keys == ["final_return"]


def docs_example(heading: str) -> str:
    """The first Python block of docs/rewards.md after ``heading``."""
    text = REWARDS_MD.read_text()
    return re.search(r"```python\n(.*?)```", text[text.index(heading):], re.S).group(1)


def test_the_worked_example_of_the_docs(monkeypatch):
    monkeypatch.setattr(reward_registry, "REWARDS", reward_registry.REWARDS.copy())   # the name stays local
    scope = {}
    exec(docs_example("## Writing a reward transform"), scope)
    text = REWARDS_MD.read_text()
    yaml_block = re.search(r"```yaml\n(.*?)```", text[text.index("## Writing a reward transform"):], re.S).group(1)
    specs = yaml.safe_load(yaml_block)["rewards"]
    assert [s["name"] for s in specs] == ["rate", "failure_penalty", "cost_penalty", "log_reward"]
    specs[0]["full_budget"], specs[2]["weight"], specs[2]["reference"] = 1000, 50.0, 1000.0
    t = torch.tensor([[0.0, 100, 200, 300, 400], [0, 100, 200, 0, 0], [0, 0, 0, 0, 0]], dtype=torch.float64)
    r = torch.tensor([[0.0, 10, 30, 40, 60], [5, 7, 8, 0, 0], [0, 0, 0, 0, 0]], dtype=torch.float64)
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0], [0, 0, 0, 0, 0]], dtype=torch.bool)
    batch = TensorDict(curve_timesteps=t, curve_return=r, curve_mask=mask, ok=torch.tensor([True, True, False]),
                       timesteps=torch.tensor([400.0, 200.0, 50.0], dtype=torch.float64), batch_size=[3])
    out = compose_rewards(specs)(batch)
    # 150 - 50*0.4 = 130; 16 - 50*0.2 = 6; the failure: 0 - 50 - 50*0.05 = -52.5
    assert out["score"].tolist() == pytest.approx([130.0, 6.0, -52.5])
    assert out["log_reward"].tolist() == pytest.approx([1.3, 0.06, -0.525])
    penalty = scope["FailurePenalty"](50.0)
    with pytest.raises(ValueError, match="penalty"):
        scope["FailurePenalty"](-1.0)
    env = TransformedEnv(LearningCurveEnv(), Compose(RateReward(full_budget=2000), penalty))
    check_env_specs(env, seed=0)
    rollout = env.rollout(3, break_when_any_done=False)
    offline = Compose(RateReward(full_budget=2000), scope["FailurePenalty"](50.0))(
        rollout["next"].select(*CURVE_KEYS).clone())
    assert torch.equal(rollout["next", "score"], offline["score"])
    failed = ~rollout["next", "ok"]
    assert failed.any() and (rollout["next", "score"][failed] == -50.0).all()       # empty_score 0, then -50
