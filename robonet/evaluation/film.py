"""Film a trained policy walking: the policy drives its design in the design's Gymnasium env.

The policy (:func:`~robonet.evaluation.networks.load_policy`, the mean action) drives its design in
the Gymnasium env of the design (:class:`~robonet.envs.gym_env.DesignGymEnv`, the task it was
trained on, with the settings its file records) on its terrain, and a camera that follows the
robot from the side of its forward direction (:class:`~robonet.envs.camera.FrameRenderer`) films
it. When the robot falls (its torso touches the ground) or the episode reaches its step limit, the
env is reset and filming goes on, so the video always has the frames asked for. A GIF is written
with Pillow; an MP4 is H.264 (yuv420p) through imageio's ffmpeg writer (imageio-ffmpeg, a dependency).
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from robonet.envs.design import RobotDesign
from robonet.envs.terrains import Terrain

VIDEO_SUFFIXES = (".gif", ".mp4")


@dataclass
class PlayedPolicy:
    """What was filmed: the frames written, the episodes begun, and the best forward distance of one."""

    path: Path
    frames: int
    fps: float
    episodes: int
    falls: int
    best_distance: float


def mp4_writer_available() -> bool:
    """Whether imageio can write MP4 here: imageio-ffmpeg (a dependency, so missing only in a partial install)."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def play(state: dict[str, Any], design: RobotDesign, terrain: str | Terrain, output: str | Path, *,
         frames: int = 200, fps: float | None = None, width: int = 480, height: int = 360, seed: int = 0,
         progress: bool = True) -> PlayedPolicy:
    """Film the policy ``state`` driving ``design`` on ``terrain`` for ``frames`` frames into ``output``.

    Args:
        state: a policy file's content (:func:`~robonet.evaluation.networks.load_policy`).
        design: the robot the policy was trained for.
        terrain: where it walks (its forward direction orients the camera).
        output: a ``.gif`` or ``.mp4`` path.
        frames: frames to film (the env resets after a fall, so there are always this many).
        fps: frames per second of the video (default: the env's, real time).
        width, height: the frame size in pixels.
        seed: seeds the spawn noise of the first episode.
        progress: show a progress bar.
    """
    from robonet.envs.gym_env import DesignGymEnv
    from robonet.envs.locomotion_settings import LocomotionSettings
    from robonet.evaluation.networks import policy_from_state

    output = Path(output)
    if output.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"output {str(output)!r}: a video is written as {' or '.join(VIDEO_SUFFIXES)}")
    if output.suffix.lower() == ".mp4" and not mp4_writer_available():
        raise ValueError(f"output {str(output)!r}: writing .mp4 needs an ffmpeg writer for imageio "
                         f"(pip install imageio-ffmpeg); write a .gif instead")
    settings = LocomotionSettings.from_dict(state["config"].get("env", {}))
    env = DesignGymEnv(design, terrain, render_mode="rgb_array", width=width, height=height, settings=settings)
    if env.observation_space.shape[0] != state["obs_dim"] or env.action_space.shape[0] != state["action_dim"]:
        env.close()
        raise ValueError(f"the policy expects {state['obs_dim']} observations and {state['action_dim']} actions, "
                         f"but the design on this terrain has {env.observation_space.shape[0]} and "
                         f"{env.action_space.shape[0]}: is it the policy of this design?")
    policy = policy_from_state(state)
    fps = float(fps or env.metadata["render_fps"])
    episodes, falls, best = 1, 0, 0.0
    images = []
    try:
        obs, _ = env.reset(seed=seed)
        for _ in tqdm(range(frames), desc="play", unit="frame", disable=not progress, leave=False):
            images.append(_compact(env.render(), output))
            with torch.no_grad():
                action = policy(torch.from_numpy(obs)).numpy()
            obs, _, terminated, truncated, info = env.step(action)
            best = max(best, info["forward_distance"])
            if terminated or truncated:
                falls += int(terminated)
                episodes += 1
                obs, _ = env.reset()
    finally:
        env.close()
    _write(images, output, fps)
    return PlayedPolicy(output, len(images), fps, episodes, falls, best)


def _compact(frame: np.ndarray, output: Path):
    """GIF frames are palette images at once (a seventh of the memory of RGB); MP4 frames stay RGB."""
    if output.suffix.lower() != ".gif":
        return frame
    from PIL import Image

    return Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.FASTOCTREE)


def _write(images: list, output: Path, fps: float) -> None:
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.tmp{output.suffix}")
    try:
        if output.suffix.lower() == ".gif":
            images[0].save(tmp, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0,
                           optimize=False)
        else:
            import imageio.v2 as imageio

            # H.264 in yuv420p: what every browser and player opens (an HTML report's <video> included).
            # yuv420p needs even sides; macro_block_size=2 pads an odd one by a pixel, not up to 16.
            with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p",
                                    macro_block_size=2, ffmpeg_log_level="error") as writer:
                for frame in images:
                    writer.append_data(frame)
        tmp.replace(output)  # a reader never sees half a video
    finally:
        tmp.unlink(missing_ok=True)
