"""The final stage: which designs the search found, and how good each one is.

Three steps, each callable on its own (on a finished run's record too):

1. :meth:`FinalStage.choose` — the finalists. By default the top ``finalists`` designs by score of
   **every** candidate the run scored; with ``candidates="batch"``, Algorithm 1's fresh on-policy
   batch. When there are more finalists than ``top_k``, they get a **second look**, one rung of
   successive halving (η = finalists / top_k; Li et al., JMLR 2018), at one of two fidelities:
   ``second_look="seed"`` trains each again at its candidate budget with another seed and ranks
   them by the mean of their two scores, and the ``top_k`` best go on; ``second_look="full"``
   makes the look a K-training itself (step 2), the longest fidelity there is: every finalist is
   trained for K and the ``top_k`` by that return are measured. With ``rank_by="model"`` a score
   model fitted on every scored candidate (:mod:`robonet.gflownet.score_model`) ranks them instead
   of their own noisy scores (refitted with the seed look's scores): its mean pools the
   evaluations of similar designs, so one lucky score does not make a finalist. With
   ``distinct=d`` the finalists differ pairwise in at least ``d`` links: a candidate within
   ``d - 1`` links of a better-ranked finalist is passed over, so that a sampler which evaluates
   many variants of one design (the active sampler does) does not spend every K-training on them.
2. :meth:`FinalStage.train` — the K-trainings: each chosen design is trained for K with its
   selection seed (these returns rank them: ``best``) and ``quality_seeds`` more times with other
   seeds; the best-so-far designs of the sample-efficiency points are trained with them, all in
   one call to the pool so that no worker waits. With ``second_look="full"`` the selection
   trainings of every finalist (and the points') are queued first; the quality trainings of the
   ``top_k`` they rank best join the same call the moment the last selection return is in.
3. :meth:`FinalStage.account` — the summary: ``best`` (ranked by the selection trainings), each
   design's **quality** (mean ± s.e. of return and distance over its quality trainings, which
   choose nothing, so they measure the design rather than the luck of one training), the
   timesteps of each part apart, and how busy the workers were.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robonet.core.stats import mean_se
from robonet.envs.design import RobotDesign
from robonet.evaluation import DesignArchive, EvaluationPool, EvaluationResult, FollowUp
from robonet.experiments.scoring import CandidateScorer, SearchRecord, design_seed
from robonet.gflownet.score_model import SCORE_MODELS, make_score_model

#: The seed offsets of the final stage's trainings, apart from the candidates' (run seed + 0).
SECOND_LOOK_SEED, QUALITY_SEED, EFFICIENCY_SEED = 1, 1000, 2000
#: How the final stage ranks candidates: by their own scores, or by a score model's mean.
RANKINGS = ("score", "model")
#: The second look's fidelity: another seed at the candidate budget, or a K-training.
SECOND_LOOKS = ("seed", "full")


@dataclass
class Finalist:
    """A design the final stage trains: where it came from and what the search scored it."""

    design: RobotDesign
    score: float                       # its candidate score (the mean of two with a second look)
    candidate: dict[str, Any] = field(default_factory=dict)   # its SearchRecord entry, or the final batch's figures
    second_score: float | None = None  # the second look's score
    model_mean: float | None = None    # the score model's mean for it (rank_by="model"), after the last rung


@dataclass
class FinalTrainings:
    """What :meth:`FinalStage.train` trained: per finalist its selection training and its quality trainings
    (none for a finalist that ``second_look="full"`` did not choose)."""

    selection: list[EvaluationResult]
    quality: list[list[EvaluationResult]]
    efficiency: list[dict[str, Any]]   # per sample-efficiency point: the fraction, the design, its trainings
    wall_s: float = 0.0
    busy_s: float = 0.0                # evaluation wall time summed over the trainings done now (not served)
    chosen: list[int] = field(default_factory=list)   # the finalists measured (quality trainings), best first


def _selected(finalists: int, top_k: int, second_look: str) -> int:
    """How many designs get a selection K-training: every finalist with a full second look, else the top-k."""
    return max(finalists, top_k) if second_look == "full" else top_k


def planned_trainings(top_k: int, quality_seeds: int, efficiency_points: Sequence[float], *,
                      finalists: int = 0, second_look: str = "seed") -> int:
    """The K-trainings a final stage runs: each selected design once to rank it (the top-k, or every
    finalist with ``second_look="full"``), each top-k design ``quality_seeds`` times to measure it, and
    the quality trainings of the best-so-far design at each efficiency point."""
    return (_selected(finalists, top_k, second_look) + top_k * quality_seeds
            + len(efficiency_points) * max(1, quality_seeds))


def timesteps_at_most(*, candidate_cap: int, batch_size: int, candidates: str, finalists: int, top_k: int,
                      quality_seeds: int, budget: int, finetune: bool = False, second_look: str = "seed") -> int:
    """The most a final stage can charge to the run's total, for candidates of at most ``candidate_cap``
    timesteps: Algorithm 1's fresh batch of ``batch_size`` (``candidates: batch``), the seed look of
    the ``finalists`` at the cap, the selection K-trainings of ``budget`` (the top-k, or every finalist
    with a full second look), ``top_k`` × ``quality_seeds`` quality trainings, and with ``finetune``
    the shared policy's fine-tune of each top-k design for K (the efficiency points are charged to
    nobody)."""
    fresh = batch_size * candidate_cap if candidates == "batch" else 0
    second = finalists * candidate_cap if finalists > top_k and second_look == "seed" else 0
    selected = _selected(finalists, top_k, second_look)
    return fresh + second + (selected + top_k * (quality_seeds + int(finetune))) * budget


def distinct_finalists(ranked: Sequence[Finalist], distinct: int, count: int) -> list[Finalist]:
    """The first ``count`` of ``ranked`` that differ in at least ``distinct`` links from every one
    taken before them (greedy, best first); ``distinct <= 1`` takes the first ``count`` as they are."""
    if distinct <= 1:
        return list(ranked[:count])
    taken: list[Finalist] = []
    for f in ranked:
        if all(f.design.links_differing(t.design) >= distinct for t in taken):
            taken.append(f)
            if len(taken) == count:
                break
    return taken


def _finite_return(result: EvaluationResult) -> float:
    """A K-training's return for ranking: a failed or non-finite one ranks last."""
    return result.final_return if result.ok and math.isfinite(result.final_return) else -math.inf


def quality_of(results: Sequence[EvaluationResult]) -> dict[str, Any]:
    """Mean ± s.e. of return and distance over independent K-trainings of one design (failed ones excluded)."""
    ok = [r for r in results if r.ok and math.isfinite(r.final_return)]
    if not ok:
        return {"seeds": 0, "return_mean": None, "return_se": None, "distance_mean": None, "distance_se": None,
                "returns": [], "distances": []}
    (rm, rs), (dm, ds) = mean_se([r.final_return for r in ok]), mean_se([r.final_distance for r in ok])

    def finite(x: float) -> float | None:
        return x if math.isfinite(x) else None

    return {"seeds": len(ok), "return_mean": rm, "return_se": finite(rs), "distance_mean": dm, "distance_se": finite(ds),
            "returns": [r.final_return for r in ok], "distances": [r.final_distance for r in ok]}


class FinalStage:
    """Chooses the finalists, trains them for K (with the quality trainings) and accounts for it.

    Args:
        scorer: the candidates' scorer (the second look scores through it, at the candidate budgets).
        pool: trains for K and saves the policies (its archive holds only these trainings).
        budget: K, the full training budget (0: report the finalists as scored, train nothing).
        top_k: how many designs are measured (trained for K, and ``quality_seeds`` times more).
        finalists: how many of the best-scored get a second look before the ``top_k`` are chosen
            (``<= top_k``: no second look).
        second_look: ``seed`` (another seed at the candidate budget; the ``top_k`` by the mean of
            two scores are trained for K) or ``full`` (every finalist trained for K; the ``top_k`` by
            that return are measured).
        quality_seeds: K-trainings with other seeds per chosen design, for its quality (0: none).
        candidates: ``search`` (every candidate the run scored) or ``batch`` (Algorithm 1's final
            on-policy batch only).
        efficiency_points: fractions of the candidate timesteps at which the best-so-far design's
            quality is also measured (for the sample-efficiency figure; charged to nobody).
        archive: the candidates' archive: the second look's evaluations are committed to it under
            their own run id (``<run id>-second-look``), so that each part's timesteps are counted apart.
        rank_by: ``score`` (each candidate's own score, the mean of two after the second look) or
            ``model`` (the mean of ``model``, fitted on every scored candidate and the second looks).
        model: the score model's name (:data:`~robonet.gflownet.score_model.SCORE_MODELS`).
        distinct: the fewest links (:meth:`~robonet.envs.design.RobotDesign.links_differing`) in
            which any two finalists differ (0 or 1: any two distinct designs). Within the best
            ten of a search the candidate score barely ranks the K-returns, so the K-trainings
            are better spread over several designs than over ten variants of one.
    """

    def __init__(self, scorer: CandidateScorer, pool: EvaluationPool | None, *, budget: int, top_k: int = 3,
                 finalists: int = 9, quality_seeds: int = 3, candidates: str = "search",
                 efficiency_points: Sequence[float] = (), archive: DesignArchive | None = None,
                 rank_by: str = "score", model: str = "gp", second_look: str = "seed", distinct: int = 0):
        if candidates not in ("batch", "search"):
            raise ValueError(f"final candidates must be 'batch' or 'search', got {candidates!r}")
        if rank_by not in RANKINGS:
            raise ValueError(f"final rank_by must be one of {', '.join(RANKINGS)}, got {rank_by!r}")
        if model not in SCORE_MODELS:
            raise ValueError(f"final model must be one of {', '.join(SCORE_MODELS)}, got {model!r}")
        if second_look not in SECOND_LOOKS:
            raise ValueError(f"final second_look must be one of {', '.join(SECOND_LOOKS)}, got {second_look!r}")
        if isinstance(distinct, bool) or not isinstance(distinct, int) or distinct < 0:
            raise ValueError(f"final distinct must be an int >= 0 (links in which finalists differ), got {distinct!r}")
        self.rank_by, self.model, self.second_look, self.distinct = rank_by, model, second_look, distinct
        bad = [p for p in efficiency_points if not 0 < p < 1]
        if bad:
            raise ValueError(f"efficiency_points must lie in (0, 1), got {bad}")
        self.scorer, self.pool, self.budget, self.top_k = scorer, pool, budget, top_k
        self.finalists, self.quality_seeds, self.candidates = finalists, quality_seeds, candidates
        self.efficiency_points, self.archive = list(efficiency_points), archive

    @property
    def second_look_run_id(self) -> str:
        return f"{self.archive.run_id}-second-look" if self.archive is not None else "second-look"

    @property
    def trains(self) -> bool:
        return self.pool is not None and self.budget > 0

    def trainings_planned(self) -> int:
        """How many K-trainings :meth:`train` runs (for the plan line)."""
        return planned_trainings(self.top_k, self.quality_seeds, self.efficiency_points, finalists=self.finalists,
                                 second_look=self.second_look) if self.trains else 0

    # -- 1. choose ---------------------------------------------------------------------------
    def choose(self, record: SearchRecord, final_batch: Any = None) -> list[Finalist]:
        """The finalists to train for K, best first: from the whole search (or the final batch), the ``top_k``
        after a seed look, or every one of the ``finalists`` for a full look."""
        if self.candidates == "batch":
            if final_batch is None:
                raise ValueError("final candidates 'batch' needs the final on-policy batch")
            best: dict[str, Finalist] = {}
            for d, s, r in zip(final_batch.designs, final_batch.scores, final_batch.results):
                if r.ok and math.isfinite(s) and (d.key not in best or s > best[d.key].score):
                    best[d.key] = Finalist(d, s, {"return": r.final_return, "distance": r.final_distance,
                                                  "budget": r.budget})
            pool = sorted(best.values(), key=lambda f: -f.score)
        else:
            pool = [Finalist(RobotDesign.from_dict(e["design"]), e["score"], e) for e in record.top(len(record))]
        scored = ([(f.design, f.score) for f in pool] if self.candidates == "search" else
                  [(RobotDesign.from_dict(e["design"]), e["score"]) for e in record.top(len(record))])
        pool = distinct_finalists(self._by_model(pool, scored), self.distinct, max(self.finalists, self.top_k))
        if len(pool) <= self.top_k or self.finalists <= self.top_k:
            return pool[: self.top_k]
        if self.second_look == "full":
            return pool[: self.finalists]
        return self.seed_look(pool[: self.finalists], scored)[: self.top_k]

    def _model_means(self, scored: Sequence[tuple[RobotDesign, float]], designs: Sequence[RobotDesign]) -> list[float] | None:
        """The score model's mean for ``designs``, fitted on ``scored``; None when ranking by score or
        with fewer than 3 scored designs to fit on."""
        if self.rank_by != "model" or len(scored) < 3:
            return None
        model = make_score_model(self.model, seed=self.scorer.seed).fit([d for d, _ in scored], [s for _, s in scored])
        return model.predict(list(designs))[0].tolist()

    def _by_model(self, finalists: list[Finalist], scored: Sequence[tuple[RobotDesign, float]]) -> list[Finalist]:
        """``finalists`` ranked by the model fitted on ``scored`` (unchanged when ranking by score)."""
        means = self._model_means(scored, [f.design for f in finalists])
        if means is None:
            return finalists
        for f, m in zip(finalists, means):
            f.model_mean = m
        return sorted(finalists, key=lambda f: -f.model_mean)

    def seed_look(self, finalists: list[Finalist], scored: Sequence[tuple[RobotDesign, float]] = ()) -> list[Finalist]:
        """Each finalist trained again at its candidate budget with another seed; ranked by its mean score
        (or by the model refitted on ``scored``, every earlier score, and the second look's)."""
        budgets = [int(f.candidate.get("budget") or self.scorer.budget_rule(f.design)) for f in finalists]
        archive = self.archive
        with archive.committing_as(self.second_look_run_id) if archive is not None else nullcontext():
            again = self.scorer([f.design for f in finalists], budgets, seed=self.scorer.seed + SECOND_LOOK_SEED)
        for f, s in zip(finalists, again.scores):
            f.second_score = s if math.isfinite(s) else None
            f.score = (f.score + s) / 2 if math.isfinite(s) else f.score
        scored = [*scored, *((f.design, f.second_score) for f in finalists if f.second_score is not None)]
        return self._by_model(sorted(finalists, key=lambda f: -f.score), scored)

    # -- 2. train ----------------------------------------------------------------------------
    def train(self, finalists: Sequence[Finalist], record: SearchRecord | None = None,
              iteration_timesteps: Sequence[float] = ()) -> FinalTrainings:
        """The finalists' selection and quality trainings and the sample-efficiency points' best-so-far
        designs (from ``record`` and the timesteps spent after each iteration), in one call to the pool.
        With a full second look, the quality trainings of the ``top_k`` by selection return join that call
        (a :class:`~robonet.evaluation.pool.FollowUp`) as soon as the last selection return is in, ahead
        of the points still waiting: no worker idles between the two rounds."""
        seed = self.scorer.seed
        efficiency = self._efficiency_designs(record, iteration_timesteps) if record is not None else []
        n = max(1, self.quality_seeds)
        points = [(p["design"], design_seed(seed + EFFICIENCY_SEED + j, p["design"])) for p in efficiency for j in range(n)]
        selection_jobs = [(f.design, design_seed(seed, f.design)) for f in finalists]
        start = time.perf_counter()

        if self.second_look == "full":
            chosen: list[int] = []

            def measure(selection: list[EvaluationResult]) -> list[tuple[RobotDesign, int, int]]:
                ranked = sorted(range(len(finalists)), key=lambda i: -_finite_return(selection[i]))
                chosen.extend(ranked[: self.top_k])
                return [(finalists[i].design, self.budget, self._quality_seed(finalists[i].design, j))
                        for i in chosen for j in range(self.quality_seeds)]

            results = self._run(selection_jobs + points, FollowUp(len(finalists), measure))
            selection = results[: len(finalists)]
            rest = results[len(finalists): len(finalists) + len(points)]
            measured = results[len(finalists) + len(points):]
            quality = [[] for _ in finalists]
            for k, i in enumerate(chosen):
                quality[i] = measured[k * self.quality_seeds: (k + 1) * self.quality_seeds]
        else:
            per = 1 + self.quality_seeds
            results = self._run([job for f, sel in zip(finalists, selection_jobs)
                                 for job in [sel, *((f.design, self._quality_seed(f.design, j))
                                                    for j in range(self.quality_seeds))]] + points)
            selection = [results[i * per] for i in range(len(finalists))]
            quality = [results[i * per + 1: (i + 1) * per] for i in range(len(finalists))]
            rest = results[len(finalists) * per:]
            chosen = sorted(range(len(finalists)), key=lambda i: -_finite_return(selection[i]))
        wall, busy = time.perf_counter() - start, sum(r.wall_s for r in results if not r.cached)
        for i, point in enumerate(efficiency):
            point["results"] = rest[i * n: (i + 1) * n]
        return FinalTrainings(selection, quality, efficiency, wall, busy, chosen)

    def _run(self, jobs: list[tuple[RobotDesign, int]], follow_up: FollowUp | None = None) -> list[EvaluationResult]:
        """``jobs`` (design, seed) trained for K in one pool call, with ``follow_up``'s after them."""
        if not jobs:
            return []
        return self.pool.evaluate([d for d, _ in jobs], self.budget, terrain=self.scorer.terrain,
                                  seed=[s for _, s in jobs], follow_up=follow_up)

    def _quality_seed(self, design: RobotDesign, j: int) -> int:
        return design_seed(self.scorer.seed + QUALITY_SEED + j, design)

    def _efficiency_designs(self, record: SearchRecord, iteration_timesteps: Sequence[float]) -> list[dict[str, Any]]:
        """The best-scored design found by the iteration at which each point's share of the timesteps was spent."""
        if not self.efficiency_points or not iteration_timesteps:
            return []
        total = iteration_timesteps[-1]
        points = []
        for p in self.efficiency_points:
            it = next((i + 1 for i, t in enumerate(iteration_timesteps) if t >= p * total), len(iteration_timesteps))
            top = record.top(len(record) if self.rank_by == "model" else 1, until_iteration=it)
            found = [RobotDesign.from_dict(e["design"]) for e in top] if self.rank_by == "model" else []
            means = self._model_means([(d, e["score"]) for d, e in zip(found, top)], found)
            if means is not None:   # the design the model would choose had the search ended there
                top = [max(zip(means, top), key=lambda t: t[0])[1]]
            if top:
                points.append({"fraction": p, "iteration": it, "timesteps": iteration_timesteps[it - 1],
                               "key": top[0]["key"], "design": RobotDesign.from_dict(top[0]["design"])})
        return points

    # -- 3. account --------------------------------------------------------------------------
    def account(self, finalists: Sequence[Finalist], trained: FinalTrainings | None, *,
                policy_path=lambda r: None, workers: int = 1) -> dict[str, Any]:
        """The summary's final-stage entries: ``best``, ``design_quality``, the points, timesteps and utilisation."""
        best = []
        for i, f in enumerate(finalists):
            r = trained.selection[i] if trained is not None else None
            entry = {"key": f.design.key, "num_nodes": f.design.num_nodes, "candidate_score": f.score,
                     **({"second_score": f.second_score} if f.second_score is not None else {}),
                     **({"model_mean": f.model_mean} if f.model_mean is not None else {})}
            if r is not None:
                entry.update(final_return=r.final_return, final_distance=r.final_distance, budget=r.budget,
                             status=r.status, error=r.error, policy=policy_path(r))
                if i in trained.chosen:   # a full look's unchosen finalists are not measured
                    entry["quality"] = quality_of(trained.quality[i])
            else:   # nothing trained for K: the candidate's own figures
                entry.update(final_return=f.candidate.get("return", math.nan),
                             final_distance=f.candidate.get("distance", math.nan),
                             budget=f.candidate.get("budget"), status="ok", error="", policy=None)
            entry["design"] = json.loads(f.design.to_json())
            best.append(entry)
        best.sort(key=lambda e: -e["final_return"] if math.isfinite(e["final_return"]) else math.inf)
        out: dict[str, Any] = {"best": best}
        if trained is not None:
            out["design_quality"] = best[0].get("quality") if best else None
            out["sample_efficiency"] = [
                {"fraction": p["fraction"], "iteration": p["iteration"], "timesteps": p["timesteps"], "key": p["key"],
                 "quality": quality_of(p["results"])} for p in trained.efficiency]
            out["final_utilisation"] = (trained.busy_s / (workers * trained.wall_s)
                                        if trained.wall_s > 0 and trained.busy_s > 0 else None)
            out["final_trainings"] = len(trained.selection) + sum(len(q) for q in trained.quality)
        return out


def relative_to(run_dir: Path, path: str | None) -> str | None:
    """A saved file's path relative to the run directory (None if it was not written)."""
    if path is None or not Path(path).is_file():
        return None
    try:
        return str(Path(path).resolve().relative_to(run_dir.resolve()))
    except ValueError:
        return str(path)
