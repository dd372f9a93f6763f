"""The score models: they rank an additive score, their std grows away from the data and is calibrated,
they are deterministic, and the acquisitions have their closed-form values."""

import math

import pytest
import torch

from robonet.envs.design import DesignSpace
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.acquisition import expected_improvement, upper_confidence_bound
from robonet.gflownet.exactness import additive
from robonet.gflownet.score_model import (
    DesignFeaturiser,
    GPScoreModel,
    MLPEnsembleScoreModel,
    RidgeLegSummaryModel,
    make_score_model,
)


def spearman(a, b):
    ra, rb = a.argsort().argsort().double(), b.argsort().argsort().double()
    return float(torch.corrcoef(torch.stack([ra, rb]))[0, 1])


@pytest.fixture(scope="module")
def data():
    """250 uniform designs of the recipes' default space (625 options per link) with a noisy additive score."""
    space = DesignSpace(max_nodes=6)
    env = DesignEnv(space, batch_size=250, seed=3)
    designs = env.terminal_designs(env.grow(None))
    true = torch.tensor([additive(d) for d in designs], dtype=torch.float64)
    noisy = true + 0.2 * true.std() * torch.randn(len(true), generator=torch.Generator().manual_seed(0),
                                                  dtype=torch.float64)
    return designs, true, noisy


def test_featuriser_groups_and_legs():
    space = DesignSpace(max_nodes=6)
    f = DesignFeaturiser(space)
    d = space.initial_design().attach((), 0, length=0.6, size=0.04, gear=30, cost=1)
    d = d.attach((0,), 1, length=0.2, size=0.12, gear=150, cost=5)
    x = f([d])[0]
    assert x.shape[0] == f.dim == f.groups["slots"].stop
    legs = x[f.groups["legs"]].reshape(4, 6)
    assert legs[0].tolist() == pytest.approx([2, 0.8, 0.8, 0.08, 90.0, 6.0])   # links, reach, length, size, gear, cost
    assert legs[1:].abs().sum() == 0
    assert x[f.groups["global"]][:2].tolist() == [2, 6.0]                        # links, total cost
    assert x[f.groups["balance"]][0] == pytest.approx(math.sqrt(0.75))           # std of [2, 0, 0, 0]


@pytest.mark.parametrize("model, rho", [(GPScoreModel, 0.93), (RidgeLegSummaryModel, 0.9)])
def test_ranks_an_additive_score(data, model, rho):
    designs, true, noisy = data
    m = model(seed=0).fit(designs[:150], noisy[:150])
    mean, std = m.predict(designs[150:])
    assert spearman(mean.double(), true[150:]) > rho
    covered = ((noisy[150:] - mean.double()).abs() <= 2 * std.double()).float().mean()
    assert 0.85 <= covered <= 1.0


def test_std_grows_away_from_the_data(data):
    designs, _, _ = data
    small = []
    for d in designs[:80]:                         # the designs cut back to their first two links
        while d.num_nodes > 3:
            d = d.remove(d.removable_leaves()[-1])
        small.append(d)
    scores = [additive(d) for d in small]
    m = GPScoreModel().fit(small, scores)
    assert m.predict(designs[100:140])[1].mean() > 1.5 * m.predict(small[:40])[1].mean()


def test_deterministic_and_mlp_ensemble(data):
    designs, _, noisy = data
    a = MLPEnsembleScoreModel(seed=4, members=5, steps=60).fit(designs[:60], noisy[:60]).predict(designs[60:80])
    b = MLPEnsembleScoreModel(seed=4, members=5, steps=60).fit(designs[:60], noisy[:60]).predict(designs[60:80])
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and (a[1] > 0).all()
    g = GPScoreModel().fit(designs[:60], noisy[:60]).predict(designs[60:80])
    assert torch.equal(g[0], GPScoreModel().fit(designs[:60], noisy[:60]).predict(designs[60:80])[0])


def test_bad_inputs_are_one_line():
    with pytest.raises(ValueError, match="unknown score model 'svm'; allowed: gp, ridge, mlp"):
        make_score_model("svm")
    space = DesignSpace(max_nodes=3)
    d = [space.initial_design()] * 4
    with pytest.raises(ValueError, match="4 designs and 3 scores"):
        GPScoreModel().fit(d, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="unknown feature groups"):
        RidgeLegSummaryModel(groups=("legs", "wings")).fit(d, [1.0, 2.0, 3.0, 4.0])


def test_acquisitions_closed_form():
    mean, std = torch.tensor([1.0, 2.0, 0.0]), torch.tensor([0.5, 0.0, 1.0])
    assert upper_confidence_bound(mean, std, kappa=2.0).tolist() == [2.0, 2.0, 2.0]
    ei = expected_improvement(mean, std, best=1.0)
    # at μ = best: σ φ(0); with σ = 0: max(μ − best, 0); at μ = best − σ: σ(φ(1) − Φ(−1)·1)
    phi = lambda z: math.exp(-z * z / 2) / math.sqrt(2 * math.pi)   # noqa: E731
    cdf = lambda z: 0.5 * (1 + math.erf(z / math.sqrt(2)))           # noqa: E731
    assert ei.tolist() == pytest.approx([0.5 * phi(0), 1.0, -1 * cdf(-1) + phi(-1)], rel=1e-5)
    with pytest.raises(ValueError, match="kappa must be >= 0, got -1"):
        upper_confidence_bound(mean, std, kappa=-1)
