"""The exactness grid: every space × reward × objective of ``robonet.gflownet.exactness``, at the recipe defaults.

    OMP_NUM_THREADS=1 .venv/bin/python studies/exactness.py [--iterations 1000] [--jobs 2]
        [--spaces pair tripod] [--rewards additive] [--losses tb subtb db] [--set key=value] [--json out.json]

Each pair trains a fresh generator (``GeneratorConfig`` defaults, seed 0, ``--set`` overrides a
field) for ``--iterations`` iterations and reports the exact terminal distribution's total
variation from R/Z, 10,000 on-policy samples' TV against a perfect sampler's noise floor at the
same count, and log Z's error. The targets: TV_exact <= 0.03, TV_samples <= 1.5 x floor, |log Z
error| <= 0.1; ``ok`` says whether a row meets all three. Pairs run in ``--jobs`` processes, one
torch thread each.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor

TARGETS = {"tv_exact": 0.03, "sample_ratio": 1.5, "log_z_error": 0.1}


def run_pair(space: str, reward: str, loss: str, iterations: int, overrides: dict) -> dict:
    import torch

    from robonet.core.config import from_dict
    from robonet.gflownet.config import GeneratorConfig
    from robonet.gflownet.exactness import REWARDS, SPACES, batched, check

    torch.set_num_threads(1)
    cfg = from_dict(GeneratorConfig, {**overrides, "loss": loss, "iterations": iterations}, "generator")
    built = SPACES[space]()
    trainer = cfg.make_trainer(built, 0, cfg.temperature)
    out = check(trainer, batched(REWARDS[reward](built)), iterations)
    out["sample_ratio"] = out["tv_samples"] / out["noise_floor"]
    out["ok"] = (out["tv_exact"] <= TARGETS["tv_exact"] and out["sample_ratio"] <= TARGETS["sample_ratio"]
                 and abs(out["log_z_error"]) <= TARGETS["log_z_error"])
    return {"space": space, "reward": reward, "loss": loss, **out}


def parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = json.loads(value) if value[:1] in "[{0123456789-.tfn" else value
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--spaces", nargs="+", default=None,
                    help="spaces of robonet.gflownet.exactness.SPACES (default: all)")
    ap.add_argument("--rewards", nargs="+", default=None,
                    help="rewards of robonet.gflownet.exactness.REWARDS (default: all)")
    ap.add_argument("--losses", nargs="+", default=["tb", "subtb", "db"], choices=["tb", "subtb", "db"])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="a GeneratorConfig field")
    ap.add_argument("--json", default=None, help="also write every row to this JSON file")
    args = ap.parse_args()
    from robonet.gflownet.exactness import REWARDS, SPACES  # torch: imported once the arguments are read

    for name, given, known in (("--spaces", args.spaces, SPACES), ("--rewards", args.rewards, REWARDS)):
        unknown = [x for x in given or () if x not in known]
        if unknown:
            ap.error(f"{name}: unknown {', '.join(unknown)}; choose from {', '.join(known)}")
    args.spaces, args.rewards = args.spaces or list(SPACES), args.rewards or list(REWARDS)
    overrides = parse_set(args.set)
    pairs = [(s, r, lo) for s in args.spaces for r in args.rewards for lo in args.losses]
    print(f"{'space':7} {'reward':11} {'loss':5} {'designs':>7} {'TV exact':>8} {'TV 10k':>7} {'floor':>6} "
          f"{'ratio':>5} {'log Z err':>9} {'train s':>7}  ok", flush=True)
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(run_pair, *p, args.iterations, overrides) for p in pairs]
        for f in futures:
            r = f.result()
            rows.append(r)
            print(f"{r['space']:7} {r['reward']:11} {r['loss']:5} {r['designs']:7d} {r['tv_exact']:8.4f} "
                  f"{r['tv_samples']:7.4f} {r['noise_floor']:6.4f} {r['sample_ratio']:5.2f} {r['log_z_error']:+9.4f} "
                  f"{r['train_s']:7.1f}  {'yes' if r['ok'] else 'NO'}", flush=True)
    print(f"{sum(r['ok'] for r in rows)}/{len(rows)} pairs meet every target")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"overrides": overrides, "iterations": args.iterations, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
