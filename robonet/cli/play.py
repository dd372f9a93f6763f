"""Watch a trained policy walk: ``robonet play RUN_DIR|TRAIN_DIR|POLICY.pt -o FILE.gif|FILE.mp4``.

The policy (:func:`~robonet.evaluation.networks.load_policy`, the mean action) drives its design in
the Gymnasium env of the design (:class:`~robonet.envs.gym_env.DesignGymEnv`, the task it was
trained on, with the settings its file records) on its terrain, and a camera that follows the
robot from the side of its forward direction (:class:`~robonet.envs.camera.FrameRenderer`) films
it. Where the policy comes from:

* a co-design run directory: the policy of its best finally trained design (``--rank`` picks
  another), on the run's terrain;
* a ``robonet train-design`` directory: its ``policy.pt``;
* a policy file (``*.pt``, written by ``save_policy``): the design and terrain it records.

When the robot falls (its torso touches the ground) or the episode reaches its step limit, the
env is reset and filming goes on, so the video always has ``--frames`` frames. A GIF is written
with Pillow; an MP4 is H.264 through imageio-ffmpeg (a dependency; where it is missing, ``-o
FILE.mp4`` is refused in one line before anything is rendered).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robonet.core import plugins

if TYPE_CHECKING:   # the command line builds its parser (and answers --help) before it imports MuJoCo or torch
    from robonet.envs.design import RobotDesign
    from robonet.envs.terrains import Terrain
from robonet.rundir import checks


def check_output(path: str | Path, flag: str = "-o/--output") -> Path:
    """The video file to write: ``.gif``, or ``.mp4`` where a writer for it is installed."""
    from robonet.evaluation.film import VIDEO_SUFFIXES, mp4_writer_available

    path = checks.output_file(path, flag, suffixes=VIDEO_SUFFIXES)
    if path.suffix.lower() == ".mp4" and not mp4_writer_available():
        raise ValueError(f"{flag} {str(path)!r}: writing .mp4 needs imageio-ffmpeg, which is not installed "
                         f"(pip install imageio-ffmpeg); write a .gif instead")
    return path


def _policy_file(path: Path) -> dict[str, Any]:
    from robonet.evaluation.networks import load_policy

    if not path.is_file():
        raise FileNotFoundError(f"policy file {str(path)!r} does not exist")
    try:
        state = load_policy(path)
    except (ValueError, OSError):
        raise
    except Exception as err:  # noqa: BLE001 - not a torch file at all: one line, not a traceback
        raise ValueError(f"{str(path)!r} is not a robonet policy file (written by save_policy): "
                         f"{type(err).__name__}") from None
    if "design_json" not in state:
        raise ValueError(f"policy file {str(path)!r} records no design (design_json); it was not written by save_policy")
    # The modules that registered its terrain (a user's), recorded by save_policy: no --import needed.
    plugins.load(state.get("imports") or [], what=f"policy file {str(path)!r}: imports entry")
    return state


def resolve_source(source: str | Path, rank: int = 1) -> tuple[dict[str, Any], RobotDesign, Terrain, str]:
    """(policy state, design, terrain, what it is) of a run directory, a train-design directory or a policy file."""
    from robonet.envs.design import RobotDesign

    path = Path(source)
    if not path.exists():
        raise FileNotFoundError(f"{str(source)!r} does not exist; give a run directory, a train-design "
                                f"directory or a policy file (.pt)")
    if path.is_dir() and (path / "summary.json").is_file():
        return _from_run(path, rank)
    if path.is_dir() and (path / "policy.pt").is_file():
        if rank != 1:
            raise ValueError(f"--rank {rank}: a train-design directory holds one policy; --rank applies to run directories")
        state = _policy_file(path / "policy.pt")
        return state, RobotDesign.from_json(state["design_json"]), _terrain(state["terrain"]), f"{path}/policy.pt"
    if path.is_dir():
        raise ValueError(f"{str(source)!r} holds neither summary.json (a finished co-design run) nor policy.pt "
                         f"(a train-design result)")
    if rank != 1:
        raise ValueError(f"--rank {rank}: a policy file holds one policy; --rank applies to run directories")
    state = _policy_file(path)
    return state, RobotDesign.from_json(state["design_json"]), _terrain(state["terrain"]), str(path)


def _terrain(name: str) -> Terrain:
    from robonet.envs.terrains import resolve_terrain

    return resolve_terrain(checks.terrain_option(name, what="the policy's terrain"))


def _from_run(run_dir: Path, rank: int):
    from robonet.rundir.records import (
        read_best,
        run_terrain,  # the run's terrain, as report and export read it
    )

    best = read_best(run_dir)
    if not best:
        raise ValueError(f"run {str(run_dir)!r} lists no finally trained design in its summary.json")
    if rank > len(best):
        raise ValueError(f"--rank {rank} is not allowed: run {str(run_dir)!r} lists {len(best)} designs (1-{len(best)})")
    entry, design = best[rank - 1]
    if not entry.get("policy"):
        raise ValueError(f"run {str(run_dir)!r}: design #{rank} has no saved policy (its final training was "
                         f"skipped or failed: final.budget 0?); `robonet train-design` can train one")
    policy = run_dir / entry["policy"]
    return _policy_file(policy), design, run_terrain(run_dir), str(policy)


# -- command line ------------------------------------------------------------------------------
def add_cli(subparsers, parents=()) -> argparse.ArgumentParser:
    """Add ``play`` to an ``argparse`` subparsers object (``robonet/cli.py`` wires it in, with the common flags)."""
    p = subparsers.add_parser("play", parents=list(parents), help="film a trained policy walking (GIF or MP4)",
                              description="Film a trained policy walking on its terrain, with a camera that "
                                          "follows the robot: a co-design run's best design, a train-design "
                                          "directory's policy, or a policy file.")
    p.add_argument("source", help="a co-design run directory, a train-design directory or a policy file (.pt)")
    p.add_argument("-o", "--output", required=True, help="the video to write: FILE.mp4 (H.264) or FILE.gif")
    p.add_argument("--frames", type=checks.count_arg, default=200, help="frames to film (default 200: 10 s at 20 fps)")
    p.add_argument("--fps", type=_fps_arg, default=None, help="frames per second (default: the env's, 20: real time)")
    p.add_argument("--rank", type=checks.count_arg, default=1, help="which of a run's best designs (default 1: the best)")
    checks.add_terrain_arguments(p, "film on this terrain instead of the policy's own")
    p.add_argument("--size", type=_size_arg, default=(480, 360), metavar="WxH", help="frame size (default 480x360)")
    p.add_argument("--seed", type=checks.seed_arg, default=0, help="seeds the spawn noise (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_cli)
    return p


def _fps_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 240:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; give frames per second in (0, 240]")
    return value


def _size_arg(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and 16 <= int(p) <= 4096 for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; give WIDTHxHEIGHT in pixels, each 16-4096, e.g. 480x360")
    return int(parts[0]), int(parts[1])


def run_cli(args: argparse.Namespace) -> int:
    """``robonet play``: the source, the terrain and the output are checked before anything is rendered."""
    from robonet.envs.terrains import resolve_terrain
    from robonet.evaluation.film import play

    output = check_output(args.output)
    state, design, terrain, what = resolve_source(args.source, args.rank)   # its imports first: they may
    given = checks.terrain_of_args(args)                                     # register --terrain's terrain
    if given is not None:
        terrain = resolve_terrain(given)
    width, height = args.size
    played = play(state, design, terrain, output, frames=args.frames, fps=args.fps, width=width, height=height,
                  seed=args.seed, progress=not args.quiet)
    falls = f", fell {played.falls} time{'s' if played.falls != 1 else ''}" if played.falls else ""
    print(f"wrote {output} ({played.frames} frames, {played.frames / played.fps:.1f} s at {played.fps:g} fps) of "
          f"{what} on {terrain.name}: best forward distance {played.best_distance:.2f} m{falls}")
    return 0
