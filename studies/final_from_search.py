"""What a finished co-design run would have reported with ``final.candidates: search``.

Algorithm 1's final stage trains the top-k designs *of a final on-policy batch*; ``final.candidates:
search`` takes the top-k by score of every candidate the run scored instead (the run's
``best_seen`` and the final batch). Both lists are in a run's ``summary.json`` (``best``: the final
batch's top-k, trained for K; ``best_seen``: the search's top-k by score), so the search's finalists
of a recorded run are known without running it again: this script trains those that the run did
not train, for K, with the seed and PPO settings the final stage gives them (``design_seed`` of the
run's seed; ``evaluation.ppo``), and writes ``final_search.json`` beside the record. Seeded
training is deterministic on one machine (and was on every host of the study, studies/table1/README.md), so
this is what the run would have reported (``--check`` retrains the record's best finalist and
compares).

    python studies/final_from_search.py studies/table1/records/*-{robonet,vanilla,t2a,random}/seed* [--workers 2] [--check]
    python studies/final_from_search.py RUN_DIR ... --rank-by return

``--rank-by return`` ranks the search's candidates by their return within their own budget (the
archive's ``final_return``, measured after the candidate's training) instead of by score: it reads
every candidate of the run's archive (``archive.sqlite``, so it takes run directories, not records)
and writes ``final_by_return.json``. With a final-return score (vanilla, Transform2Act-style) the
two rankings nearly agree (that score is the training curve's last point); with RoboNet's projected
score and cost-coded budgets they do not, and this says whether the projection or the archive is
what lacks the better robots (a larger budget earns a larger return, so this ranking leans to
costly designs).

Prints per run the best return and distance of the final batch's finalists (as recorded) and of
the search's; per TERRAIN-METHOD the mean ± s.e. of both and of their paired change (whole search
minus final batch, run by run), with how many runs gain and the paired t-test's two-sided p (a
one-sample t-test of the changes against 0, ``robonet.core.stats.one_sample_t``); the same per
METHOD over its terrains; and over all the runs given. A record that has its output file (``final_search.json``, ``final_by_return.json``) is not
trained again (``--force`` does). Measures no speed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

from robonet.core.stats import format_mean_se, mean_se, one_sample_t


def search_finalists(summary: dict, top_k: int) -> list[dict]:
    """The top-k distinct designs by candidate score of the final batch's finalists and the search's best
    (:func:`robonet.experiments.codesign.top_distinct`, as the final stage picks them), with the K-training of those the run trained."""
    from robonet.experiments.codesign import top_distinct

    trained = {e["key"]: e for e in summary["best"]}
    entries = [(e["key"], e["candidate_score"], e["design"]) for e in summary["best"]]
    entries += [(e["key"], e["score"], e["design"]) for e in summary.get("best_seen", [])]
    return [{"key": key, "score": score, "design": design, "trained": trained.get(key)}
            for key, score, design in top_distinct(entries, top_k)]


def archive_finalists(run_dir: Path, summary: dict, top_k: int, final_budget: int) -> list[dict]:
    """The top-k distinct designs of the run's archive by candidate return (K-trainings left out),
    with the K-training of those the run trained."""
    from robonet.evaluation.archive import DesignArchive
    from robonet.experiments.codesign import top_distinct

    trained = {e["key"]: e for e in summary["best"]}
    with DesignArchive(run_dir / "archive.sqlite") as archive:
        rows = [(r.design_key, r.final_return, r.design_json) for r in archive.results(status="ok")
                if r.budget < final_budget and math.isfinite(r.final_return)]
    return [{"key": key, "score": ret, "design": json.loads(design), "trained": trained.get(key)}
            for key, ret, design in top_distinct(rows, top_k)]


def best(entries: list[dict]) -> dict:
    ok = [e for e in entries if e["final_return"] is not None and math.isfinite(e["final_return"])]
    return max(ok, key=lambda e: e["final_return"]) if ok else {"final_return": math.nan, "final_distance": math.nan}


def mean_se_text(xs: list[float]) -> str:
    return format_mean_se(*mean_se(xs))


def change(batch: list[float], search: list[float]) -> str:
    """The paired change, whole search minus final batch: mean ± s.e. over runs, how many gain, the paired t-test's p."""
    deltas = [s - b for b, s in zip(batch, search)]
    mean, se = mean_se(deltas)
    p = one_sample_t(deltas)[2]
    return (f"{'+' if mean >= 0 else ''}{format_mean_se(mean, se)} | {sum(d > 0 for d in deltas)} of {len(deltas)} | "
            + (f"{p:.3f}" if math.isfinite(p) else "–"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("records", nargs="+", type=Path, help="run directories or their records (config.yaml, summary.json)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--check", action="store_true", help="also retrain the recorded best finalist and compare")
    p.add_argument("--force", action="store_true", help="train again where the output file exists")
    p.add_argument("--rank-by", choices=("score", "return"), default="score",
                   help="rank the search's candidates by score (final.candidates: search) or by their "
                        "return within their budget (needs the run directory's archive.sqlite)")
    args = p.parse_args()
    for record in args.records:
        if not (record / "summary.json").is_file() or not (record / "config.yaml").is_file():
            p.error(f"{record} is not a finished co-design run's record: it needs config.yaml and summary.json")
        if args.rank_by == "return" and not (record / "archive.sqlite").is_file():
            p.error(f"{record} has no archive.sqlite: --rank-by return takes run directories, not records")
    from robonet.core import config as cfg
    from robonet.envs.design import RobotDesign
    from robonet.evaluation import EvaluationPool, PPOEvaluator
    from robonet.experiments.codesign import design_seed

    rows, groups = [], defaultdict(lambda: ([], []))
    pool = None
    for record in args.records:
        summary = json.loads((record / "summary.json").read_text())
        out = record / ("final_search.json" if args.rank_by == "score" else "final_by_return.json")
        if out.is_file() and not args.force:
            found = json.loads(out.read_text())
        else:
            config = cfg.resolve(record / "config.yaml")
            pool = pool or EvaluationPool(PPOEvaluator(config.evaluation.ppo), backend="process",
                                          num_workers=args.workers)
            pool.set_evaluator(PPOEvaluator(config.evaluation.ppo))
            finalists = (search_finalists(summary, config.final.top_k) if args.rank_by == "score" else
                         archive_finalists(record, summary, config.final.top_k, config.final.budget))
            todo = [e for e in finalists if e["trained"] is None]
            recorded_best = best(summary["best"])
            checks = [recorded_best] if args.check and "design" in recorded_best else []
            designs = [RobotDesign.from_dict(e["design"]) for e in todo + checks]
            results = pool.evaluate(designs, config.final.budget, terrain=config.terrain.key,
                                    seed=[design_seed(config.seed, d) for d in designs]) if designs else []
            for e, r in zip(todo, results):
                e["trained"] = {"final_return": r.final_return, "final_distance": r.final_distance,
                                "budget": r.budget, "status": r.status}
            found = {
                "finalists": [{"key": e["key"], "candidate_score": e["score"], "new": e in todo,
                               "final_return": e["trained"]["final_return"],
                               "final_distance": e["trained"]["final_distance"]} for e in finalists],
                "extra_timesteps": sum(r.timesteps_spent for r in results[:len(todo)]),
            }
            if checks:
                found["check"] = {"recorded": recorded_best["final_return"], "retrained": results[-1].final_return}
            out.write_text(json.dumps(found, indent=1) + "\n")
        b, s = best(summary["best"]), best(found["finalists"])
        new = sum(e["new"] for e in found["finalists"])
        check = found.get("check")
        rows.append(f"| {record} | {b['final_return']:.1f} | {b['final_distance']:.2f} | {s['final_return']:.1f} | "
                    f"{s['final_distance']:.2f} | {new} | "
                    + (f"{check['retrained']:.2f} vs {check['recorded']:.2f}" if check else "–") + " |")
        group = groups[str(record.parent)]   # TERRAIN-METHOD, under its study directory
        group[0].append(b["final_return"])
        group[1].append(s["final_return"])
    if pool is not None:
        pool.close()
    print("| run | final batch: best return | distance m | whole search: best return | distance m | "
          "new finalists | check (retrained vs recorded) |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    ranked = "`final.candidates: search`" if args.rank_by == "score" else "by candidate return"
    print(f"\n| runs | n | final batch (Algorithm 1) | whole search ({ranked}) | change | gains | paired t p |")
    print("|---|---|---|---|---|---|---|")
    for name, (batch, search) in sorted(groups.items()):
        print(f"| {name} | {len(batch)} | {mean_se_text(batch)} | {mean_se_text(search)} | {change(batch, search)} |")
    methods = sorted({name.rsplit("-", 1)[-1] for name in groups})   # TERRAIN-METHOD: each method over its terrains
    for method in methods + ["all"]:
        pooled = [g for name, g in groups.items() if method in ("all", name.rsplit("-", 1)[-1])]
        batch, search = [x for b, _ in pooled for x in b], [x for _, s in pooled for x in s]
        print(f"| {method} | {len(batch)} | {mean_se_text(batch)} | {mean_se_text(search)} | {change(batch, search)} |")


if __name__ == "__main__":
    main()
