"""Search sample efficiency without physics: what 12 × 16 = 192 reward calls find, per sampler.

The problems are the recipes' own design spaces (``recipes/flat.yaml`` and ``incline.yaml``,
built by :func:`robonet.recipe.design_space` as a run builds them: 625 options per link, up to 7
and 9 links) under synthetic scores of three shapes, and the exactness suite's small enumerable
spaces under its three rewards (:mod:`robonet.gflownet.exactness`). Every reward call returns the
true score plus Gaussian noise of σ = ``--noise`` × the score's std over uniform designs. The default,
0.6, is the noise of the recipes' own candidate score: studies/score_predictivity.md measures the
`projected` rate score (Eq. 4) of 20k-step trainings at a signal/noise variance ratio of 2.0–6.1
between designs and seeds, i.e. a noise std of 0.40–0.71 of the spread between a run's late
designs (uniform designs spread wider, so 0.6 of theirs is the harsher end; 0.2, the earlier
default, is the noise of the `final` return, whose ratio is 24–36).
The samplers see ``log R = --log-reward-scale × (score − mean) / std`` (mean, std over uniform
designs), so every problem puts the same log-reward spread in front of the GFlowNets.

Samplers: ``random`` (uniform designs), ``gflownet`` (GFlowNetTrainer as recipes/flat.yaml's
quick profile configures it: 16 updates per batch, 16 of the best 64 replayed, lr 1e-3, the
1 + β temperature schedule, ε 0.02), ``gflownet-full`` (the same with every evaluation replayed,
:class:`~robonet.gflownet.replay.FullReplay`) and ``active``
(:class:`~robonet.gflownet.active.ActiveGFlowNet`: a GP score model, UCB κ = 0.1, ``--steps``
generator steps per round, 5× oversampling, no edits: the sampler as first built) and
``active-local`` (the same with 5 × B one-edit neighbours of the model's best designs among the
candidates, ``generator.active.local: 5``, the recipes' default) and ``active-climb`` (those edits
made in 4 rounds, each of the best by acquisition so far: ``generator.active.climb: 4``). All run through
:class:`~robonet.gflownet.active.ScoreFunctionRun`, the loop co-design's calls follow.

Reported per problem and sampler, mean ± s.e. over seeds: ``best``, the true score of the best
design evaluated; ``pick``, the true score of the design with the best noisy mean (what a final
stage with one look would pick); ``final``, the true score of what the recipes' final stage chooses
(the top 9 by mean score, a second noisy call each, the top 3 trained for K, i.e. one call with
the noise of a K-training's return, and the best of those: :func:`final_stage`); ``model final``,
the same with the finalists ranked by a Gaussian process
(:class:`~robonet.gflownet.score_model.GPScoreModel`, fitted on every call of the run), which
pools the evaluations of similar designs against the noise; ``top1%``, how many
distinct designs of the true top 1 % were evaluated (the
top 1 % of the enumeration, or above the 99th percentile of 20,000 uniform designs on the
recipes' spaces). ``long`` is the best a long noiseless search finds (the enumeration's optimum,
or the best of a 20,000-call local search on the recipes' spaces), for the "closes half the gap
between random's pick and the long search" target. Then the wall time of one active round.

Usage::

    python benchmarks/search_efficiency.py --seeds 10 --jobs 2 --out runs/search.jsonl
    python benchmarks/search_efficiency.py --quick          # one recipe space, 3 seeds

Results are appended to ``--out`` as they arrive and skipped when there (resumable).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from functools import cache
from pathlib import Path

import torch

from robonet.envs.design import ATTRIBUTES, DesignSpace, Node, RobotDesign
from robonet.envs.design_env import DesignEnv
from robonet.gflownet import GFlowNetTrainer, GraphPolicy
from robonet.gflownet.active import ActiveGFlowNet, ScoreFunctionRun
from robonet.gflownet.exactness import REWARDS, SPACES, additive
from robonet.gflownet.score_model import GPScoreModel
from robonet.rewards import make_temperature

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("random", "gflownet", "gflownet-full", "active", "active-local", "active-climb")
ACTIVE = tuple(m for m in METHODS if m.startswith("active"))
CLIMB = 4                                    # active-climb's rounds of edits
QUICK_TEMPERATURE = {"schedule": {"beta_init": 1.0, "decay": 0.3, "step_size": 2, "delay": 4}}

# -- the problems --------------------------------------------------------------------------------


def recipe_space(name: str) -> DesignSpace:
    from robonet.core import config as cfg
    from robonet.experiments.recipe import design_space

    return design_space(cfg.resolve(ROOT / "recipes" / f"{name}.yaml", profiles=["quick"]).space)


def _norm(design: RobotDesign, path) -> list[float]:
    return [o / (n - 1) if n > 1 else 0.5 for o, n in zip(design.node(path).options, design.space.num_options)]


def symmetry(design: RobotDesign) -> float:
    """Legs that match: 2 · mean reach over the torso slots − 3 · their std, + 0.5 per mirrored pair of
    first links with equal options, − 0.4 per link beyond six (a score no sum over links can express)."""
    slots = len(design.space.slots(design.space.root_kind))
    reach = {(): 0.0}
    for p in design.paths[1:]:
        reach[p] = reach[p[:-1]] + design.value(p, "length")
    legs = [max((reach[p] for p in design.paths[1:] if p[0] == s), default=0.0) for s in range(slots)]
    mean = sum(legs) / slots
    std = math.sqrt(sum((r - mean) ** 2 for r in legs) / slots)
    mirrored = sum(1 for s in range(slots // 2) if (s,) in reach and (slots - 1 - s,) in reach
                   and design.node((s,)).options == design.node((slots - 1 - s,)).options)
    return 2 * mean - 3 * std + 0.5 * mirrored - 0.4 * max(0, design.num_nodes - 7)


def _distance(a: RobotDesign, b: RobotDesign) -> float:
    """Σ over slot paths of |option differences| (scaled to [0, 1]); a link in one design only counts 1 per attribute."""
    pa, pb = set(a.paths[1:]), set(b.paths[1:])
    both = sum(sum(abs(x - y) for x, y in zip(_norm(a, p), _norm(b, p))) for p in pa & pb)
    return both + len(ATTRIBUTES) * len(pa ^ pb)


def modes(space: DesignSpace, count: int = 3):
    """``count`` sparse modes: fixed random designs with >= 4 links (seeded by the space), heights 3, 2.5, 2;
    the score is Σ height · exp(−distance / 3): near zero unless a design is within a few option steps of one."""
    env = DesignEnv(space, batch_size=256, seed=int(hashlib.sha1(str(space.to_dict()).encode()).hexdigest()[:8], 16))
    found = [d for d in env.terminal_designs(env.grow(None)) if d.num_nodes >= 5][:count]
    heights = [3.0 - 0.5 * i for i in range(count)]
    return lambda d: sum(h * math.exp(-_distance(d, m) / 3.0) for h, m in zip(heights, found))


def problem(space_name: str, shape: str):
    """``(space, true score)`` of a problem."""
    if space_name in SPACES:
        space = SPACES[space_name]()
        return space, REWARDS[shape](space)
    space = recipe_space(space_name)
    return space, {"additive": additive, "symmetry": symmetry, "sparse": modes(space)}[shape]


@cache
def reference(space_name: str, shape: str, samples: int = 20_000, long_calls: int = 20_000) -> dict[str, float]:
    """The score's mean and std over uniform designs, the top-1 % threshold and the long noiseless search's best."""
    space, score = problem(space_name, shape)
    if space_name in SPACES:
        designs = space.enumerate()
        values = torch.tensor([score(d) for d in designs], dtype=torch.float64)
        env = DesignEnv(space, batch_size=samples, seed=0)
        uniform = torch.tensor([score(d) for d in env.terminal_designs(env.grow(None))], dtype=torch.float64)
        return {"mean": float(uniform.mean()), "std": float(uniform.std()), "top": float(values.quantile(0.99)),
                "long": float(values.max()), "long_kind": "enumeration"}
    env = DesignEnv(space, batch_size=samples, seed=0)
    uniform = torch.tensor([score(d) for d in env.terminal_designs(env.grow(None))], dtype=torch.float64)
    return {"mean": float(uniform.mean()), "std": float(uniform.std()), "top": float(uniform.quantile(0.99)),
            "long": local_search(space, score, long_calls), "long_kind": f"local search, {long_calls} calls"}


def local_search(space: DesignSpace, score, calls: int, restarts: int = 5) -> float:
    """Best of ``restarts`` greedy searches (change one link's options, add or remove a leaf), noiseless."""
    g = torch.Generator().manual_seed(0)
    env = DesignEnv(space, batch_size=64, seed=1)
    best = -math.inf
    per = calls // restarts
    for _ in range(restarts):
        starts = env.terminal_designs(env.grow(None))
        x = max(starts, key=score)
        fx = score(x)
        for _ in range(per - len(starts)):
            y = mutate(x, g)
            fy = score(y)
            if fy >= fx:
                x, fx = y, fy
        best = max(best, fx)
    return best


def mutate(design: RobotDesign, g: torch.Generator) -> RobotDesign:
    def pick(n: int) -> int:
        return int(torch.randint(n, (1,), generator=g))

    move = pick(3)
    links = [p for p in design.paths if p and p not in dict(design.space.initial)]
    combo = tuple(pick(n) for n in design.space.num_options)
    if move == 0 and links:                                       # new options for one link
        p = links[pick(len(links))]
        nodes = design.nodes
        nodes[p] = Node(nodes[p].kind, combo)
        return RobotDesign(design.space, nodes)
    if move == 1 and design.removable_leaves():
        leaves = design.removable_leaves()
        return design.remove(leaves[pick(len(leaves))])
    free = [(p, s) for p in design.paths for s in design.free_slots(p)]
    if free and design.num_nodes < design.space.max_nodes:
        p, s = free[pick(len(free))]
        return design.attach_indices(p, s, combo)
    return design


# -- the samplers ----------------------------------------------------------------------------------


def make_learner(method: str, space: DesignSpace, seed: int, steps: int):
    """The sampler's learner and its schedules (the quick profile's generator settings)."""
    torch.manual_seed(seed)
    env = DesignEnv(space, batch_size=16, seed=seed)
    policy = GraphPolicy(env, hidden=64, layers=3, joint_rank=8)
    temperature = make_temperature(QUICK_TEMPERATURE)
    common = {"batch_size": 16, "lr": 1e-3, "lr_log_z": 0.1, "lr_decay_to": 1.0, "lr_decay_steps": 12,
              "temperature": temperature, "epsilon": 0.02, "seed": seed, "grad_clip": 10.0}
    if method in ("random", "gflownet"):
        learner = GFlowNetTrainer(env, policy, updates=16, replay=16, replay_capacity=64, **common)
    elif method == "gflownet-full":
        learner = GFlowNetTrainer(env, policy, updates=16, replay=16, replay_kind="full", **common)
    elif method in ("active", "active-local", "active-climb"):
        learner = ActiveGFlowNet(GFlowNetTrainer(env, policy, updates=1, replay=16, replay_kind="full", **common),
                                 steps=steps, oversample=5, kappa=0.1, local=0 if method == "active" else 5,
                                 climb=CLIMB if method == "active-climb" else 1)
    else:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    return learner, [temperature.schedule]


def run_one(job: dict) -> dict:
    torch.set_num_threads(1)
    space, score = problem(job["space"], job["shape"])
    ref = reference(job["space"], job["shape"])
    noise = job["noise"] * ref["std"]
    g = torch.Generator().manual_seed(10_000 + job["seed"])

    def noisy(designs):
        true = torch.tensor([score(d) for d in designs], dtype=torch.float64)
        return true + noise * torch.randn(len(designs), generator=g, dtype=torch.float64)

    learner, schedules = make_learner(job["method"], space, job["seed"], job["steps"])
    run = ScoreFunctionRun(learner, noisy, log_reward=lambda s: job["scale"] * (s - ref["mean"]) / ref["std"],
                           uniform=job["method"] == "random", iterations=job["rounds"], schedules=schedules,
                           checkpoint_every=0)
    start = time.perf_counter()
    rounds = []
    while run.iteration < run.iterations:       # run()'s loop, timing each active round
        row = run.step()
        run.iteration += 1
        if job["method"].startswith("active"):
            rounds.append({"model_fit_s": row.get("model_fit_s", 0.0), "generator_s": row.get("generator_s", 0.0),
                           "oversample_s": learner.timings.get("oversample_s", 0.0)})
    wall = time.perf_counter() - start
    noisy_mean: dict[str, list[float]] = {}
    designs: dict[str, RobotDesign] = {}
    for d, s in run.history:
        noisy_mean.setdefault(d.key, []).append(s)
        designs[d.key] = d
    true = {k: score(d) for k, d in designs.items()}
    pick = max(noisy_mean, key=lambda k: statistics.fmean(noisy_mean[k]))
    finals = {rank_by: final_stage(run.history, score, noise, job, rank_by) for rank_by in ("score", "model")}
    return {**job, "best": max(true.values()), "pick": true[pick], "final": finals["score"],
            "model_final": finals["model"], "top1": sum(v >= ref["top"] for v in true.values()),
            "distinct": len(designs), "wall_s": wall, "rounds_timing": rounds[-1] if rounds else None,
            "long": ref["long"], "long_kind": ref["long_kind"], "std": ref["std"]}


def final_stage(history, score, noise: float, job: dict, rank_by: str, finalists: int = 9, top_k: int = 3,
                k_noise: float = 0.2) -> float:
    """The true score of the design the recipes' final stage would choose from this search: the top
    ``finalists`` by their mean noisy score (``rank_by="score"``) or by a GP's mean fitted on every call
    (``"model"``), a second look (one more noisy call each, then ranked by the mean of their calls, or
    by the GP refitted with them), the ``top_k`` trained for K (one call with the K-training's noise,
    ``k_noise`` of the score's std: the `final` return's) and the best of those. Both rankings draw the
    same noise."""
    g = torch.Generator().manual_seed(20_000 + job["seed"])
    calls = list(history)
    designs = {d.key: d for d, _ in calls}

    def ranked(keys):
        if rank_by == "model":
            model = GPScoreModel(seed=job["seed"]).fit([d for d, _ in calls], [s for _, s in calls])
            mu = model.predict([designs[k] for k in keys])[0].tolist()
        else:
            seen: dict[str, list[float]] = {}
            for d, s in calls:
                seen.setdefault(d.key, []).append(s)
            mu = [statistics.fmean(seen[k]) for k in keys]
        return [k for _, k in sorted(zip(mu, keys), key=lambda t: -t[0])]

    short = ranked(list(designs))[:finalists]
    again = [score(designs[k]) + noise * float(torch.randn((), generator=g, dtype=torch.float64)) for k in short]
    calls += [(designs[k], s) for k, s in zip(short, again)]
    chosen = ranked(short)[:top_k]
    k_std = k_noise * noise / job["noise"] if job["noise"] > 0 else 0.0
    trained = [score(designs[k]) + k_std * float(torch.randn((), generator=g, dtype=torch.float64)) for k in chosen]
    return score(designs[chosen[max(range(len(chosen)), key=trained.__getitem__)]])


# -- the report -------------------------------------------------------------------------------------


def mean_se(xs: list[float]) -> tuple[float, float]:
    m = statistics.fmean(xs)
    return m, (statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else math.nan)


def report(rows: list[dict]) -> None:
    problems = sorted({(r["space"], r["shape"]) for r in rows}, key=lambda p: (p[0] not in ("flat", "incline"), p))
    print("| space × score | long | " + " | ".join(f"{m} best / pick / final / model final / top1%" for m in METHODS) + " |")
    print("|---|---:|" + "---:|" * len(METHODS))
    for sp, sh in problems:
        cells = []
        for m in METHODS:
            got = [r for r in rows if r["space"] == sp and r["shape"] == sh and r["method"] == m]
            if not got:
                cells.append("–")
                continue
            parts = [mean_se([r.get(k, math.nan) for r in got]) for k in ("best", "pick", "final", "model_final", "top1")]
            cells.append(" / ".join(f"{a:.2f} ± {b:.2f}" for a, b in parts) + f" (n={len(got)})")
        long = next(r["long"] for r in rows if r["space"] == sp and r["shape"] == sh)
        print(f"| {sp} × {sh} | {long:.2f} | " + " | ".join(cells) + " |")
    for key, name in (("pick", "pick"), ("final", "final stage's choice"),
                      ("model_final", "final stage's choice ranked by the model")):
        print(f"\nTargets (the active samplers' {name} against random's and gflownet's): vs random by s.e. "
              f"units, vs gflownet, and the share of the gap random → long closed:")
        for sp, sh in problems:
            by = {m: [r.get(key, math.nan) for r in rows if r["space"] == sp and r["shape"] == sh and r["method"] == m]
                  for m in METHODS}
            for active in ACTIVE:
                if not (by[active] and by["random"]):
                    continue
                (a, sa), (rnd, sr) = mean_se(by[active]), mean_se(by["random"])
                se = math.sqrt(sa ** 2 + sr ** 2) if len(by[active]) > 1 else math.nan
                long = next(r["long"] for r in rows if r["space"] == sp and r["shape"] == sh)
                g = statistics.fmean(by["gflownet"]) if by["gflownet"] else math.nan
                closed = (a - rnd) / (long - rnd) if long > rnd else math.nan
                print(f"- {sp} × {sh}: {active} − random = {a - rnd:+.2f} ({(a - rnd) / se:+.1f} s.e.); "
                      f"{active} − gflownet = {a - g:+.2f}; gap closed {closed:.0%}")
    print("\nThe final stage ranked by the model minus ranked by score, paired by seed (mean ± s.e.):")
    for sp, sh in problems:
        cells = []
        for m in METHODS:
            diff = [r["model_final"] - r["final"] for r in rows
                    if r["space"] == sp and r["shape"] == sh and r["method"] == m and "model_final" in r]
            if diff:
                d, se = mean_se(diff)
                cells.append(f"{m} {d:+.2f} ± {se:.2f}")
        print(f"- {sp} × {sh}: " + "; ".join(cells))
    for active in ACTIVE:
        timing = [r["rounds_timing"] for r in rows if r["method"] == active and r["rounds_timing"]]
        if timing:
            print(f"\nOne {active} round (the last), mean over runs: "
                  + ", ".join(f"{k} {statistics.fmean(t[k] for t in timing):.2f}" for k in timing[0]) + " s; total "
                  f"{statistics.fmean(sum(t.values()) for t in timing):.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10, help="seeds per problem and sampler (default 10)")
    parser.add_argument("--spaces", nargs="+", default=["flat", "incline", *SPACES],
                        help="recipe names (flat, incline) and exactness spaces (default: all)")
    parser.add_argument("--shapes", nargs="+", default=None,
                        help="scores: additive symmetry sparse on recipe spaces, additive interaction sparse on "
                             "exactness spaces (default: all of each)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--rounds", type=int, default=12, help="rounds of 16 reward calls (default 12)")
    parser.add_argument("--steps", type=int, default=20, help="active generator steps per round (default 20, the recipes')")
    parser.add_argument("--noise", type=float, default=0.6,
                        help="noise std as a share of the score's std (default 0.6: the recipes' projected score)")
    parser.add_argument("--log-reward-scale", type=float, default=2.0, dest="scale",
                        help="log R = scale × standardised score (default 2)")
    parser.add_argument("--jobs", type=int, default=1, help="parallel processes")
    parser.add_argument("--out", type=Path, default=None, help="JSON-lines file of results (appended, resumable)")
    parser.add_argument("--quick", action="store_true", help="flat × additive and symmetry, 3 seeds")
    args = parser.parse_args()
    if args.quick:
        args.spaces, args.shapes, args.seeds = ["flat"], ["additive", "symmetry"], min(args.seeds, 3)
    jobs = []                                    # seed by seed, so a cut-short run has every problem at n seeds
    for seed in range(args.seeds):
        for sp in args.spaces:
            shapes = args.shapes or (["additive", "interaction", "sparse"] if sp in SPACES else
                                     ["additive", "symmetry", "sparse"])
            for sh in shapes:
                for m in args.methods:
                    jobs.append({"space": sp, "shape": sh, "method": m, "seed": seed, "rounds": args.rounds,
                                 "steps": args.steps, "noise": args.noise, "scale": args.scale})
    done = []
    if args.out is not None and args.out.is_file():
        done = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    same = ("space", "shape", "method", "seed", "rounds", "steps", "noise", "scale")
    finished = {tuple(r[k] for k in same) for r in done}
    todo = [j for j in jobs if tuple(j[k] for k in same) not in finished]
    wanted, rows = {tuple(j[k] for k in same) for j in jobs}, {}
    for r in done:                               # one row per job (the first written)
        rows.setdefault(tuple(r[k] for k in same), r)
    rows = [r for key, r in rows.items() if key in wanted]
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(run_one, todo):
            rows.append(row)
            if args.out is not None:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                with args.out.open("a") as f:
                    f.write(json.dumps(row) + "\n")
    report(rows)


if __name__ == "__main__":
    main()
