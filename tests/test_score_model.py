"""The score models: they rank an additive score, their std grows away from the data and is calibrated,
they are deterministic, and the acquisitions have their closed-form values."""

import math

import pytest
import torch

from robonet.envs.design import DesignSpace
from robonet.envs.design_env import DesignEnv
from robonet.gflownet.acquisition import expected_improvement, upper_confidence_bound
from robonet.gflownet.design_features import DesignFeaturiser
from robonet.gflownet.exactness import additive
from robonet.gflownet.score_model import (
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
    assert x.shape[0] == f.dim == list(f.groups.values())[-1].stop
    legs = x[f.groups["legs"]].reshape(4, 6)
    assert legs[0].tolist() == pytest.approx([2, 0.8, 0.8, 0.08, 90.0, 6.0])   # links, reach, length, size, gear, cost
    assert legs[1:].abs().sum() == 0
    assert x[f.groups["global"]][:2].tolist() == [2, 6.0]                        # links, total cost
    assert x[f.groups["balance"]][0] == pytest.approx(math.sqrt(0.75))           # std of [2, 0, 0, 0]
    # total reach, max, min (over present legs), spread, most and fewest links, leaves per leg
    assert x[f.groups["shape"]].tolist() == pytest.approx([0.8, 0.8, 0.8, 0.0, 2, 2, 1.0])
    assert x[f.groups["leg_count"]].tolist() == [0, 1, 0, 0, 0]                 # one leg


def test_slot_free_groups_ignore_which_slot_a_leg_is_on():
    space = DesignSpace(max_nodes=6)
    f = DesignFeaturiser(space)
    a = space.initial_design().attach((), 0, length=0.6, size=0.04, gear=30, cost=1)
    a = a.attach((), 2, length=0.2, size=0.12, gear=150, cost=5).attach((0,), 1, length=0.3, size=0.06, gear=60, cost=2)
    b = space.initial_design().attach((), 3, length=0.6, size=0.04, gear=30, cost=1)
    b = b.attach((), 1, length=0.2, size=0.12, gear=150, cost=5).attach((3,), 1, length=0.3, size=0.06, gear=60, cost=2)
    xa, xb = f([a, b])
    assert not torch.equal(xa[f.groups["legs"]], xb[f.groups["legs"]])
    for g in ("global", "sorted_legs", "shape", "leg_count"):
        assert torch.allclose(xa[f.groups[g]], xb[f.groups[g]], rtol=1e-12, atol=1e-12), g
    legs = xa[f.groups["sorted_legs"]].reshape(4, 6)
    assert legs[:, 0].tolist() == [2, 1, 0, 0] and legs[0, 1] == pytest.approx(0.9)   # longest leg first
    m = GPScoreModel().fit([a, b, space.initial_design()], [1.0, 3.0, 0.0])
    mean, std = m.predict([a, b])
    assert mean[0] == pytest.approx(float(mean[1]), rel=1e-5) and std[0] == pytest.approx(float(std[1]), rel=1e-5)


def test_rank_target_is_robust_to_an_outlier(data):
    """One blown-up score (1000 σ) wrecks a least-squares fit on the raw score, not on its normal scores."""
    designs, true, noisy = data
    y = noisy[:150].clone()
    y[int(y.argmax())] = 1000 * float(y.std())
    raw = RidgeLegSummaryModel(target="standard").fit(designs[:150], y).predict(designs[150:])[0]
    rank = RidgeLegSummaryModel(target="rank").fit(designs[:150], y).predict(designs[150:])[0]
    assert spearman(rank.double(), true[150:]) > 0.85 > spearman(raw.double(), true[150:])
    m = GPScoreModel().fit(designs[:150], y)
    mean, std = m.predict(designs[150:])
    assert spearman(mean.double(), true[150:]) > 0.85
    assert torch.isfinite(std).all() and (std > 0).all()
    assert mean.max() < float(y.max())       # the outlier does not drag the predictions up to it


@pytest.mark.parametrize("model, rho", [(GPScoreModel, 0.9), (RidgeLegSummaryModel, 0.9),
                                        (lambda seed: GPScoreModel(seed=seed, groups=None, target="standard",
                                                                   kernel="product"), 0.93)])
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
    with pytest.raises(ValueError, match="unknown target 'log'; allowed: standard, rank"):
        GPScoreModel(target="log")
    with pytest.raises(ValueError, match="unknown GP kernel 'rq'; allowed: product, additive"):
        GPScoreModel(kernel="rq")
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
