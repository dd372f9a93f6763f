"""Checks of a user's terrain and body plan in the real physics, before anything trains on them.

Both mistakes they catch run without a word otherwise: a floor without ``conaffinity=1`` lets
the robot fall forever (never terminated, paid the healthy reward), and a torso its legs cannot
hold clear of the ground ends every episode at once (the fall check is the torso touching the
ground), so the whole search learns nothing. Each check costs a fraction of a second.
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
import torch

from robonet.envs.design import DesignSpace, RobotDesign
from robonet.envs.locomotion import LocomotionEnv, LocomotionSettings
from robonet.envs.mjcf import compile_model
from robonet.envs.terrains import TERRAINS, Terrain, resolve_terrain

#: How far the terrain's surface may lie from ``height()`` (metres) before the two disagree.
HEIGHT_TOLERANCE = 1e-3
#: A zero-action episode this short (control steps) means the torso was on the ground from the start.
AT_ONCE_STEPS = 2


def check_terrain(terrain: str | Terrain | dict, *, extent: float = 8.0, points: int = 9) -> Terrain:
    """The terrain, if its geoms hold a robot up where :meth:`Terrain.height` says the ground is.

    Casts rays down at the terrain's geoms on a ``points`` × ``points`` grid of ``extent`` metres
    around the spawn (a robot of the torso alone is compiled with it, and left out of the rays).
    Raises a one-line ValueError naming the terrain and the point when no geom lies under a point,
    when the geom there does not collide with the robot (``conaffinity`` forgotten: the robot would
    fall through it), or when the surface is not at ``height(x, y)`` (a riser or an edge within
    2 cm is forgiven: the ray may graze it). Cached per terrain, so using it again costs nothing.
    """
    return _check_terrain(resolve_terrain(terrain), float(extent), int(points))


@functools.lru_cache(maxsize=64)
def _check_terrain(terrain: Terrain, extent: float, points: int) -> Terrain:
    try:   # the terrain's own code runs here: its errors are placed by its name and parameters
        model = compile_model(DesignSpace(max_nodes=1).initial_design(), terrain)
    except Exception as err:
        raise TERRAINS.failed(terrain.name, terrain.params, err, what="add_to: ") from err
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    contype, conaffinity = (int(np.bitwise_or.reduce(a[robot])) for a in (model.geom_contype, model.geom_conaffinity))
    sx, sy = terrain.spawn_xy
    grid = np.linspace(-extent / 2, extent / 2, points)
    xs, ys = np.meshgrid(sx + grid, sy + grid)
    xs, ys = xs.ravel(), ys.ravel()
    try:
        heights = np.asarray(terrain.height(xs, ys), dtype=float)
    except Exception as err:
        raise TERRAINS.failed(terrain.name, terrain.params, err, what="height: ") from err
    if heights.shape != xs.shape or not np.isfinite(heights).all():
        raise ValueError(f"terrain {_label(terrain)}: height(x, y) of {xs.size} points must be {xs.size} finite numbers, "
                         f"got shape {list(heights.shape)}")
    top = float(heights.max()) + 50.0
    geom = np.array([-1], dtype=np.int32)
    for x, y, h in zip(xs, ys, heights, strict=True):
        dist = mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), None, 1, 1, geom)
        where = f"under ({x:.2f}, {y:.2f})"
        if dist < 0:
            raise ValueError(f"terrain {_label(terrain)}: no geom {where}, where height() says the ground is at {h:.3f} m; "
                             "its add_to must cover the ground the robot can reach")
        g = int(geom[0])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
        if not (model.geom_conaffinity[g] & contype or model.geom_contype[g] & conaffinity):
            raise ValueError(f"terrain {_label(terrain)}: geom {name!r} {where} does not collide with the robot "
                             f"(conaffinity={model.geom_conaffinity[g]}, contype={model.geom_contype[g]}), so the "
                             "robot would fall through it; allowed: terrain geoms with conaffinity=1")
        surface = top - dist
        if abs(surface - h) > HEIGHT_TOLERANCE and not _near_an_edge(terrain, x, y, surface):
            raise ValueError(f"terrain {_label(terrain)}: height({x:.2f}, {y:.2f}) = {h:.3f} m but its geoms' surface "
                             f"there is at {surface:.3f} m (geom {name!r}); height() must match the geoms")
    return terrain


def _label(terrain: Terrain) -> str:
    return repr(terrain.name) if terrain.name else repr(terrain)


def _near_an_edge(terrain: Terrain, x: float, y: float, surface: float, step: float = 0.02) -> bool:
    """Whether ``height`` takes the ray's value within ``step`` of the point (a riser, a bump's edge)."""
    offsets = np.array([(dx, dy) for dx in (-step, 0.0, step) for dy in (-step, 0.0, step)])
    near = np.asarray(terrain.height(x + offsets[:, 0], y + offsets[:, 1]), dtype=float)
    return bool(np.any(np.abs(near - surface) <= HEIGHT_TOLERANCE))


def widest_stance(space: DesignSpace) -> RobotDesign:
    """The design of ``space`` most likely to stand: links on the torso's slots spread evenly around
    it, then on the links' own slots, up to ``max_nodes``, each with the largest value of every option
    (the longest, thickest links)."""
    best = [int(np.argmax(space.values(a))) for a in _attributes(space)]
    d = space.initial_design()
    free = d.free_slots(())
    k = min(len(free), space.max_nodes - d.num_nodes)
    for i in range(k):
        d = d.attach_indices((), free[math.floor(i * len(free) / k)], best)
    while d.num_nodes < space.max_nodes:
        open_slots = [(p, s) for p in d.paths if p for s in d.free_slots(p)]
        if not open_slots:
            break
        p, s = min(open_slots, key=lambda f: len(f[0]))
        d = d.attach_indices(p, s, best)
    return d


def _attributes(space: DesignSpace) -> list[str]:
    return [name for name, _ in space.options]


def standing_steps(design: RobotDesign, terrain: str | Terrain | dict = "flat",
                   settings: LocomotionSettings | None = None, horizon: int = 10) -> int:
    """Control steps the design's first episode lasts with zero actions (at most ``horizon``), in the real env."""
    # An episode limit shorter than the horizon would look like a fall: only a termination ends it here.
    env = LocomotionEnv(design, terrain, num_envs=1, seed=0, settings=settings, max_episode_steps=horizon + 1)
    try:
        zero = torch.zeros(env.action_spec.shape)
        return int(env.rollout(horizon, lambda td: td.set("action", zero), break_when_any_done=True).shape[-1])
    finally:
        env.close()


def check_body_plan(space: DesignSpace, terrain: str | Terrain | dict = "flat",
                    settings: LocomotionSettings | None = None, where: str = "space") -> int:
    """Refuse a body plan whose torso its legs cannot hold clear of the ground; returns the steps measured.

    Steps :func:`widest_stance` with zero actions for a few control steps in the real
    :class:`LocomotionEnv`. An episode ends when the torso touches the ground, so when even that
    design's episode ends within :data:`AT_ONCE_STEPS` steps, every episode of the search would
    (the torso sphere is too large for the legs, or the legs point up): a one-line ValueError naming
    ``torso_radius`` and the episode length. A design that only tips over later (one leg) passes.
    """
    design = widest_stance(space)
    steps = standing_steps(design, terrain, settings)
    if steps <= AT_ONCE_STEPS:
        lengths = space.values("length")
        raise ValueError(
            f"{where}.torso_radius {space.torso_radius:g}: the design with the widest stance this space allows "
            f"({design.num_nodes - 1} links, length {max(lengths):g}) ends its episode after {steps} step"
            f"{'s' if steps != 1 else ''} with zero actions, because its torso touches the ground (the fall "
            f"check); allowed: a body plan whose legs hold the torso clear: a smaller torso_radius, longer links, "
            f"slots that point down (pitch) or more nodes (max_nodes)")
    return steps
