"""A model of a candidate's score over designs, with an uncertainty: what the active sampler learns from.

A co-design run evaluates a few hundred candidates, each for seconds of PPO; a model fitted on
every score so far costs milliseconds per design, so the generator can learn from it between
evaluations instead of from the handful of real rewards alone (:mod:`robonet.gflownet.active`).

Three parts, which compose:

* :class:`~robonet.gflownet.design_features.DesignFeaturiser`: a design as a fixed-length vector
  in named groups (global counts, one summary per leg, the legs sorted, the body's shape, ...;
  :mod:`robonet.gflownet.design_features`).
* :class:`RidgeLegSummaryModel`: ridge regression on the global counts and the per-leg summaries,
  its penalty and std from closed-form leave-one-out (the baseline to beat).
* :class:`GPScoreModel`: a Gaussian process on the slot-free groups (:data:`SUMMARY_GROUPS`), a
  linear kernel plus one RBF per group (additive), hyperparameters by marginal likelihood, fitted
  to the scores' normal scores (``target="rank"``) so that a few blown-up projections do not set
  the fit. Chosen by the cross-validation in ``studies/score_model_cv.py`` (docs/generator.md):
  it ranks held-out designs better than the ridge baseline on both quick runs' archives, its std
  is a posterior (it grows away from the data), and its leave-one-out predictions are closed-form,
  so the post-hoc std scale costs nothing. Fitting 150 designs takes about 0.3 s on one core.
  :class:`MLPEnsembleScoreModel` is kept for the comparison.

Every model standardises its inputs and targets, is deterministic under its seed, and rescales its
std after fitting so that held-out scores fall within μ ± 2σ about 95 % of the time
(:meth:`ScoreModel.fit`). Pure torch: the models are small enough that a library would add
weight, not speed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from robonet.envs.design import RobotDesign
from robonet.gflownet.design_features import SUMMARY_GROUPS, DesignFeaturiser

__all__ = ["SCORE_MODELS", "DesignFeaturiser", "GPScoreModel", "MLPEnsembleScoreModel", "RidgeLegSummaryModel",
           "ScoreModel", "make_score_model"]

TARGETS = ("standard", "rank")
"""What the models regress on: the standardised score, or its normal scores (``"rank"``)."""


class _NormalScores:
    """The scores' ranks as standard normal quantiles, z = Φ⁻¹((rank + ½) / n) (ties share their mean
    rank), and back: piecewise linear between the fitted (z, score) pairs, linear beyond them with the
    slope of the central 80 %, so a prediction past the best score so far is still ordered above it.
    On the way back the scores are clipped to Q1 − 3 IQR .. Q3 + 3 IQR: a blown-up score keeps its
    rank but does not set the scale of the predictions near it."""

    def __init__(self, y: torch.Tensor):
        n = len(y)
        order = y.argsort()
        rank = torch.empty(n, dtype=torch.float64)
        rank[order] = torch.arange(n, dtype=torch.float64)
        values, inverse = torch.unique(y, return_inverse=True)         # ties: the mean of their ranks
        mean_rank = torch.zeros(len(values), dtype=torch.float64).index_add_(0, inverse, rank)
        mean_rank /= torch.bincount(inverse, minlength=len(values)).double()
        normal = torch.distributions.Normal(0.0, 1.0)
        self.z = normal.icdf((mean_rank + 0.5) / n).double()            # increasing with values
        q1, q3 = torch.quantile(y.double(), torch.tensor([0.25, 0.75], dtype=torch.float64))
        self.y = values.double().clamp(float(q1 - 3 * (q3 - q1)), float(q3 + 3 * (q3 - q1)))
        self.forward = self.z[inverse]
        lo, hi = len(values) // 10, len(values) - 1 - len(values) // 10
        self._slope = ((self.y[hi] - self.y[lo]) / (self.z[hi] - self.z[lo]) if hi > lo
                       else torch.tensor(1.0, dtype=torch.float64))

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        z = z.double()
        if len(self.y) == 1:
            return self.y[0] + z
        i = torch.searchsorted(self.z, z).clamp(1, len(self.z) - 1)
        z0, z1, y0, y1 = self.z[i - 1], self.z[i], self.y[i - 1], self.y[i]
        inside = y0 + (y1 - y0) * (z - z0) / (z1 - z0).clamp(min=1e-12)
        below = self.y[0] + self._slope * (z - self.z[0])
        above = self.y[-1] + self._slope * (z - self.z[-1])
        return torch.where(z < self.z[0], below, torch.where(z > self.z[-1], above, inside))


class ScoreModel:
    """The shared part of the models: featurise, standardise, fit, calibrate, predict.

    :meth:`fit` standardises features (per column; constant columns are left at 0) and targets,
    fits the model (:meth:`_fit`), takes its held-out predictions on the training designs
    (:meth:`_held_out`: leave-one-out or out-of-bag) and sets :attr:`std_scale` so that
    ``|y − μ| ≤ 2σ`` holds for 95 % of them: a model that is over- or under-confident on data
    it has not seen is rescaled once, after fitting.

    Args:
        featuriser: turns designs into vectors; ``None`` makes a :class:`DesignFeaturiser` of the
            first fitted designs' space.
        groups: the featuriser's groups this model reads (``None``: all).
        seed: seeds whatever the model draws (bootstrap resamples, initial weights).
        calibrate: rescale the std from held-out predictions (``False``: the model's own std).
        target: ``"standard"`` (regress on the standardised score) or ``"rank"`` (on its normal
            scores, mapped back to score units for the mean and std; the calibration is done in
            score units either way).
    """

    def __init__(self, featuriser: DesignFeaturiser | None = None, *, groups: Sequence[str] | None = None,
                 seed: int = 0, calibrate: bool = True, target: str = "standard"):
        if target not in TARGETS:
            raise ValueError(f"unknown target {target!r}; allowed: {', '.join(TARGETS)}")
        self.featuriser, self.groups, self.seed, self.calibrate, self.target = featuriser, groups, seed, calibrate, target
        self.std_scale = 1.0
        self._fitted = False

    def features(self, designs: Sequence[RobotDesign]) -> torch.Tensor:
        if self.featuriser is None:
            self.featuriser = DesignFeaturiser(designs[0].space)
        x = self.featuriser(designs)
        if self.groups is None:
            return x
        unknown = [g for g in self.groups if g not in self.featuriser.groups]
        if unknown:
            raise ValueError(f"unknown feature groups {unknown}; allowed: {', '.join(self.featuriser.groups)}")
        return torch.cat([x[:, self.featuriser.groups[g]] for g in self.groups], 1)

    def group_slices(self) -> list[slice]:
        """The slices of the standardised input that belong to one group each (in :attr:`groups` order)."""
        names = self.groups if self.groups is not None else list(self.featuriser.groups)
        out, start = [], 0
        for g in names:
            s = self.featuriser.groups[g]
            out.append(slice(start, start + s.stop - s.start))
            start += s.stop - s.start
        return out

    def fit(self, designs: Sequence[RobotDesign], scores: Sequence[float] | torch.Tensor) -> ScoreModel:
        """Fit on ``designs`` and their ``scores``; returns the model (for chaining)."""
        y = torch.as_tensor(scores, dtype=torch.float64).reshape(-1)
        if len(designs) != y.shape[0]:
            raise ValueError(f"fit got {len(designs)} designs and {y.shape[0]} scores")
        if y.shape[0] < 3:
            raise ValueError(f"a score model needs at least 3 scored designs, got {y.shape[0]}")
        if not torch.isfinite(y).all():
            raise ValueError("scores must be finite (drop failed evaluations before fitting)")
        x = self.features(designs)
        self._x_mean, self._x_std = x.mean(0), x.std(0)
        self._x_std = torch.where(self._x_std > 1e-9, self._x_std, torch.ones_like(self._x_std))
        self._y_mean, self._y_std = y.mean(), y.std().clamp(min=1e-9)
        xs = (x - self._x_mean) / self._x_std
        if self.target == "rank":
            self._ranks = _NormalScores(y)
            ys = self._ranks.forward
        else:
            ys = (y - self._y_mean) / self._y_std
        generator = torch.Generator().manual_seed(self.seed)
        self._fit(xs, ys, generator)
        self.std_scale = 1.0
        if self.calibrate:
            mu, sd = self._to_scores(*self._held_out(xs, ys, generator))
            z = ((y - mu).abs() / sd.clamp(min=1e-9 * float(self._y_std)))
            self.std_scale = float(z.quantile(0.95) / 2.0) if z.numel() else 1.0
            self.std_scale = max(self.std_scale, 1e-3)
        self._fitted = True
        return self

    def _to_scores(self, mu: torch.Tensor, sd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's (mean, std) in the units of the score (before the std scale)."""
        if self.target == "rank":
            lo, hi = self._ranks.inverse(mu - sd), self._ranks.inverse(mu + sd)
            return self._ranks.inverse(mu), ((hi - lo) / 2).clamp(min=1e-6 * float(self._y_std))
        return mu * self._y_std + self._y_mean, sd * self._y_std

    def predict(self, designs: Sequence[RobotDesign]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, std)`` ``[len(designs)]`` (float32) of the score of each design: the std is that of
        a new evaluation's score (the model's uncertainty and the evaluations' noise), calibrated."""
        if not self._fitted:
            raise RuntimeError(f"{type(self).__name__}.predict before fit")
        if not designs:
            return torch.zeros(0), torch.zeros(0)
        xs = (self.features(designs) - self._x_mean) / self._x_std
        mu, sd = self._to_scores(*self._predict(xs))
        return mu.float(), (sd * self.std_scale).float()

    # -- what a model writes --------------------------------------------------------------------
    def _fit(self, x: torch.Tensor, y: torch.Tensor, generator: torch.Generator) -> None:
        raise NotImplementedError

    def _predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _held_out(self, x: torch.Tensor, y: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        """Predictions ``(mean, std)`` on each training point by a model that did not see it."""
        raise NotImplementedError


class RidgeLegSummaryModel(ScoreModel):
    """Bayesian ridge regression on the global counts and the per-leg summaries: the baseline.

    The penalty λ is the one of ``alphas`` with the smallest leave-one-out error (closed form via
    the hat matrix), the noise variance the leave-one-out mean squared error; the std is the
    posterior predictive one, σ²(1 + xᵀ(XᵀX + λI)⁻¹x).

    Args:
        alphas: the penalties tried.
        **kwargs: :class:`ScoreModel`'s (``groups`` defaults to global and legs).
    """

    def __init__(self, featuriser: DesignFeaturiser | None = None, *,
                 alphas: Sequence[float] = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0), **kwargs):
        kwargs.setdefault("groups", ("global", "legs"))
        super().__init__(featuriser, **kwargs)
        self.alphas = tuple(alphas)

    def _loo(self, x: torch.Tensor, y: torch.Tensor, alpha: float):
        xb = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], 1)
        reg = alpha * torch.eye(xb.shape[1], dtype=x.dtype)
        reg[-1, -1] = 1e-8                       # the intercept is not penalised
        inv = torch.linalg.inv(xb.T @ xb + reg)
        w = inv @ xb.T @ y
        hat = ((xb @ inv) * xb).sum(1)
        resid = (y - xb @ w) / (1 - hat).clamp(min=1e-6)
        return w, inv, resid, hat

    def _fit(self, x, y, generator):
        best = min(self.alphas, key=lambda a: float(self._loo(x, y, a)[2].pow(2).mean()))
        self.alpha = best
        self._w, self._inv, resid, self._hat = self._loo(x, y, best)
        self._noise = float(resid.pow(2).mean())
        self._resid = resid

    def _predict(self, x):
        xb = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], 1)
        var = self._noise * (1 + ((xb @ self._inv) * xb).sum(1))
        return xb @ self._w, var.sqrt()

    def _held_out(self, x, y, generator):
        mu = y - self._resid
        return mu, (self._noise * (1 + self._hat / (1 - self._hat).clamp(min=1e-6))).sqrt()


class GPScoreModel(ScoreModel):
    """A Gaussian process on the standardised features: RBFs over the feature groups, plus a linear
    kernel, plus noise; hyperparameters maximise the marginal likelihood (or, ``objective="loo"``,
    the leave-one-out log predictive density).

    ``kernel="additive"`` (default): k(x, x') = Σ_g s_g² exp(−|x_g − x'_g|² / (2 ℓ_g² d_g)) +
    c² x·x' / d + σ²δ; ``"product"``: one RBF s² exp(−Σ_g |x_g − x'_g|² / (2 ℓ_g² d_g)) instead of
    the sum. ``d_g`` is the group's width (so ℓ_g = 1 is one standard deviation per feature).
    By default it reads :data:`SUMMARY_GROUPS` and regresses on the normal scores of the scores
    (``groups``, ``target``: :class:`ScoreModel`). The linear part carries
    additive trends far from the data, the RBF the interactions; the std (of a new evaluation,
    σ² included) grows away from the data. Leave-one-out predictions are closed-form
    (Rasmussen & Williams, Eq. 5.12), which calibrates the std for free.

    Args:
        steps: Adam steps on the hyperparameters (in log space).
        lr: their learning rate.
        **kwargs: :class:`ScoreModel`'s.
    """

    def __init__(self, featuriser: DesignFeaturiser | None = None, *, steps: int = 80, lr: float = 0.08,
                 kernel: str = "additive", objective: str = "ml", **kwargs):
        if kernel not in ("product", "additive"):
            raise ValueError(f"unknown GP kernel {kernel!r}; allowed: product, additive")
        if objective not in ("ml", "loo"):
            raise ValueError(f"unknown GP objective {objective!r}; allowed: ml, loo")
        kwargs.setdefault("groups", SUMMARY_GROUPS)
        kwargs.setdefault("target", "rank")
        super().__init__(featuriser, **kwargs)
        self.steps, self.lr, self.kernel, self.objective = steps, lr, kernel, objective

    def _kernel(self, a: torch.Tensor, b: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        linear = torch.exp(2 * params["log_c"]) * (a @ b.T) / a.shape[1]
        if self.kernel == "additive":                   # one RBF per group, each with its own signal
            out = linear
            for s, log_l, log_s in zip(self.group_slices(), params["log_l"], params["log_sg"]):
                sq = torch.cdist(a[:, s], b[:, s]).pow(2) / (2 * (s.stop - s.start) * torch.exp(2 * log_l))
                out = out + torch.exp(2 * log_s) * torch.exp(-sq)
            return out
        sq = 0.0
        for s, log_l in zip(self.group_slices(), params["log_l"]):
            width = s.stop - s.start
            sq = sq + torch.cdist(a[:, s], b[:, s]).pow(2) / (2 * width * torch.exp(2 * log_l))
        return torch.exp(2 * params["log_s"]) * torch.exp(-sq) + linear

    def _prior_var(self, x: torch.Tensor) -> torch.Tensor:
        signal = (torch.exp(2 * self._params["log_sg"]).sum() if self.kernel == "additive"
                  else torch.exp(2 * self._params["log_s"]))
        return signal + torch.exp(2 * self._params["log_c"]) * (x * x).sum(1) / x.shape[1]

    def _nll(self, x, y, params):
        n = len(y)
        k = self._kernel(x, x, params) + (torch.exp(2 * params["log_noise"]) + 1e-6) * torch.eye(n, dtype=x.dtype)
        chol = torch.linalg.cholesky(k)
        alpha = torch.cholesky_solve(y[:, None], chol)
        return 0.5 * (y[:, None] * alpha).sum() + torch.log(torch.diagonal(chol)).sum(), chol, alpha

    def _fit(self, x, y, generator):
        groups = len(self.group_slices())
        params = {"log_l": torch.zeros(groups, dtype=x.dtype), "log_s": torch.tensor(0.0, dtype=x.dtype),
                  "log_c": torch.tensor(-0.5, dtype=x.dtype), "log_noise": torch.tensor(-1.0, dtype=x.dtype)}
        if self.kernel == "additive":
            del params["log_s"]
            params["log_sg"] = torch.full((groups,), -0.5 * math.log(groups), dtype=x.dtype)
        for p in params.values():
            p.requires_grad_(True)
        opt = torch.optim.Adam(params.values(), lr=self.lr)
        for _ in range(self.steps):
            opt.zero_grad()
            if self.objective == "loo":                 # minus the leave-one-out log predictive density
                _, chol, alpha = self._nll(x, y, params)
                inv_diag = torch.diagonal(torch.cholesky_inverse(chol))
                var = 1 / inv_diag
                loss = (0.5 * torch.log(var) + 0.5 * (alpha[:, 0] * var).pow(2) / var).mean()
            else:
                loss = self._nll(x, y, params)[0] / len(y)
            loss.backward()
            opt.step()
            with torch.no_grad():                # keep the noise and length scales in a sane range
                params["log_noise"].clamp_(math.log(1e-3), math.log(2.0))
                params["log_l"].clamp_(math.log(0.05), math.log(20.0))
        self._params = {k: v.detach() for k, v in params.items()}
        with torch.no_grad():
            _, self._chol, self._alpha = self._nll(x, y, self._params)
        self._x = x

    def _predict(self, x):
        with torch.no_grad():
            ks = self._kernel(x, self._x, self._params)
            mu = (ks @ self._alpha)[:, 0]
            v = torch.cholesky_solve(ks.T, self._chol)
            var = (self._prior_var(x) - (ks * v.T).sum(1)).clamp(min=0) + torch.exp(2 * self._params["log_noise"])
        return mu, var.sqrt()

    def _held_out(self, x, y, generator):
        inv_diag = torch.diagonal(torch.cholesky_inverse(self._chol))
        return y - self._alpha[:, 0] / inv_diag, (1 / inv_diag).sqrt()

    @property
    def hyperparameters(self) -> dict[str, list[float]]:
        """The fitted length scales, signal, linear and noise std (standardised units)."""
        return {k: torch.exp(v).reshape(-1).tolist() for k, v in self._params.items()}


class MLPEnsembleScoreModel(ScoreModel):
    """Bootstrapped small MLPs: the mean and spread of ``members`` networks, each on a resample.

    Each member (``hidden``-wide, two layers, SiLU) is trained full-batch with Adam and weight
    decay on a bootstrap resample of the data; the std adds the members' out-of-bag mean squared
    error as the noise of an evaluation. Held-out predictions for the calibration are out-of-bag:
    point i is predicted by the members whose resample left it out.

    Args:
        members: networks in the ensemble (>= 5 for a usable spread).
        hidden: their width.
        steps, lr, weight_decay: the optimiser's.
        **kwargs: :class:`ScoreModel`'s.
    """

    def __init__(self, featuriser: DesignFeaturiser | None = None, *, members: int = 5, hidden: int = 32,
                 steps: int = 150, lr: float = 1e-2, weight_decay: float = 1e-2, **kwargs):
        if members < 2:
            raise ValueError(f"an ensemble needs members >= 2, got {members!r}")
        super().__init__(featuriser, **kwargs)
        self.members, self.hidden, self.steps, self.lr, self.weight_decay = members, hidden, steps, lr, weight_decay

    def _fit(self, x, y, generator):
        n, d = x.shape
        xf, yf = x.float(), y.float()
        self._nets, self._bags = [], []
        torch_state = torch.get_rng_state()
        torch.manual_seed(int(torch.randint(2**31, (1,), generator=generator)))
        try:
            for _ in range(self.members):
                bag = torch.randint(n, (n,), generator=generator)
                net = torch.nn.Sequential(torch.nn.Linear(d, self.hidden), torch.nn.SiLU(),
                                          torch.nn.Linear(self.hidden, self.hidden), torch.nn.SiLU(),
                                          torch.nn.Linear(self.hidden, 1))
                opt = torch.optim.AdamW(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
                for _ in range(self.steps):
                    opt.zero_grad()
                    torch.nn.functional.mse_loss(net(xf[bag])[:, 0], yf[bag]).backward()
                    opt.step()
                self._nets.append(net.eval())
                self._bags.append(torch.zeros(n, dtype=torch.bool).index_fill_(0, bag, True))
        finally:
            torch.set_rng_state(torch_state)
        with torch.no_grad():
            preds = torch.stack([net(xf)[:, 0] for net in self._nets]).double()
        out = ~torch.stack(self._bags)
        count = out.sum(0)
        self._oob_mu = torch.where(count > 0, (preds * out).sum(0) / count.clamp(min=1), preds.mean(0))
        self._oob_sd = torch.where(count > 1, ((preds - self._oob_mu) ** 2 * out).sum(0).div((count - 1).clamp(min=1))
                                   .sqrt(), preds.std(0))
        self._noise = float((y - self._oob_mu).pow(2).mean())

    def _predict(self, x):
        with torch.no_grad():
            preds = torch.stack([net(x.float())[:, 0] for net in self._nets]).double()
        return preds.mean(0), (preds.var(0) + self._noise).sqrt()

    def _held_out(self, x, y, generator):
        return self._oob_mu, (self._oob_sd.pow(2) + self._noise).sqrt()


SCORE_MODELS = {"gp": GPScoreModel, "ridge": RidgeLegSummaryModel, "mlp": MLPEnsembleScoreModel}
"""The models by name (``make_score_model``)."""


def make_score_model(name: str, **kwargs) -> ScoreModel:
    """The model called ``name`` (one of :data:`SCORE_MODELS`); a bad name is one line listing the allowed ones."""
    if name not in SCORE_MODELS:
        raise ValueError(f"unknown score model {name!r}; allowed: {', '.join(SCORE_MODELS)}")
    return SCORE_MODELS[name](**kwargs)
