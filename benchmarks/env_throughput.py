"""Env steps per second of LocomotionEnv against the raw physics limit and the Gymnasium/TorchRL baselines.

Run by hand (not in CI)::

    .venv/bin/python benchmarks/env_throughput.py --repeats 3

Rows, all in one process on one core (unless ``--threads``), each driven by one fixed action:
(a) raw ``mujoco.mj_step(model, data, nstep=5)`` on the Ant-v5 design's model, the physics limit;
(b) Gymnasium ``Ant-v5`` ``env.step``; (c) torchrl ``GymEnv("Ant-v5")`` rollout; (d) ``LocomotionEnv``
with the Ant-v5 design at num_envs 1, 16, 64 (rollouts that reset done rows); (e) LocomotionEnv at
num_envs 16 for generated designs of 4, 8, 12 and 16 links, next to raw ``mj_step`` on each one's model.
An env step is one control step (5 physics steps of 0.01 s). Prints the median and the min-max spread.
A generated design that cannot stand ends its episode every few steps, so (e) also reports how often
the env had to reset (each reset re-places the robot: ~0.1 ms per copy).
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault("OMP_NUM_THREADS", "1")

def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=4000, help="env steps per measurement")
    p.add_argument("--repeats", type=int, default=3, help="rounds; each round runs every setup once")
    p.add_argument("--threads", type=int, default=1, help="also measure LocomotionEnv with this many threads")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall: steps per wall second; cpu: per CPU second of this process (a shared machine's "
                         "other tenants then cost less; meaningless for threaded rows)")
    p.add_argument("--checks", action="store_true", help="print the one-off checks quoted in docs/performance.md")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs import GymEnv  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from robonet.envs.design import DesignSpace  # noqa: E402
from robonet.envs.locomotion import LocomotionEnv  # noqa: E402
from robonet.envs.mjcf import compile_model  # noqa: E402
from robonet.envs.presets import ant_v5_design  # noqa: E402
from robonet.envs.presets import random_design as grow_random_design  # noqa: E402

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
ENDS: dict[int, float] = {}  # episode ends per env step of the last timed rollout, by env id
CLOCK = time.perf_counter  # --clock cpu switches to process CPU time (robust to other tenants, single thread)


def fixed_action(nu: int) -> np.ndarray:
    return np.linspace(-0.5, 0.5, nu) if nu > 1 else np.zeros(nu)


def raw_rate(model: mujoco.MjModel, steps: int) -> float:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.ctrl[:] = fixed_action(model.nu)
    mujoco.mj_step(model, data, 5 * 50)  # settle, as the other rows do before timing
    t = CLOCK()
    for _ in range(steps):
        mujoco.mj_step(model, data, 5)
    return steps / (CLOCK() - t)


def gymnasium_rate(steps: int) -> float:
    env = gym.make("Ant-v5")
    env.reset(seed=0)
    a = fixed_action(env.action_space.shape[0])
    for _ in range(50):
        env.step(a)
    t = CLOCK()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    rate = steps / (CLOCK() - t)
    env.close()
    return rate


def rollout_rate(env, steps: int) -> float:
    """Env steps/s of ``env.rollout`` with a fixed action, resetting done rows as PPO's collection does.

    A 50-step rollout first lets the robots land; the timed rollout continues from its last state.
    """
    n = max(1, env.batch_size.numel())
    a = torch.as_tensor(fixed_action(env.action_spec.shape[-1]), dtype=torch.float32)
    a = a.expand(*env.batch_size, -1).contiguous()

    def policy(td):
        return td.set("action", a)

    last = step_mdp(env.rollout(50, policy, break_when_any_done=False)[..., -1])
    t_steps = max(20, steps // n)
    t = CLOCK()
    out = env.rollout(t_steps, policy, break_when_any_done=False, auto_reset=False, tensordict=last)
    rate = t_steps * n / (CLOCK() - t)
    ENDS[id(env)] = out["next", "done"].sum().item() / (t_steps * n)
    return rate


def torchrl_gym_rate(steps: int) -> float:
    env = GymEnv("Ant-v5")
    rate = rollout_rate(env, steps)
    env.close()
    return rate


def locomotion_rate(design, n: int, steps: int, threads: int = 1, integrator: str = "RK4", ends=None) -> float:
    env = LocomotionEnv(design, num_envs=n, seed=0, num_threads=threads, integrator=integrator)
    rate = rollout_rate(env, steps)
    if ends is not None:
        ends.append(ENDS.pop(id(env)))
    env.close()
    return rate


def random_design(num_links: int, seed: int):
    """A design of exactly ``num_links`` links grown at random in the default design space."""
    return grow_random_design(DesignSpace(max_nodes=num_links + 1), num_links + 1, np.random.default_rng(seed))


def checks(steps: int) -> None:
    """One-off figures the docs quote: thread scaling of raw physics, GymEnv with random actions, reset cost."""
    import threading

    model = compile_model(ant_v5_design())
    datas = [mujoco.MjData(model) for _ in range(2)]

    def work(d):
        for _ in range(steps // 2):
            mujoco.mj_step(model, d, 5)

    t = time.perf_counter()
    work(datas[0])
    one = steps // 2 / (time.perf_counter() - t)
    threads = [threading.Thread(target=work, args=(d,)) for d in datas]
    t = time.perf_counter()
    [x.start() for x in threads]
    [x.join() for x in threads]
    two = steps / (time.perf_counter() - t)
    print(f"raw mj_step (wall clock): 1 thread {one:,.0f}, 2 threads {two:,.0f} env steps/s")
    env, a = GymEnv("Ant-v5"), torch.zeros(8)
    for label, pol in (("fixed zero action", lambda td: td.set("action", a)), ("policy=None (random)", None)):
        env.rollout(20, pol, break_when_any_done=False)
        t = time.perf_counter()
        env.rollout(steps // 2, pol, break_when_any_done=False)
        print(f"GymEnv('Ant-v5') rollout, {label}: {steps // 2 / (time.perf_counter() - t):,.0f} env steps/s")
    env = LocomotionEnv(random_design(4, seed=4), num_envs=16, seed=0)
    t = time.perf_counter()
    for _ in range(100):
        env.reset()
    print(f"LocomotionEnv reset of a 4-link design: {(time.perf_counter() - t) / 1600 * 1e3:.3f} ms per copy")


def interleaved(setups: dict, repeats: int) -> dict[str, list[float]]:
    """Run every setup once per round, round after round, so that load from other tenants hits all alike."""
    out: dict[str, list[float]] = {k: [] for k in setups}
    for _ in range(repeats):
        for k, fn in setups.items():
            out[k].append(fn())
    return out


def main() -> None:
    args = parser().parse_args()
    if args.checks:
        checks(args.steps)
        return
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    steps, rep = args.steps, args.repeats
    print(f"load average before: {tuple(round(x, 2) for x in os.getloadavg())}")

    ant = ant_v5_design()
    ant_model = compile_model(ant)
    setups = {
        "(a) raw mj_step, Ant-v5 design (1-core limit)": lambda: raw_rate(ant_model, steps),
        "(b) Gymnasium Ant-v5 env.step": lambda: gymnasium_rate(steps),
        "(c) torchrl GymEnv('Ant-v5') rollout": lambda: torchrl_gym_rate(steps),
    }
    for n in (1, 16, 64):
        setups[f"(d) LocomotionEnv Ant-v5, num_envs={n}"] = lambda n=n: locomotion_rate(ant, n, steps)
    setups["(d) LocomotionEnv Ant-v5, num_envs=16, implicitfast (not the paper's RK4)"] = (
        lambda: locomotion_rate(ant, 16, steps, integrator="implicitfast"))
    if args.threads > 1:
        for n in (16, 64):
            setups[f"(d) LocomotionEnv Ant-v5, num_envs={n}, num_threads={args.threads}"] = (
                lambda n=n: locomotion_rate(ant, n, steps, args.threads))
    res = interleaved(setups, rep)
    a, b, c = (np.array(res[k]) for k in list(setups)[:3])

    print(f"\n{args.clock}-clock env steps/s: median of {rep} interleaved rounds (min-max); ratios are medians of per-round ratios; "
          f"{steps} env steps per measurement; torch threads 1\n")
    print("| setup | env steps/s | spread | / raw (a) | / Gymnasium (b) | / GymEnv (c) |")
    print("|---|---|---|---|---|---|")
    for name, vals in res.items():
        v = np.array(vals)
        print(f"| {name} | {np.median(v):,.0f} | {v.min():,.0f}-{v.max():,.0f} | {np.median(v / a):.2f} | "
              f"{np.median(v / b):.2f} | {np.median(v / c):.2f} |")

    print("\n(e) cost against design size: LocomotionEnv num_envs=16 (1 thread) and raw mj_step on the same model\n")
    print("| links | nu | raw env steps/s | LocomotionEnv env steps/s | ratio | episode ends per 1000 env steps |")
    print("|---|---|---|---|---|---|")
    for k in (4, 8, 12, 16):
        d = random_design(k, seed=k)
        model = compile_model(d)
        ends: list[float] = []
        r = interleaved({"raw": lambda model=model: raw_rate(model, steps),
                         "env": lambda d=d, ends=ends: locomotion_rate(d, 16, steps, ends=ends)}, rep)
        raw, env = np.array(r["raw"]), np.array(r["env"])
        print(f"| {k} | {model.nu} | {np.median(raw):,.0f} | {np.median(env):,.0f} | {np.median(env / raw):.2f} | "
              f"{1000 * np.mean(ends):.0f} |")
    print(f"\nload average after: {tuple(round(x, 2) for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
