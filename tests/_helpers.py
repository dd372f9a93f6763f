"""Small helpers shared by the tests: tiny design spaces, a scripted sampler, a co-design recipe that runs in seconds."""

import json
import os
from pathlib import Path

import pytest
import torch

from robonet.envs.design import DesignSpace, Slot


def small_space():
    """A torso with two slots, links with one: 2 lengths, every other option single."""
    return DesignSpace(max_nodes=3, kinds={"torso": (Slot(), Slot(yaw=180)), "link": (Slot(axis=(0, 1, 0)),)},
                       options={"length": (0.2, 0.4), "size": (0.05,), "gear": (30.0,), "cost": (1.0,)})


def toy_space(max_nodes=8):
    """The toy experiment's space: a fixed neck, 5 lengths x 5 sizes."""
    return DesignSpace(max_nodes=max_nodes, initial=(((0,), (4, 2, 0, 0)),),
                       options={"length": (0.2, 0.3, 0.4, 0.5, 0.6), "size": (0.04, 0.06, 0.08, 0.1, 0.12),
                                "gear": (30.0,), "cost": (1.0,)})


def scripted(actions):
    """A policy that plays per-row action lists (Stop once a row's list is used up)."""
    step = {"t": 0}

    def policy(td):
        t = step["t"]
        td.set("action", torch.tensor([a[t] if t < len(a) else 0 for a in actions]))
        step["t"] += 1
        return td

    return policy


#: The tests' one small PPO: two 128-frame batches of short episodes train in a fraction of a second.
SMALL_PPO = {"num_envs": 4, "steps_per_env": 32, "epochs": 2, "minibatch_size": 64, "env": {"max_episode_steps": 40}}

#: A co-design recipe (as the mapping YAML gives) at a size that runs in seconds: real PPO, serial backend.
TINY = {
    "experiment": "codesign",
    "seed": 0,
    "space": {"max_nodes": 3, "lengths": [0.3, 0.5], "sizes": [0.08], "gears": [60, 120], "costs": [1, 3]},
    "generator": {"batch_size": 4, "iterations": 2, "hidden": 16, "layers": 2, "progress": False,
                  "temperature": {"schedule": {"beta_init": 1.0, "decay": 0.5, "step_size": 1, "delay": 1}}},
    "evaluation": {"backend": "serial", "ppo": SMALL_PPO},
    "budget": {"rule": "cost_coded", "base": 256, "per_cost": 64, "cap": 640, "granularity": 128},
    "rewards": [{"name": "rate", "mode": "projected", "full_budget": 2000},
                {"name": "cost_penalty", "weight": 1.0},
                {"name": "log_reward", "kind": "exp", "scale": 0.05}],
    # K above the cap (never a candidate budget); no second look and no quality trainings (the tests
    # of those ask for them), so that a tiny run's final stage is its two K-trainings
    "final": {"budget": 768, "top_k": 2, "finalists": 2, "quality_seeds": 0},
}


def worked_rollout(env):
    """Three scripted trajectories of ``small_space()``'s env (batch 3) with terminal log R (2, -1, 0.5).

    Row 0 attaches torso-(0,)-(0,0), then Stop is forced at the node limit; row 1 stops at once;
    row 2 attaches two arms to the torso (2 removable leaves at the end). Returns ``(td, log_r)``.
    """
    o0, o1 = (0, 0, 0, 0), (1, 0, 0, 0)
    acts = [[env.encode_action(0, 0, o1), env.encode_action(1, 0, o0)], [],
            [env.encode_action(0, 0, o0), env.encode_action(0, 1, o1)]]
    td = env.rollout(4, scripted(acts), break_when_any_done=False, break_when_all_done=True)
    log_r = torch.tensor([2.0, -1.0, 0.5])
    terminal = torch.tensor([[False, False, True], [True, False, False], [False, False, True]])
    td["next", "reward"] = torch.where(terminal, log_r[:, None], 0.0)[..., None]
    return td, log_r


def finished_codesign_run(path, seed, best_return, best_distance, workers=1, weight=20.0, terrain="flat",
                          overrides=(), quality=None):
    """A finished quick run's files that ``robonet compare`` reads, written the way a run writes them
    (``quality``: its best design's quality, the mean return of its quality trainings, at distance / 2)."""
    from robonet.core import config as cfg

    path.mkdir(parents=True)
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "flat.yaml"
    c = cfg.resolve(recipe, ["quick"], [f"seed={seed}", f"evaluation.workers={workers}", f"terrain={{name: {terrain}}}",
                                        f"rewards=[{{name: rate}}, {{name: cost_penalty, weight: {weight}}}, {{name: log_reward}}]",
                                        *overrides])
    cfg.save_config(c, path / "config.yaml")
    best = [{"final_return": best_return, "final_distance": best_distance}]
    summary = {"best": best, "total_timesteps": 1000 + seed, "wall_s": 60.0}
    if quality is not None:
        summary["design_quality"] = {"seeds": 3, "return_mean": quality, "return_se": 5.0,
                                     "distance_mean": best_distance / 2, "distance_se": 0.1}
    (path / "summary.json").write_text(json.dumps(summary))
    rows = [f"{i},{10.0 * i},{best_return / 2}" for i in range(1, 5)]   # median scores 10..40 over 4 iterations
    (path / "metrics.csv").write_text("\n".join(["iteration,score_median,best_return_so_far", *rows]) + "\n")


def finished_training(path, seed, best_return, terrain="flat"):
    """The ``result.json`` that ``robonet train-design`` writes for the Ant-v5 design (distance = return / 50)."""
    from robonet.envs import ant_v5_design
    from robonet.evaluation import EvaluationResult

    design = ant_v5_design()
    r = EvaluationResult(design.key, design.to_json(), terrain, 100_000, seed, evaluator="ppo-x",
                         final_return=best_return, final_distance=best_return / 50, timesteps_spent=100_000, wall_s=30.0)
    path.mkdir(parents=True)
    (path / "result.json").write_text(json.dumps(r.to_dict()))


def check_log_reward_key_moves(loss, td, loss_key):
    """The loss reads its log-reward from wherever ``set_keys`` points it, the TorchRL way, and an
    unknown key name is refused; ``td`` is the batch it was just evaluated on."""
    import pytest

    expected = loss(td)[loss_key].item()
    td["next", "log_r"] = td["next", "reward"]
    td["next", "reward"] = torch.zeros_like(td["next", "reward"])
    loss.set_keys(log_reward=("next", "log_r"))
    assert loss(td)[loss_key].item() == pytest.approx(expected)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(nonsense="x")


def _gl_available() -> bool:
    import mujoco

    try:
        with mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 16, 16):
            return True
    except Exception:  # noqa: BLE001 - no GL context on this machine
        return False


#: A test that renders with MuJoCo (EGL on the CPU here): skipped, saying why, where no GL context can be made.
needs_gl = pytest.mark.skipif(not _gl_available(), reason=f"no GL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
