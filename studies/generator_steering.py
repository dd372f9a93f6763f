"""How far a quick co-design's generator moves towards high rewards in its 12 iterations.

A co-design run's generator is trained on ``iterations x batch_size`` scored designs (12 x 16 at
the quick scale). Whether it then proposes better designs than it did untrained depends on how
much it learns per batch (``generator.updates``, ``replay``, ``lr``) and on how flat the sampling
temperature keeps it, and measuring that with real evaluations costs a 15-minute run per seed.
Here the evaluations are replaced by a known reward of the design alone, so the same question
costs seconds: the generator is built from the recipe and its profiles by ``robonet run``'s own
``robonet.experiments.recipe.build`` (its seed, its temperature schedule, its optimiser) and trained for the
recipe's iterations on

    log R(x) = spread * z(mean link length of x) + noise * N(0, 1),

``z`` standardised over uniformly random designs, so that ``spread`` is the log-reward's standard
deviation between random designs and ``noise`` that of one evaluation (a quick evaluation's
scores have a signal/noise near 1). Longer links are a stand-in for "better", chosen because it
does not depend on the number of links (the untrained generator grows smaller designs than
uniform sampling does): what is measured is the generator's response to *a* reward of that
spread, not to locomotion.

Printed per setting, mean ± s.e. over ``--seeds``: the noise-free ``z`` of an on-policy batch of
``--final-batch`` designs at temperature 1 after training, minus that of the same seed's untrained
generator (0: it learnt nothing; random search is 0 by definition), and the fraction of that batch
in the top decile of random designs (random search: 0.10). Each setting is one ``--set`` list,
separated by ``--setting``; the first is the baseline and the ratio of the others' gain to it is
printed. Measures no speed.

    python studies/generator_steering.py recipes/flat.yaml --profile quick \
        --setting --setting generator.updates=8 generator.replay=16 --seeds 5
"""

from __future__ import annotations

import argparse
import statistics
import tempfile

from robonet.core import config as cfg
from robonet.core.stats import format_mean_se, mean_se


def mean_length(designs):
    """The mean length of a design's links (the torso's own design has none: 0), a float64 tensor."""
    import torch

    return torch.tensor([statistics.fmean([d.value(p, "length") for p in d.paths if p] or [0.0]) for d in designs],
                        dtype=torch.float64)


def standardiser(trainer, n: int = 2048):
    """Mean, std and top-decile threshold of the mean link length over uniformly random designs."""
    _, designs = trainer.sample(n, uniform=True)
    x = mean_length(designs)
    return float(x.mean()), float(x.std()), float(x.quantile(0.9))


def run_setting(recipe: str, profiles: list[str], sets: list[str], seed: int, spread: float, noise: float,
                final_batch: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory(prefix="generator-steering-") as scratch:
        # The evaluation pools build makes are never used here; serial ones start no workers.
        config = cfg.resolve(recipe, profiles, [*sets, f"seed={seed}", "evaluation.backend=serial"])
        from robonet.experiments.recipe import build

        parts = build(config, scratch)
        try:
            return steer(config, parts, seed, spread, noise, final_batch)
        finally:
            for pool in (parts.pool, parts.final_pool, parts.codesign.final_shared_pool):
                if pool is not None:
                    pool.close()
            parts.archive.close()
            parts.final_pool.archive.close()


def steer(config, parts, seed: int, spread: float, noise: float, final_batch: int) -> tuple[float, float]:
    import torch

    g = config.generator
    mean, std, top = standardiser(g.make_trainer(parts.space, 10_000 + seed, 1.0))   # its own random stream
    trainer = parts.trainer
    noise_rng = torch.Generator().manual_seed(10_000 + seed)

    def on_policy_z():
        _, designs = trainer.sample(final_batch, temperature=1.0)
        x = mean_length(designs)
        return float(((x - mean) / std).mean()), float((x >= top).double().mean())

    before, _ = on_policy_z()
    for _ in range(g.iterations):
        trajectories, designs = trainer.sample()
        z = (mean_length(designs) - mean) / std
        log_reward = spread * z + noise * torch.randn(len(designs), generator=noise_rng, dtype=torch.float64)
        if g.sampler == "transform2act":
            trainer.train_step(trajectories, (log_reward * 50).tolist())
        else:
            trainer.train_step(trajectories, log_reward.float())
        parts.codesign.step_schedules()   # the temperature's (and the reward's, unused here)
    after, top_share = on_policy_z()
    return after - before, top_share


def mean_se_text(xs: list[float], sign: str = "+") -> str:
    mean, se = mean_se(xs)
    return ("+" if sign == "+" and mean >= 0 else "") + format_mean_se(mean, se, digits=3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recipe")
    p.add_argument("--profile", action="append", default=[])
    p.add_argument("--setting", nargs="*", action="append", default=None,
                   help="one setting: key=value overrides (none: the recipe as it is); repeat for more")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--spread", type=float, default=2.0, help="std of log R between random designs")
    p.add_argument("--noise", type=float, default=2.0, help="std of log R between evaluations of one design")
    p.add_argument("--final-batch", type=int, default=64)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    settings = args.setting or [[]]
    print(f"{args.recipe} {' '.join('--profile ' + q for q in args.profile)}: spread {args.spread}, "
          f"noise {args.noise}, seeds 0-{args.seeds - 1}")
    print("| setting | gain in z (mean ± s.e.) | top-decile share | gain / baseline's |")
    print("|---|---|---|---|")
    base = None
    for sets in settings:
        gains, shares = zip(*(run_setting(args.recipe, args.profile, sets, s, args.spread, args.noise,
                                          args.final_batch) for s in range(args.seeds)))
        gain = statistics.mean(gains)
        base = gain if base is None else base
        ratio = f"{gain / base:.1f}x" if base and abs(base) > 1e-9 else "n/a"
        print(f"| {' '.join(sets) or 'as the recipe'} | {mean_se_text(list(gains))} | {mean_se_text(list(shares), sign='')} | {ratio} |",
              flush=True)


if __name__ == "__main__":
    main()
