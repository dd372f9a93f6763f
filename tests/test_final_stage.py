"""The final stage's ranking by a score model (``final.rank_by: model``): the finalists are ordered by
the mean of a model fitted on every scored candidate, a design whose one lucky score its neighbours
contradict is passed over, and the sample-efficiency points choose the same way. And its full second
look (``final.second_look: full``): every finalist trained for K, the best of them measured."""

import json

import pytest
import torch

from robonet.envs.design import DesignSpace
from robonet.envs.design_env import DesignEnv
from robonet.envs.presets import random_edit
from robonet.evaluation import EvaluationPool, EvaluationResult
from robonet.experiments.final_stage import FinalStage, timesteps_at_most
from robonet.experiments.scoring import SearchRecord
from robonet.gflownet.exactness import additive
from robonet.gflownet.score_model import GPScoreModel


class _Scorer:   # choosing without a second look reads only the run seed
    seed = 0


@pytest.fixture(scope="module")
def search():
    """120 uniform designs of the default space, an additive true score and one noisy score each
    (noise std 0.6 of the true scores', as the recipes' candidate score), found over 12 iterations."""
    env = DesignEnv(DesignSpace(max_nodes=6), batch_size=120, seed=5)
    designs = list({d.key: d for d in env.terminal_designs(env.grow(None))}.values())
    true = torch.tensor([additive(d) for d in designs], dtype=torch.float64)
    noisy = true + 0.6 * true.std() * torch.randn(len(true), generator=torch.Generator().manual_seed(1),
                                                  dtype=torch.float64)
    return designs, true, noisy


def _record(designs, scores) -> SearchRecord:
    record = SearchRecord()
    record.load_state_dict({"best_return": max(scores), "entries": [
        {"key": d.key, "num_nodes": d.num_nodes, "score": float(s), "return": float(s), "distance": 0.0,
         "budget": 1024, "iteration": 1 + i * 12 // len(designs), "design": json.loads(d.to_json())}
        for i, (d, s) in enumerate(zip(designs, scores))]})
    return record


def _stage(rank_by: str, top_k: int = 10, **kwargs) -> FinalStage:
    return FinalStage(_Scorer(), None, budget=0, top_k=top_k, finalists=top_k, rank_by=rank_by, **kwargs)


def test_finalists_ranked_by_the_model_fitted_on_every_score(search):
    designs, true, noisy = search
    chosen = _stage("model").choose(_record(designs, noisy.tolist()))
    expected = GPScoreModel(seed=0).fit(designs, noisy).predict([f.design for f in chosen])[0].tolist()
    assert [f.model_mean for f in chosen] == pytest.approx(expected)
    assert [f.model_mean for f in chosen] == sorted((f.model_mean for f in chosen), reverse=True)
    means = GPScoreModel(seed=0).fit(designs, noisy).predict(designs)[0]
    assert {f.design.key for f in chosen} == {designs[i].key for i in means.argsort(descending=True)[:10].tolist()}

    by_score = _stage("score").choose(_record(designs, noisy.tolist()))
    assert all(f.model_mean is None for f in by_score)
    assert [f.score for f in by_score] == sorted(noisy.tolist(), reverse=True)[:10]
    truth = {d.key: float(t) for d, t in zip(designs, true)}
    # Under this noise the model's ten are truly better than the ten best single scores.
    assert sum(truth[f.design.key] for f in chosen) > sum(truth[f.design.key] for f in by_score) + 1.0


def test_a_lucky_score_its_neighbours_contradict_is_passed_over(search):
    designs, true, noisy = search
    # The worst design with two legs or more, scored best by a fluke. (The model can only contradict a
    # score with its neighbours' scores: the very worst here, one leg of five links, is like no other
    # design and keeps its place.)
    legs = torch.tensor([sum(len(p) == 1 for p in d.paths) for d in designs])
    lucky = int(torch.where(legs >= 2, true, torch.inf).argmin())
    scores = noisy.clone()
    scores[lucky] = noisy.max() + 3 * noisy.std()
    record = _record(designs, scores.tolist())
    assert _stage("score", top_k=3).choose(record)[0].design.key == designs[lucky].key
    assert designs[lucky].key not in {f.design.key for f in _stage("model", top_k=3).choose(record)}


def test_efficiency_points_choose_by_the_model_too(search):
    designs, _, noisy = search
    record = _record(designs, noisy.tolist())
    stage = _stage("model", efficiency_points=[0.5])
    (point,) = stage._efficiency_designs(record, [float(i + 1) for i in range(12)])
    assert point["iteration"] == 6     # half of the timesteps were spent by the sixth iteration
    early = [(d, float(s)) for i, (d, s) in enumerate(zip(designs, noisy)) if 1 + i * 12 // len(designs) <= 6]
    early.sort(key=lambda t: -t[1])    # in the record's order (best score first)
    means = GPScoreModel(seed=0).fit([d for d, _ in early], [s for _, s in early]).predict([d for d, _ in early])[0]
    assert point["key"] == early[int(means.argmax())][0].key


def test_distinct_finalists_pass_over_the_variants_of_a_better_one(search):
    """With ``distinct=3`` no two finalists lie within two links of each other: the one-edit variants
    of the best design, scored above everything else, give way to the next designs unlike it."""
    designs, _, noisy = search
    best = designs[int(noisy.argmax())]
    g = torch.Generator().manual_seed(3)
    variants = list({d.key: d for d in (random_edit(best, g) for _ in range(12))
                     if d.key != best.key and d.links_differing(best) == 1}.values())
    assert len(variants) >= 5
    top = float(noisy.max())
    record = _record(designs + variants, noisy.tolist() + [top - 0.01 * (i + 1) for i in range(len(variants))])
    close = _stage("score", top_k=5).choose(record)
    assert sum(f.design.key in {v.key for v in variants} for f in close) == 4     # as close as any: all variants
    chosen = _stage("score", top_k=5, distinct=3).choose(record)
    assert chosen[0].design.key == best.key and len(chosen) == 5
    assert all(a.design.links_differing(b.design) >= 3 for i, a in enumerate(chosen) for b in chosen[i + 1:])
    # the ones taken are the best-scored of those far enough from every better one
    expected = []
    for f in _stage("score", top_k=len(designs) + len(variants)).choose(record):
        if all(f.design.links_differing(e.design) >= 3 for e in expected):
            expected.append(f)
    assert [f.design.key for f in chosen] == [f.design.key for f in expected[:5]]
    assert [f.design.key for f in _stage("score", top_k=5, distinct=1).choose(record)] == [f.design.key for f in close]
    with pytest.raises(ValueError, match="final distinct must be an int >= 0 .* got -1"):
        _stage("score", distinct=-1)


def test_links_differing_counts_each_changed_added_or_removed_link_once(search):
    designs, _, _ = search
    d = max(designs, key=lambda x: x.num_nodes)
    leaf = d.removable_leaves()[0]
    assert d.links_differing(d) == 0 and d.links_differing(d.remove(leaf)) == 1 == d.remove(leaf).links_differing(d)
    two = d.remove(leaf)
    two = two.remove(next(p for p in two.removable_leaves() if p != leaf))
    assert d.links_differing(two) == 2 == two.links_differing(d)    # two leaves gone
    g = torch.Generator().manual_seed(0)
    edited = [random_edit(d, g) for _ in range(30)]
    changed = {e.links_differing(d) for e in edited if e.key != d.key}
    assert changed == {1}             # an edit that changes the design: one link changed, added or removed


def test_bad_ranking_settings_are_one_line():
    with pytest.raises(ValueError, match="final rank_by must be one of score, model, got 'modle'"):
        _stage("modle")
    with pytest.raises(ValueError, match="final model must be one of gp, ridge, mlp, got 'svm'"):
        _stage("model", model="svm")


class _KTraining:
    """A K-training whose return is the design's size plus a seed-dependent wobble (picklable, instant)."""

    def __call__(self, design, terrain, budget, seed):
        value = 10.0 * design.num_nodes + seed % 7
        return EvaluationResult(design.key, design.to_json(), terrain, budget, seed, timesteps=[float(budget)],
                                returns=[value], distances=[1.0], episodes=[1], final_return=value,
                                final_distance=1.0, timesteps_spent=budget)


def test_a_full_second_look_trains_every_finalist_for_k_and_measures_the_best(search):
    designs, _, noisy = search
    record = _record(designs, noisy.tolist())
    scorer = type("Scorer", (), {"seed": 0, "terrain": "flat"})()
    with EvaluationPool(_KTraining(), backend="serial", seed_in_key=True) as pool:   # as the recipes build it
        stage = FinalStage(scorer, pool, budget=100, top_k=1, finalists=5, quality_seeds=2, second_look="full",
                           efficiency_points=[0.5])
        finalists = stage.choose(record)   # no seed look: the five best-scored, in score order
        assert [f.score for f in finalists] == sorted(noisy.tolist(), reverse=True)[:5]
        order = []   # (design, seed) of each training as it finishes
        pool.on_progress = lambda p: p.last is not None and order.append((p.last.design_key, p.last.seed))
        trained = stage.train(finalists, record, [float(i + 1) for i in range(12)])
        last_call = pool.last_stats.evaluated
        summary = stage.account(finalists, trained)
    returns = [r.final_return for r in trained.selection]
    best = max(range(5), key=lambda i: returns[i])
    assert trained.chosen == [best] and [len(q) for q in trained.quality] == [2 if i == best else 0 for i in range(5)]
    # One pool call: the quality trainings join it once the selection has ranked the finalists, ahead of
    # the sample-efficiency points still waiting.
    assert last_call == 5 + 2 + 2
    quality = [(finalists[best].design.key, r.seed) for r in trained.quality[best]]
    assert order[:5] == [(f.design.key, r.seed) for f, r in zip(finalists, trained.selection)]
    assert order[5:7] == quality and len(order) == 9
    assert [e["final_return"] for e in summary["best"]] == sorted(returns, reverse=True)
    assert summary["design_quality"]["seeds"] == 2 and summary["best"][0]["key"] == finalists[best].design.key
    assert all("quality" not in e for e in summary["best"][1:])
    assert summary["final_trainings"] == 5 + 2
    done = summary["final_trainings"] + sum(len(p["results"]) for p in trained.efficiency)
    assert done == stage.trainings_planned() == 5 + 2 + 2
    at_most = timesteps_at_most(candidate_cap=20, batch_size=16, candidates="search", finalists=5, top_k=1,
                                quality_seeds=2, budget=100, second_look="full")
    assert at_most == (5 + 2) * 100   # no seed look to pay for
    assert timesteps_at_most(candidate_cap=20, batch_size=16, candidates="search", finalists=5, top_k=1,
                             quality_seeds=2, budget=100) == 5 * 20 + (1 + 2) * 100
    with pytest.raises(ValueError, match="final second_look must be one of seed, full, got 'long'"):
        _stage("score", second_look="long")
