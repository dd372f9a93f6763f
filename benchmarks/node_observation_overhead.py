"""What per-node observations and the shared graph actor-critic cost, next to today's flat path.

Run by hand (not in CI)::

    .venv/bin/python benchmarks/node_observation_overhead.py --repeats 5

(a) ``LocomotionEnv`` env steps/s with ``node_observations`` off and on, in the same process and
interleaved round by round (so load from other tenants hits both alike), for the Ant-v5 design
and a generated 8-link design, 32 envs, driven by ``step_and_maybe_reset`` with a fixed action as
PPO's collection drives it; the ratio on/off is the median of the per-round ratios.
(b) ``GraphActorCritic`` on one batch of 32 envs × 8 different designs of one space (256 trees,
padded to ``max_nodes``): a collection step (actor forward, a sample and its log-prob; critic
forward), the same with one shared trunk, and a gradient step on a 512-frame minibatch (the
default and a small variant); next to
the flat PPO's 64×64 MLPs run once per design on its 32 envs, and their gradient step. Costs are per call and per
design-step (÷ 256). One torch thread.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=100, help="batched env steps per measurement (×32 env steps)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved rounds / timed network calls")
    return p


if __name__ == "__main__":
    parser().parse_args()   # --help and bad arguments answer here, before the heavy imports below

import numpy as np  # noqa: E402
import torch  # noqa: E402

from robonet.envs import DesignSpace, ant_v5_design, ant_v5_space, random_design  # noqa: E402
from robonet.envs.locomotion import LocomotionEnv  # noqa: E402
from robonet.envs.node_observation import GRAPH_KEYS  # noqa: E402
from robonet.evaluation.graph_actor_critic import GraphActorCritic, MaskedNormal  # noqa: E402
from robonet.evaluation.networks import GaussianPolicy, critic_net  # noqa: E402

torch.set_num_threads(1)


def env_rate(design, nodes: bool, steps: int, num_envs: int = 32) -> float:
    env = LocomotionEnv(design, num_envs=num_envs, seed=0, node_observations=nodes)
    a = torch.linspace(-0.5, 0.5, env.action_dim).expand(num_envs, -1).contiguous()
    td = env.reset()
    for _ in range(20):  # let the robots land
        td = env.step_and_maybe_reset(td.set("action", a))[1]
    t = time.perf_counter()
    for _ in range(steps):
        td = env.step_and_maybe_reset(td.set("action", a))[1]
    rate = steps * num_envs / (time.perf_counter() - t)
    env.close()
    return rate


def timed(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls, after two warm-up calls."""
    fn(), fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def design_batch(space: DesignSpace, designs, num_envs: int = 32):
    tds = []
    for i, d in enumerate(designs):
        env = LocomotionEnv(d, num_envs=num_envs, seed=i, node_observations=True)
        td = env.reset()
        for _ in range(5):
            td = env.step_and_maybe_reset(env.rand_action(td))[1]
        tds.append(td.select(*GRAPH_KEYS, "observation"))
    return tds


def network_costs(space, designs, repeats: int) -> None:
    tds = design_batch(space, designs)
    batch = torch.cat([td.exclude("observation") for td in tds])
    args = [batch[k] for k in GRAPH_KEYS]
    M = batch.shape[0]
    rows = []
    for label, kwargs in (("separate trunks (default)", {}), ("shared trunk", {"shared_trunk": True})):
        torch.manual_seed(0)
        model = GraphActorCritic(space.max_nodes, space.max_slots, **kwargs)
        model.update_normalizer(batch["node_obs"], batch["root_obs"], batch["node_mask"], batch["node_type"])

        @torch.no_grad()
        def collect(model=model):
            loc, scale, value = model(*args)
            dist = MaskedNormal(loc, scale, batch["actuator_mask"])
            dist.log_prob(dist.sample())

        rows.append((f"graph actor-critic, {label}: collection step", timed(collect, repeats)))
    mb = torch.cat([batch, batch])[:512]
    mb_args = [mb[k] for k in GRAPH_KEYS]
    action = torch.zeros(512, space.max_nodes - 1)
    for label, kwargs in (("default (hidden 64, 2 rounds, separate trunks)", {}),
                          ("hidden 32, 1 round, shared trunk", {"hidden": 32, "rounds": 1, "shared_trunk": True})):
        torch.manual_seed(0)
        model = GraphActorCritic(space.max_nodes, space.max_slots, **kwargs)
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)

        def train_step(model=model, opt=opt):
            loc, scale, value = model(*mb_args)
            loss = -MaskedNormal(loc, scale, mb["actuator_mask"]).log_prob(action).mean() + value.square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        rows.append((f"graph actor-critic, {label}: gradient step, 512-frame minibatch", timed(train_step, repeats)))
    flat = [(GaussianPolicy(td["observation"].shape[-1], int(td["actuator_mask"][0].sum()), (64, 64), -1.0),
             critic_net(td["observation"].shape[-1], (64, 64)), td["observation"]) for td in tds]

    @torch.no_grad()
    def flat_collect():
        for policy, critic, obs in flat:
            loc, scale = policy(obs)
            critic(obs)
            torch.distributions.Normal(loc, scale).sample()

    rows.append((f"flat PPO MLPs, one call per design ({len(designs)} calls)", timed(flat_collect, repeats)))
    policy, critic, obs = flat[0]
    obs = torch.cat([obs] * 16)[:512]
    flat_opt = torch.optim.Adam([*policy.parameters(), *critic.parameters()], lr=1e-4)

    def flat_train_step():
        loc, scale = policy(obs)
        loss = -torch.distributions.Normal(loc, scale).log_prob(torch.zeros_like(loc)).sum(-1).mean() + \
            critic(obs).square().mean()
        flat_opt.zero_grad()
        loss.backward()
        flat_opt.step()

    rows.append(("flat PPO MLPs: gradient step, 512-frame minibatch", timed(flat_train_step, repeats)))
    print(f"\n(b) networks on {len(designs)} designs × 32 envs = {M} trees, max_nodes={space.max_nodes}\n")
    print("| what | ms per call | µs per design-step |")
    print("|---|---|---|")
    for name, s in rows:
        per = s / (512 if "minibatch" in name else M)
        print(f"| {name} | {s * 1e3:.2f} | {per * 1e6:.1f}{' (per frame)' if 'minibatch' in name else ''} |")


def main() -> None:
    args = parser().parse_args()
    print(f"load average before: {tuple(round(x, 2) for x in os.getloadavg())}")
    designs = {"Ant-v5 design": ant_v5_design(),
               "generated, 8 links": random_design(DesignSpace(max_nodes=9), 9, np.random.default_rng(8))}
    print("\n(a) LocomotionEnv, 32 envs, env steps/s (median of interleaved rounds)\n")
    print("| design | off | on | on / off (median of per-round ratios) |")
    print("|---|---|---|---|")
    for name, d in designs.items():
        off, on = [], []
        for _ in range(args.repeats):
            off.append(env_rate(d, False, args.steps))
            on.append(env_rate(d, True, args.steps))
        off, on = np.array(off), np.array(on)
        print(f"| {name} | {np.median(off):,.0f} | {np.median(on):,.0f} | {np.median(on / off):.3f} |")
    ant = ant_v5_design()
    variants = [ant, ant.remove((0, 0, 0)), ant.remove((1, 0, 0)).remove((1, 0)), ant.remove((2, 0, 0)),
                ant.remove((3, 0, 0)).remove((3, 0)).remove((3,)), ant.remove((0, 0, 0)).remove((2, 0, 0)),
                ant.remove((1, 0, 0)).remove((3, 0, 0)), ant.remove((0, 0, 0)).remove((0, 0)).remove((0,))]
    network_costs(ant_v5_space(), variants, max(args.repeats, 5))
    space = DesignSpace()
    rng = np.random.default_rng(0)
    network_costs(space, [random_design(space, int(k), rng) for k in (4, 5, 6, 6, 7, 7, 8, 8)], max(args.repeats, 5))
    print(f"\nload average after: {tuple(round(x, 2) for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
