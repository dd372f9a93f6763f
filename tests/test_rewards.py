"""Reward components against hand-computed values (see docs/rewards.md for the worked examples)."""

import math
import pickle

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose

from robonet.envs import DesignSpace
from robonet.rewards import (
    BetaSchedule,
    CostCodedBudget,
    CostPenalty,
    FixedBudget,
    LogReward,
    PerNodeBudget,
    RateReward,
    RewardExponent,
    ScheduledTemperature,
    available_budgets,
    available_rewards,
    compose_rewards,
    design_cost,
    make_budget,
    make_reward,
    make_temperature,
    register_reward,
)
from robonet.rewards import registry as registry_module

# Example A of docs/rewards.md: five evaluations of one design, budget 400 timesteps.
T_A = [0.0, 100.0, 200.0, 300.0, 400.0]
R_A = [0.0, 10.0, 30.0, 40.0, 60.0]


def curves(rows, length=None):
    """A batch from ``[(timesteps, returns), ...]``, right-padded with garbage and a False mask."""
    length = length or max(len(t) for t, _ in rows)
    t = torch.full((len(rows), length), float("nan"))
    r = torch.full((len(rows), length), float("inf"))
    m = torch.zeros(len(rows), length, dtype=torch.bool)
    for i, (ti, ri) in enumerate(rows):
        t[i, : len(ti)], r[i, : len(ri)], m[i, : len(ti)] = torch.tensor(ti), torch.tensor(ri), True
    return TensorDict(curve_timesteps=t, curve_return=r, curve_mask=m, batch_size=[len(rows)])


def score(transform, td):
    return transform(td)["score"].tolist()


# -- RateReward ------------------------------------------------------------------------------
def test_rate_modes_on_example_a():
    # Window: last half of t_last=400, so t >= 200: points (200,30),(300,40),(400,60).
    # mean t = 300, mean R = 130/3; Sxy = (-100)(-40/3) + 0 + 100(50/3) = 3000; Sxx = 20000; slope = 0.15.
    td = curves([(T_A, R_A)])
    assert score(RateReward("slope"), td.clone()) == pytest.approx([0.15])
    assert score(RateReward("slope", slope_unit=1000), td.clone()) == pytest.approx([150.0])
    assert score(RateReward("final"), td.clone()) == [60.0]
    # projected to K = 1000: 60 + 0.15 * (1000 - 400) = 150
    assert score(RateReward(full_budget=1000), td.clone()) == pytest.approx([150.0])
    # anchored on the fitted line: 130/3 + 0.15 * 100 = 58.333..., + 0.15 * 600 = 148.333...
    assert score(RateReward(full_budget=1000, anchor="fit"), td.clone()) == pytest.approx([130 / 3 + 15 + 90])
    # an absolute window of 100 timesteps keeps (300,40),(400,60): slope 0.2, projection 60 + 120
    assert score(RateReward(full_budget=1000, window_timesteps=100), td.clone()) == pytest.approx([180.0])
    # K below t_last: no backward projection, the score is the last return
    assert score(RateReward(full_budget=300), td.clone()) == pytest.approx([60.0])
    # a falling curve projects downwards: slope -0.15, 0 + (-0.15)(600) = -90
    down = curves([(T_A, [60.0, 40.0, 30.0, 10.0, 0.0])])
    assert score(RateReward(full_budget=1000), down) == pytest.approx([-90.0])


def test_rate_window_widens_to_min_points():
    # t_last=1000, window [500, 1000] holds one point; widened to the last 2: slope (100-20)/900.
    td = curves([([0.0, 100.0, 1000.0], [0.0, 20.0, 100.0])])
    assert score(RateReward("slope"), td.clone()) == pytest.approx([80 / 900])
    # min_points=3 fits all three: Sxy = 102000 - 1100*120/3 = 58000, Sxx = 1010000 - 1100**2/3 = 1820000/3
    assert score(RateReward("slope", min_points=3), td.clone()) == pytest.approx([58000 * 3 / 1820000])


def test_rate_padding_failures_and_single_points():
    td = curves(
        [
            (T_A, R_A),  # full curve
            ([0.0, 100.0, 200.0], [5.0, 7.0, 8.0]),  # shorter; window t>=100: slope 0.01; 8 + 0.01*800 = 16
            ([], []),  # evaluation failed before its first point
            ([0.0], [3.0]),  # one point: slope 0, projection = the point
        ],
        length=6,
    )
    td["curve_return"][1, 0] = float("nan")  # a NaN point inside the mask is dropped: slope over (100,7),(200,8)
    out = RateReward(full_budget=1000, empty_score=-5.0)(td)["score"]
    assert out.shape == (4,) and out.dtype == torch.float32
    assert out.tolist() == pytest.approx([150.0, 16.0, -5.0, 3.0])
    assert RateReward("slope")(td.clone())["score"].tolist() == pytest.approx([0.15, 0.01, 0.0, 0.0])


def test_rate_slope_matches_numpy_polyfit_on_random_curves():
    g = torch.Generator().manual_seed(0)
    rows, expected = [], []
    for _ in range(20):
        n = int(torch.randint(3, 12, (1,), generator=g))
        t = torch.cumsum(torch.rand(n, generator=g) * 1000 + 1, 0)
        r = torch.randn(n, generator=g) * 50 + 0.1 * t
        rows.append((t.tolist(), r.tolist()))
        keep = t.numpy() >= 0.6 * t[-1].item()  # window = 0.4 of t_last
        if keep.sum() < 2:
            keep[-2:] = True
        expected.append(np.polyfit(t.numpy()[keep], r.numpy()[keep], 1)[0])
    got = RateReward("slope", window=0.4)(curves(rows, length=14))["score"]
    assert got.tolist() == pytest.approx(expected, rel=1e-4, abs=1e-6)


def test_rate_keys_batch_dims_and_composition():
    td = curves([(T_A, R_A)] * 6)
    td = TensorDict({k: v.reshape(2, 3, -1) for k, v in td.items()}, batch_size=[2, 3])
    chain = Compose(RateReward("slope", out_keys=["slope"]), RateReward(full_budget=1000))
    out = chain(td)
    assert out["slope"].shape == (2, 3) and torch.allclose(out["slope"], torch.tensor(0.15))
    assert torch.allclose(out["score"], torch.tensor(150.0))
    renamed = TensorDict(t=td["curve_timesteps"], r=td["curve_return"], m=td["curve_mask"], batch_size=[2, 3])
    rr = RateReward("final").set_keys(timesteps="t", returns="r", mask="m", score="s")
    assert rr.in_keys == ["t", "r", "m"] and torch.all(rr(renamed)["s"] == 60.0)
    with pytest.raises(ValueError, match="unknown names"):
        rr.set_keys(curve="x")


def test_rate_bad_input():
    with pytest.raises(ValueError, match="mode"):
        RateReward("fastest")
    with pytest.raises(ValueError, match="full_budget"):
        RateReward()
    with pytest.raises(ValueError, match="window"):
        RateReward("slope", window=1.5)
    with pytest.raises(ValueError, match="min_points"):
        RateReward("slope", min_points=1)
    with pytest.raises(ValueError, match="non-decreasing"):
        RateReward("slope")(curves([([0.0, 200.0, 100.0], [1.0, 2.0, 3.0])]))
    td = curves([(T_A, R_A)])
    td["curve_mask"] = td["curve_mask"].float()
    with pytest.raises(TypeError, match="bool"):
        RateReward("slope")(td)
    td = curves([(T_A, R_A)])
    td["curve_return"] = td["curve_return"][:, :3]
    with pytest.raises(ValueError, match="shape"):
        RateReward("slope")(td)
    with pytest.raises(ValueError, match="needs key"):
        RateReward("slope")(curves([(T_A, R_A)]).exclude("curve_mask"))


# -- budget rules ----------------------------------------------------------------------------
def three_link_design(space):
    d = space.initial_design()
    d = d.attach((), 0, length=0.2, size=0.04, gear=30.0, cost=1.0)
    d = d.attach((0,), 1, length=0.3, size=0.06, gear=60.0, cost=2.0)
    return d.attach((), 2, length=0.4, size=0.08, gear=90.0, cost=5.0)


def test_cost_coded_budget():
    space = DesignSpace()
    d = three_link_design(space)
    assert design_cost(d) == 8.0 and design_cost(space.initial_design()) == 0.0
    rule = CostCodedBudget(base=100_000, per_cost=10_000, space=space)
    assert rule(d) == 180_000 and isinstance(rule(d), int)
    assert rule(space.initial_design()) == 100_000
    assert rule.max_budget == 100_000 + 10_000 * 7 * 5  # 7 links of cost 5 at most
    assert CostCodedBudget(100_000, 10_000, granularity=4096)(d) == 44 * 4096  # 180000/4096 = 43.9 -> 44 batches
    capped = CostCodedBudget(100_000, 10_000, cap=150_000)
    assert capped(d) == 150_000 and capped.max_budget == 150_000
    assert CostCodedBudget(100_000, 10_000).max_budget is None
    shipped = pickle.loads(pickle.dumps(rule))  # rules travel to evaluation workers
    assert shipped(d) == 180_000 and shipped.max_budget == rule.max_budget


def test_per_node_and_fixed_budget():
    space = DesignSpace()
    d = three_link_design(space)
    rule = PerNodeBudget(per_node=50_000, base=50_000, space=space)
    assert rule(d) == 50_000 + 4 * 50_000 and rule.max_budget == 50_000 + 8 * 50_000
    fixed = FixedBudget(450_000)
    assert fixed(d) == fixed(space.initial_design()) == fixed.max_budget == 450_000


def test_budget_bad_input():
    with pytest.raises(TypeError, match="RobotDesign"):
        CostCodedBudget(1, 1)("not a design")
    with pytest.raises(ValueError, match="per_cost"):
        CostCodedBudget(100, -1)
    with pytest.raises(ValueError, match="granularity"):
        PerNodeBudget(10, granularity=0)
    with pytest.raises(ValueError, match="timesteps"):
        FixedBudget(0)


# -- CostPenalty -----------------------------------------------------------------------------
def test_cost_penalty_values_and_keys():
    rule = CostCodedBudget(base=100_000, per_cost=10_000, space=DesignSpace())  # max_budget 450000
    td = TensorDict(score=torch.tensor([150.0, 16.0]), timesteps=torch.tensor([180_000.0, 90_000.0]),
                    budget=torch.tensor([180_000.0, 180_000.0]), batch_size=[2])
    # C = [0.4, 0.2]; 150 - 50*0.4 = 130, 16 - 50*0.2 = 6
    assert CostPenalty(50, rule)(td.clone())["score"].tolist() == pytest.approx([130.0, 6.0])
    charged = CostPenalty(50, 450_000).set_keys(cost="budget")(td.clone())
    assert charged["score"].tolist() == pytest.approx([130.0, -4.0])
    kept = CostPenalty(50, rule, out_keys=["score_penalised"])(td.clone())
    assert kept["score"].tolist() == [150.0, 16.0] and kept["score_penalised"].tolist() == pytest.approx([130.0, 6.0])
    column = td.clone()
    column["timesteps"] = column["timesteps"].unsqueeze(-1)  # [B, 1] is read as [B]
    assert CostPenalty(50, rule)(column.clone())["score"].shape == (2,)
    column["score"] = column["score"].unsqueeze(-1)          # an output written over [B, 1] keeps that shape
    assert CostPenalty(50, rule)(column)["score"].flatten().tolist() == pytest.approx([130.0, 6.0])
    assert column["score"].shape == (2, 1)
    penalty = CostPenalty(50, rule, in_keys=["s", "budget"], out_keys=["p"])
    assert (penalty.in_keys, penalty.out_keys) == (["s", "budget"], ["p"])
    assert penalty.set_keys(cost=None).in_keys == ["s", "timesteps"]   # None restores the default
    assert penalty.tensor_keys.penalised_score == "p"
    with pytest.raises(ValueError, match=r"in_keys=\['score'\] must give 2 keys, for \['score', 'cost'\]"):
        CostPenalty(50, rule, in_keys=["score"])


def test_cost_penalty_bad_input():
    with pytest.raises(ValueError, match="max_budget"):
        CostPenalty(1.0, CostCodedBudget(1, 1))
    with pytest.raises(ValueError, match="weight"):
        CostPenalty(-1.0, 100)
    td = TensorDict(score=torch.zeros(2), timesteps=torch.zeros(2, 2), batch_size=[2])
    with pytest.raises(ValueError, match="shape"):
        CostPenalty(1.0, 100)(td)


# -- LogReward -------------------------------------------------------------------------------
def test_log_reward_kinds():
    td = TensorDict(score=torch.tensor([-2.0, 0.0, 3.0]), batch_size=[3])
    # the default is "linear" with no shift: R = max(score, 1e-6)
    assert LogReward()(td.clone())["log_reward"].tolist() == pytest.approx([math.log(1e-6)] * 2 + [math.log(3.0)])
    assert LogReward("exp", scale=0.5)(td.clone())["log_reward"].tolist() == pytest.approx([-1.0, 0.0, 1.5])
    # shift 2.5: R = [0.5, 2.5, 5.5]
    lin = LogReward("linear", shift=2.5)(td.clone())["log_reward"]
    assert lin.tolist() == pytest.approx([math.log(0.5), math.log(2.5), math.log(5.5)])
    # shift 1: R = [-1, 1, 4] -> the negative one is clamped to min_reward
    lin = LogReward("linear", shift=1.0, min_reward=1e-3)(td.clone())["log_reward"]
    assert lin.tolist() == pytest.approx([math.log(1e-3), 0.0, math.log(4.0)])
    # softplus(0) = log 2, so log R(0) = log log 2 = -0.366513
    soft = LogReward("softplus")(td.clone())["log_reward"]
    assert soft.tolist() == pytest.approx([math.log(math.log1p(math.exp(x))) for x in (-2.0, 0.0, 3.0)])
    assert soft[1].item() == pytest.approx(-0.3665129)
    far = TensorDict(score=torch.tensor([-1000.0]), batch_size=[1])
    assert LogReward("softplus", min_reward=1e-8)(far)["log_reward"].item() == pytest.approx(math.log(1e-8))


def test_log_reward_bad_input():
    with pytest.raises(ValueError, match="kind"):
        LogReward("sqrt")
    with pytest.raises(ValueError, match="min_reward"):
        LogReward("linear", min_reward=0.0)
    with pytest.raises(ValueError, match=r"rows \[1\]"):
        LogReward()(TensorDict(score=torch.tensor([1.0, float("nan")]), batch_size=[2]))


# -- BetaSchedule, temperature, RewardExponent -----------------------------------------------
def eq6(t, beta_init, d_v, d_s, d_d):
    gamma = 1 if t < d_d else 0  # Eq. 7
    return gamma * beta_init + (1 - gamma) * beta_init * (1 - d_v) ** ((t - d_d) / d_s)


def test_beta_schedule_matches_eq6_point_by_point():
    s = BetaSchedule(beta_init=2.0, decay=0.1, step_size=10, delay=50)
    ts = list(range(0, 301))
    assert [s.at(t) for t in ts] == pytest.approx([eq6(t, 2.0, 0.1, 10, 50) for t in ts], rel=1e-12)
    assert s(torch.tensor(ts)).tolist() == pytest.approx([eq6(t, 2.0, 0.1, 10, 50) for t in ts], rel=1e-12)
    # hand values: flat until d_d, then x0.9 every 10 iterations, continuous in between
    assert [s.at(t) for t in (0, 49, 50, 60, 70)] == pytest.approx([2.0, 2.0, 2.0, 1.8, 1.62])
    assert s.at(55) == pytest.approx(2 * math.sqrt(0.9))
    for t in range(0, 300):
        for args in ((1.0, 0.5, 1, 0), (3.0, 0.02, 4, 7)):
            assert BetaSchedule(*args).at(t) == pytest.approx(eq6(t, *args), rel=1e-12)


def test_beta_schedule_state_steps_and_checkpoint():
    s = BetaSchedule(2.0, 0.1, 10, 50)
    assert s.value == 2.0 and s.iteration == 0
    s.step(60)
    assert s.value == pytest.approx(1.8) and s.state_dict()["t"].item() == 60
    fresh = BetaSchedule(2.0, 0.1, 10, 50)
    fresh.load_state_dict(s.state_dict())
    assert fresh.iteration == 60 and fresh.value == pytest.approx(1.8)
    s.step()
    assert s.iteration == 61
    for bad in (dict(decay=1.0), dict(decay=-0.1), dict(step_size=0), dict(delay=-1), dict(beta_init=0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BetaSchedule(**{"beta_init": 1.0, "decay": 0.1, **bad})
    with pytest.raises(ValueError, match=">= 0"):
        s.at(-1)
    with pytest.raises(ValueError, match="step"):
        s.step(-2)


def test_scheduled_temperature_maps_beta_to_one_plus_beta():
    s = BetaSchedule(2.0, 0.1, 10, 50)
    temp = s.as_temperature()
    assert isinstance(temp, ScheduledTemperature) and temp.value == 3.0
    assert temp.at(60) == pytest.approx(2.8) and temp.at(10_000) == pytest.approx(1.0)
    temp.step(70)  # advances the shared schedule
    assert s.iteration == 70 and temp.value == pytest.approx(2.62)
    assert ScheduledTemperature(s, offset=0.5, scale=2.0).value == pytest.approx(0.5 + 2 * 1.62)
    with pytest.raises(ValueError, match="greedy"):
        ScheduledTemperature(s, offset=0.0, scale=0.0)


def test_make_temperature_reads_the_one_recipe_form():
    assert make_temperature(1.5) == 1.5 and isinstance(make_temperature(2), float)
    t = make_temperature({"schedule": {"beta_init": 1.0, "decay": 0.5, "step_size": 100, "delay": 0}, "offset": 1.0})
    assert isinstance(t, ScheduledTemperature) and t.value == 2.0 and t.at(100) == pytest.approx(1.5)
    with pytest.raises(ValueError, match=r"has no 'schedule'; write it as \{schedule:"):
        make_temperature({"beta_init": 1.0, "decay": 0.5, "step_size": 100, "delay": 0})   # the old flat form
    with pytest.raises(ValueError, match="temperature=0.0 is not allowed; allowed: temperature > 0"):
        make_temperature(0.0)
    with pytest.raises(TypeError, match="temperature must be a number or"):
        make_temperature("hot")


def test_reward_exponent_reads_the_schedule_at_call_time():
    s = BetaSchedule(2.0, 0.1, 10, 50).step(60)  # beta = 1.8
    td = TensorDict(log_reward=torch.tensor([1.0, -2.0]), batch_size=[2])
    assert RewardExponent(s)(td.clone())["log_reward"].tolist() == pytest.approx([1.8, -3.6])
    assert RewardExponent(s, invert=True)(td.clone())["log_reward"].tolist() == pytest.approx([1 / 1.8, -2 / 1.8])
    assert RewardExponent(0.5)(td.clone())["log_reward"].tolist() == pytest.approx([0.5, -1.0])
    exp = RewardExponent({"beta_init": 1.0, "decay": 0.5})
    assert exp(td.clone())["log_reward"].tolist() == [1.0, -2.0]
    exp.schedule.step(2)  # beta = 0.25
    assert exp(td.clone())["log_reward"].tolist() == pytest.approx([0.25, -0.5])
    assert exp.state_dict()["schedule.t"].item() == 2
    with pytest.raises(TypeError, match="beta"):
        RewardExponent("hot")


# -- the whole chain and the registry --------------------------------------------------------
def contract_batch():
    """The batch contract (docs/rewards.md): one row per terminal design; design 2 failed after 50 timesteps."""
    td = curves([(T_A, R_A), ([0.0, 100.0, 200.0], [5.0, 7.0, 8.0]), ([], [])], length=5)
    td["budget"] = torch.tensor([400.0, 400.0, 400.0])
    td["timesteps"] = torch.tensor([400.0, 200.0, 50.0])
    td["num_nodes"] = torch.tensor([4, 3, 5])
    td["cost_codes"] = torch.tensor([8.0, 3.0, 12.0])
    return td


def test_full_chain_on_the_contract_batch():
    s = BetaSchedule(2.0, 0.1, 10, 50)
    chain = Compose(RateReward(full_budget=1000), CostPenalty(50, 1000.0), LogReward("exp", scale=0.01),
                    RewardExponent(s))
    out = chain(contract_batch())
    # scores: 150 - 50*0.4 = 130; 16 - 50*0.2 = 6; failed: 0 - 50*0.05 = -2.5
    assert out["score"].tolist() == pytest.approx([130.0, 6.0, -2.5])
    assert out["log_reward"].tolist() == pytest.approx([2.6, 0.12, -0.05])  # 0.01 * score * beta(0) = 2
    assert chain.state_dict()["transforms.3.schedule.t"].item() == 0


def test_registry_builds_and_composes():
    assert {"rate", "cost_penalty", "log_reward", "reward_exponent"} <= set(available_rewards())
    assert isinstance(make_reward("rate", mode="final"), RateReward)
    chain = compose_rewards([
        {"name": "rate", "full_budget": 1000},
        {"name": "cost_penalty", "weight": 50, "reference": 1000},
        {"name": "log_reward", "kind": "exp", "scale": 0.01},
        {"name": "reward_exponent", "beta": {"beta_init": 2.0, "decay": 0.1, "step_size": 10, "delay": 50}},
    ])
    assert chain(contract_batch())["log_reward"].tolist() == pytest.approx([2.6, 0.12, -0.05])
    with pytest.raises(ValueError, match=r"^unknown reward component 'ratee'; available: cost_penalty, log_reward, "):
        make_reward("ratee")
    with pytest.raises(ValueError, match=r"reward component 'rate' got unknown parameters \['windw'\]; allowed: "):
        make_reward("rate", windw=0.5)
    with pytest.raises(TypeError, match="missing a required argument: 'weight'"):
        make_reward("cost_penalty")
    # budget rules and schedules are not reward transforms: they have their own homes
    with pytest.raises(ValueError, match="unknown reward component 'fixed'"):
        compose_rewards([{"name": "fixed", "timesteps": 10}])
    with pytest.raises(ValueError, match="unknown reward component 'temperature'"):
        make_reward("temperature", schedule={"beta_init": 1.0, "decay": 0.1})


def test_budget_rules_have_their_own_registry():
    assert {"cost_coded", "fixed", "per_node"} <= set(available_budgets())
    assert not set(available_budgets()) & set(available_rewards())
    assert make_budget("cost_coded", base=100, per_cost=10)(three_link_design(DesignSpace())) == 180
    assert make_budget("fixed", timesteps=64).max_budget == 64
    with pytest.raises(ValueError, match="^unknown budget rule 'rate'; available: cost_coded, fixed, per_node"):
        make_budget("rate")


def test_register_reward_adds_transforms_only(monkeypatch):
    monkeypatch.setattr(registry_module, "REWARDS", registry_module.REWARDS.copy())

    def factory(weight=1.0):
        return CostPenalty(weight, 1.0)

    register_reward("test_only_penalty", factory)
    assert "test_only_penalty" in available_rewards()
    assert make_reward("test_only_penalty", weight=2.0).weight == 2.0
    with pytest.raises(ValueError, match="already registered"):
        register_reward("test_only_penalty", lambda: None)
    with pytest.raises(TypeError, match="FixedBudget is not a Transform"):
        register_reward("a_budget", FixedBudget)
    register_reward("not_a_transform", lambda: 3)
    with pytest.raises(TypeError, match="returned int, not a Transform"):
        make_reward("not_a_transform")


def test_window_mean_is_the_mean_return_of_the_window():
    # Window: the last half of t_last = 400, so t >= 200: returns 30, 40, 60 -> 43.33; a one-point curve: itself.
    td = TensorDict(curve_timesteps=torch.tensor([[100.0, 200.0, 300.0, 400.0], [50.0, 0.0, 0.0, 0.0]]),
                    curve_return=torch.tensor([[10.0, 30.0, 40.0, 60.0], [7.0, 0.0, 0.0, 0.0]]),
                    curve_mask=torch.tensor([[True, True, True, True], [True, False, False, False]]), batch_size=[2])
    assert RateReward("window_mean", window=0.5)(td)["score"].tolist() == pytest.approx([130.0 / 3, 7.0])
