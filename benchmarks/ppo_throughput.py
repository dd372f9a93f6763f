"""PPO throughput on the Ant-v5 design: robonet's evaluator against stock TorchRL, and the pool's scaling.

In one run, on one torch thread per process (after the env alone, the ceiling):

(a) ``PPOEvaluator`` end-to-end frames/s (collection + GAE + updates, env construction included);
(b) the same hyperparameters on TorchRL's stock pieces: ``GymEnv("Ant-v5")`` (the paper's reward
    terms) with ``VecNormV2``, a ``Collector`` and a ``ProbabilisticActor`` — frames/s measured the same way;
(c) designs per minute of the process ``EvaluationPool`` with 1 and 2 workers (warm workers:
    the spawn and import cost is paid before the clock starts, as it is once per co-design run).

Usage: ``python benchmarks/ppo_throughput.py [--ppo-frames N] [--stock-frames N] [--pool-designs N]
[--pool-budget N] [--json FILE]``. Ratios are within this run; the load average is printed
because other tenants of a shared machine change every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ppo-frames", type=int, default=65_536)
    p.add_argument("--stock-frames", type=int, default=20_480)
    p.add_argument("--pool-designs", type=int, default=6)
    p.add_argument("--pool-budget", type=int, default=16_384)
    p.add_argument("--parts", default="abc", help="which parts to run: any of a, b, c (default: abc)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

import torch  # noqa: E402


def bench_evaluator(frames: int, seed: int = 0) -> dict:
    """End-to-end frames/s, and where the time went: collection (physics + policy) and PPO updates."""
    from robonet.envs.presets import ant_v5_design
    from robonet.evaluation import ppo

    spent = {"collect": 0.0, "update": 0.0}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - t
        return wrapper

    original = ppo._Run._collect, ppo._Run._update
    ppo._Run._collect, ppo._Run._update = timed("collect", original[0]), timed("update", original[1])
    try:
        result = ppo.PPOEvaluator()(ant_v5_design(), "flat", frames, seed)
    finally:
        ppo._Run._collect, ppo._Run._update = original
    assert result.ok, result.error
    n = result.timesteps_spent
    return {"frames": n, "wall_s": result.wall_s, "fps": n / result.wall_s, "final_return": result.final_return,
            "collect_us_per_frame": 1e6 * spent["collect"] / n, "update_us_per_frame": 1e6 * spent["update"] / n}


def bench_physics(steps: int = 200, num_envs: int = 32) -> dict:
    """LocomotionEnv alone, zero actions through ``step_and_maybe_reset``: the ceiling for (a)."""
    from robonet.envs.locomotion import LocomotionEnv
    from robonet.envs.presets import ant_v5_design

    env = LocomotionEnv(ant_v5_design(), "flat", num_envs, seed=0)  # the evaluator's task: the defaults
    td = env.reset()
    action = torch.zeros(num_envs, env.action_dim)
    start = time.perf_counter()
    for _ in range(steps):
        td.set("action", action)
        _, td = env.step_and_maybe_reset(td)
    wall = time.perf_counter() - start
    return {"frames": steps * num_envs, "wall_s": wall, "fps": steps * num_envs / wall}


def bench_stock(frames: int, seed: int = 0) -> dict:
    """Stock TorchRL PPO with the evaluator's hyperparameters (one Gymnasium env, as in TorchRL's tutorials)."""
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, StepCounter, TransformedEnv, VecNormV2
    from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from robonet.evaluation.networks import GaussianPolicy
    from robonet.evaluation.ppo import PPOConfig

    cfg = PPOConfig()
    torch.manual_seed(seed)
    start = time.perf_counter()
    env = TransformedEnv(GymEnv("Ant-v5", healthy_reward=cfg.env.healthy_reward, ctrl_cost_weight=0.0,
                                contact_cost_weight=0.0),
                         Compose(DoubleToFloat(), VecNormV2(in_keys=["observation"], decay=0.9999), StepCounter()))
    env.set_seed(seed)
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden, cfg.init_log_std)
    actor = ProbabilisticActor(TensorDictModule(policy, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               spec=env.action_spec, distribution_class=IndependentNormal, return_log_prob=True)
    critic = ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=list(cfg.hidden),
                               activation_class=nn.Tanh), in_keys=["observation"])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                       critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=critic, average_gae=False)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr, eps=1e-5)
    batch = cfg.frames_per_batch
    collector = Collector(env, actor, frames_per_batch=batch, total_frames=frames, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(batch), sampler=SamplerWithoutReplacement(),
                          batch_size=cfg.minibatch_size)
    done = 0
    for data in collector:
        with torch.no_grad():
            data = gae(data)
        buffer.extend(data.reshape(-1))
        for _ in range(cfg.epochs):
            for mb in buffer:
                out = loss(mb)
                total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
                optim.step()
        done += data.numel()
    collector.shutdown()
    wall = time.perf_counter() - start
    return {"frames": done, "wall_s": wall, "fps": done / wall}


def bench_pool(workers: int, designs: int, budget: int) -> dict:
    from robonet.envs.presets import ant_v5_design
    from robonet.evaluation import EvaluationPool
    from robonet.evaluation.ppo import PPOEvaluator

    ant = ant_v5_design()
    with EvaluationPool(PPOEvaluator(), backend="process", num_workers=workers) as pool:
        pool.evaluate([ant] * workers, [64 * (i + 1) for i in range(workers)], seed=0)  # start and warm every worker
        # Identical (design, budget) pairs would be trained once, so the jobs differ by a few timesteps.
        budgets = [budget + 32 * i for i in range(designs)]
        start = time.perf_counter()
        results = pool.evaluate([ant] * designs, budgets, seed=0)
        wall = time.perf_counter() - start
    assert all(r.ok for r in results), [r.error for r in results if not r.ok]
    job_wall = [r.wall_s for r in results]
    # busy: the share of worker-time spent inside evaluations (1.0 = the pool never left a worker idle);
    # job_wall_s rising with the worker count means the workers are competing for cores.
    return {"workers": workers, "designs": designs, "budget": budget, "wall_s": wall,
            "designs_per_min": 60 * designs / wall, "fps": sum(r.timesteps_spent for r in results) / wall,
            "job_wall_s": sum(job_wall) / designs, "busy": sum(job_wall) / (wall * workers)}


def main(argv: list[str] | None = None) -> dict:
    args = parser().parse_args(argv)
    torch.set_num_threads(1)
    load = os.getloadavg()
    out = {"load_before": load}
    print(f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if "a" in args.parts:
        _part_a(out, args)
    if "b" in args.parts:
        _part_b(out, args)
    if "a" in args.parts and "b" in args.parts:
        out["speedup"] = out["evaluator"]["fps"] / out["stock"]["fps"]
        print(f"    ratio (a)/(b)                   : {out['speedup']:7.2f}x")
    if "c" in args.parts:
        _part_c(out, args)
    out["load_after"] = os.getloadavg()
    print(f"load average after: {out['load_after'][0]:.2f} {out['load_after'][1]:.2f} {out['load_after'][2]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


def _part_a(out: dict, args: argparse.Namespace) -> None:
    out["physics"] = bench_physics()
    print(f"    LocomotionEnv alone, 32 envs     : {out['physics']['fps']:7.0f} env steps/s (zero actions)")
    out["evaluator"] = bench_evaluator(args.ppo_frames)
    ev = out["evaluator"]
    print(f"(a) PPOEvaluator, Ant-v5 design     : {ev['fps']:7.0f} frames/s ({ev['frames']} frames in "
          f"{ev['wall_s']:.1f} s; collection {ev['collect_us_per_frame']:.0f} us/frame, "
          f"updates {ev['update_us_per_frame']:.0f} us/frame)")


def _part_b(out: dict, args: argparse.Namespace) -> None:
    out["stock"] = bench_stock(args.stock_frames)
    print(f"(b) stock GymEnv + Collector + loss : {out['stock']['fps']:7.0f} frames/s "
          f"({out['stock']['frames']} frames in {out['stock']['wall_s']:.1f} s)")


def _part_c(out: dict, args: argparse.Namespace) -> None:
    out["pool"] = [bench_pool(w, args.pool_designs, args.pool_budget) for w in (1, 2)]
    for r in out["pool"]:
        print(f"(c) process pool, {r['workers']} worker(s)        : {r['designs_per_min']:7.2f} designs/min "
              f"({r['designs']} x {r['budget']} timesteps in {r['wall_s']:.1f} s, {r['fps']:.0f} frames/s; "
              f"{r['job_wall_s']:.1f} s per design, workers busy {100 * r['busy']:.0f}%)")
    out["pool_scaling"] = out["pool"][1]["designs_per_min"] / out["pool"][0]["designs_per_min"]
    print(f"    ratio 2 workers / 1 worker       : {out['pool_scaling']:7.2f}x")


if __name__ == "__main__":
    main()
