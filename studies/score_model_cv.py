"""How well do the score models predict a co-design run's candidate scores? k-fold cross-validation on its archive.

A quick co-design run (``robonet run recipes/{flat,incline}.yaml --profile quick``) writes every
candidate's evaluation to ``archive.sqlite``. This reads the run's own rows (run id ``seed<seed>``,
in the order they were committed), scores them with the run's reward stack as the run did (the
resolved ``config.yaml``'s rewards over :func:`robonet.codesign.results_batch`, in batches of the
generator's batch size, the cost penalty normalised by the run's budget rule), keeps each distinct
design once (the mean of its scores) and runs k-fold cross-validation of each score model of
:mod:`robonet.gflownet.score_model`: Spearman's ρ of the held-out predictions (pooled over the
folds) against the held-out scores, the coverage of μ ± 2σ, and the mean fit time.

Usage::

    python studies/score_model_cv.py --runs runs/flat-quick/seed0 runs/incline-quick/seed0
    python studies/score_model_cv.py --runs ... --seeds 0 1 2 --models ridge gp ridge-summary-rank ...

``--models`` takes the names of :data:`VARIANTS` (the recipes' ``ridge``, ``gp``, ``mlp`` and the
variants tried when choosing the default); ``--seeds`` repeats the CV with other folds and model
seeds and reports the mean ρ and each one.

An archive still being written is read as it stands (the rows committed so far); the report
says how many designs it held.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import torch

from robonet.core import config as cfg
from robonet.envs.design import RobotDesign
from robonet.evaluation import DesignArchive
from robonet.experiments.scoring import results_batch
from robonet.gflownet.score_model import GPScoreModel, MLPEnsembleScoreModel, RidgeLegSummaryModel, make_score_model
from robonet.rewards import compose_rewards


def reward_stack(config):
    """A run's reward transforms as the run composed them (the cost penalty normalised by its budget
    rule), and its design space."""
    from robonet.experiments.recipe import budget_rule_of, design_space, reward_specs

    space = design_space(config.space)
    return compose_rewards(reward_specs(config.rewards, budget_rule_of(config.budget, space))), space


def scored_designs(run_dir: Path) -> tuple[list[RobotDesign], torch.Tensor]:
    """The run's distinct candidate designs and their scores (mean over repeats), as the run computed them."""
    config = cfg.resolve(run_dir / "config.yaml")
    reward, space = reward_stack(config)
    with DesignArchive(run_dir / "archive.sqlite") as archive:
        rows = archive.results(run_id=f"seed{config.seed}")
    B = config.generator.batch_size
    scores: dict[str, list[float]] = {}
    designs: dict[str, RobotDesign] = {}
    for start in range(0, len(rows), B):
        batch = rows[start:start + B]
        ds = [RobotDesign.from_json(r.design_json, space) for r in batch]
        out = reward(results_batch(ds, batch, [r.budget for r in batch]))
        for d, r, s in zip(ds, batch, out["score"].tolist()):
            if r.ok and math.isfinite(s):
                scores.setdefault(d.key, []).append(s)
                designs[d.key] = d
    keys = list(designs)
    return [designs[k] for k in keys], torch.tensor([statistics.fmean(scores[k]) for k in keys], dtype=torch.float64)


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra, rb = a.argsort().argsort().double(), b.argsort().argsort().double()
    return float(torch.corrcoef(torch.stack([ra, rb]))[0, 1])


_OLD = ("global", "legs", "balance", "options", "slots")     # the featuriser's groups before the slot-free ones
_SUMMARY = ("global", "sorted_legs", "shape", "leg_count")
VARIANTS = {
    # the three names recipes use, as make_score_model builds them
    "ridge": lambda seed: make_score_model("ridge", seed=seed),
    "gp": lambda seed: make_score_model("gp", seed=seed),
    "mlp": lambda seed: make_score_model("mlp", seed=seed),
    # the variants tried on the way to the gp default (docs/generator.md)
    "ridge-rank": lambda seed: RidgeLegSummaryModel(seed=seed, target="rank"),
    "ridge-summary": lambda seed: RidgeLegSummaryModel(seed=seed, groups=_SUMMARY[:3]),
    "ridge-summary-rank": lambda seed: RidgeLegSummaryModel(seed=seed, groups=_SUMMARY[:3], target="rank"),
    "ridge-summary-count-rank": lambda seed: RidgeLegSummaryModel(seed=seed, groups=_SUMMARY, target="rank"),
    "ridge-summary-options-rank": lambda seed: RidgeLegSummaryModel(seed=seed, groups=(*_SUMMARY, "options"),
                                                                     target="rank"),
    "gp-old": lambda seed: GPScoreModel(seed=seed, groups=_OLD, target="standard", kernel="product"),
    "gp-old-rank": lambda seed: GPScoreModel(seed=seed, groups=_OLD, target="rank", kernel="product"),
    "gp-summary-product": lambda seed: GPScoreModel(seed=seed, target="standard", kernel="product"),
    "gp-summary-product-rank": lambda seed: GPScoreModel(seed=seed, kernel="product"),
    "gp-summary-loo": lambda seed: GPScoreModel(seed=seed, objective="loo"),
    "gp-all-additive-rank": lambda seed: GPScoreModel(seed=seed, groups=None),
    "gp-summary-options": lambda seed: GPScoreModel(seed=seed, groups=(*_SUMMARY, "options")),
    "mlp-rank": lambda seed: MLPEnsembleScoreModel(seed=seed, target="rank"),
    "mlp-summary-rank": lambda seed: MLPEnsembleScoreModel(seed=seed, groups=_SUMMARY, target="rank"),
}
"""Named configurations for ``--variants`` (each ``seed -> ScoreModel``)."""


def cross_validate(designs, scores, name: str, folds: int, seed: int) -> dict[str, float]:
    """k-fold CV of the model ``name`` (a :data:`VARIANTS` name or a ``make_score_model`` one); the folds
    are a random permutation under ``seed``, design i in fold ``position(i) mod folds``."""
    order = torch.randperm(len(designs), generator=torch.Generator().manual_seed(seed))
    mean, std = torch.zeros(len(designs), dtype=torch.float64), torch.zeros(len(designs), dtype=torch.float64)
    fit_s = []
    for k in range(folds):
        test = order[k::folds]
        held = set(test.tolist())
        train = torch.tensor([i for i in order.tolist() if i not in held])
        model = VARIANTS[name](seed) if name in VARIANTS else make_score_model(name, seed=seed)
        start = time.perf_counter()
        model.fit([designs[i] for i in train], scores[train])
        fit_s.append(time.perf_counter() - start)
        mu, sd = model.predict([designs[i] for i in test])
        mean[test], std[test] = mu.double(), sd.double()
    return {"rho": spearman(mean, scores), "coverage": float(((scores - mean).abs() <= 2 * std).double().mean()),
            "fit_s": statistics.fmean(fit_s)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", type=Path, required=True, help="co-design run directories")
    parser.add_argument("--models", nargs="+", default=["ridge", "gp", "mlp"], choices=list(VARIANTS),
                        help="models or variants (VARIANTS) to cross-validate")
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0],
                        help="seeds of the folds and the models; with several, the mean over them and each ρ")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| run | designs | model | Spearman ρ | μ ± 2σ coverage | fit s |")
    print("|---|---:|---|---:|---:|---:|")
    for run in args.runs:
        designs, scores = scored_designs(run)
        if len(designs) < 2 * args.folds:
            print(f"| {run.name} | {len(designs)} | (too few designs for {args.folds} folds) | | | |")
            continue
        for name in args.models:
            rs = [cross_validate(designs, scores, name, args.folds, seed) for seed in args.seeds]
            rho = f"{statistics.fmean(r['rho'] for r in rs):.3f}"
            if len(rs) > 1:
                rho += " (" + ", ".join(f"{r['rho']:.2f}" for r in rs) + ")"
            coverage = statistics.fmean(r["coverage"] for r in rs)
            fit_s = statistics.fmean(r["fit_s"] for r in rs)
            print(f"| {run.name} | {len(designs)} | {name} | {rho} | {coverage:.0%} | {fit_s:.2f} |", flush=True)


if __name__ == "__main__":
    main()
