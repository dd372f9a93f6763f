"""Terrains: what the robot walks on, which way is forward, and how high the ground is.

A :class:`Terrain` adds its geoms to a PyMJCF arena and answers two questions in numpy, so
that spawning, the height observation and the reward work on any ground without asking
MuJoCo: the ground height under a point (:meth:`Terrain.height`) and the direction progress is
measured along (:attr:`Terrain.forward`). Terrains are registered by name, so recipes and YAML
can say ``terrain: incline`` and users can add their own without touching the library::

    @register_terrain("ice")
    class Ice(Flat):
        def __init__(self, friction: float = 0.1):
            super().__init__(friction=friction)
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from robonet.core.registry import USER_COMPONENTS_HINT, Registry

__all__ = ["Terrain", "Flat", "Incline", "Stairs", "register_terrain", "make_terrain", "available_terrains",
           "resolve_terrain", "terrain_key", "terrain_slug", "TERRAINS"]


class Terrain:
    """Base class of terrains.

    Subclasses implement :meth:`add_to` and :meth:`height`, and may override :attr:`forward`
    (default +x), :attr:`spawn_xy` (default the origin) and :meth:`height_near`. Geoms a terrain
    adds go to the arena's worldbody with ``conaffinity=1``: robot geoms only collide with
    those, and the locomotion env treats any contact of the torso with a worldbody geom as a
    fall. Identity (``==``, ``hash``, the model cache) follows the class and the public
    attributes, so keep the constructor's parameters as attributes of the same names.
    """

    name: str = ""

    # -- what subclasses provide -------------------------------------------------------------
    def add_to(self, arena) -> None:
        """Add this terrain's geoms (and assets) to a ``dm_control.mjcf.RootElement``."""
        raise NotImplementedError

    def height(self, x, y) -> np.ndarray:
        """Ground height under the points ``(x, y)`` (broadcasting numpy arrays)."""
        raise NotImplementedError

    @property
    def forward(self) -> np.ndarray:
        """Unit 3-vector along which forward progress (reward, distance) is measured."""
        return np.array([1.0, 0.0, 0.0])

    @property
    def spawn_xy(self) -> tuple[float, float]:
        """Where the robot's torso starts, in the horizontal plane."""
        return (0.0, 0.0)

    def height_near(self, x, y, radius) -> np.ndarray:
        """Highest ground within ``radius`` of ``(x, y)``: a sphere of that radius whose centre is
        ``radius`` above it does not touch the ground. The default samples a disc; exact
        terrains override it."""
        x, y, radius = (np.asarray(v, dtype=float)[..., None] for v in (x, y, radius))
        ang = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        ring = np.concatenate([[0.0], np.ones(8), np.full(8, 0.5)])
        ang = np.concatenate([[0.0], ang, ang + np.pi / 8])
        return self.height(x + radius * ring * np.cos(ang), y + radius * ring * np.sin(ang)).max(axis=-1)

    # -- identity ----------------------------------------------------------------------------
    @property
    def params(self) -> dict[str, Any]:
        return {k: v for k, v in sorted(vars(self).items()) if not k.startswith("_") and k != "name"}

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **self.params}

    def _identity(self):
        return type(self), tuple((k, _hashable(v)) for k, v in self.params.items())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Terrain) and self._identity() == other._identity()

    def __hash__(self) -> int:
        return hash(self._identity())

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


def _hashable(v):
    if isinstance(v, np.ndarray):
        return tuple(v.ravel().tolist())
    if isinstance(v, (list, tuple)):
        return tuple(_hashable(x) for x in v)
    return v


def ground_material(arena):
    """The checkered ground material of ``arena`` (created on first use), shared by all terrains."""
    mat = arena.asset.find("material", "ground")
    if mat is None:
        tex = arena.asset.add("texture", name="ground", type="2d", builtin="checker", width=100, height=100,
                              rgb1=[0.2, 0.3, 0.4], rgb2=[0.3, 0.4, 0.5], mark="edge", markrgb=[0.8, 0.8, 0.8])
        mat = arena.asset.add("material", name="ground", texture=tex, texrepeat=[40, 40], reflectance=0.1)
    return mat


def _ground_geom(arena, name: str, friction: float, **attrs):
    attrs.setdefault("material", None if "rgba" in attrs else ground_material(arena))
    return arena.worldbody.add("geom", name=name, conaffinity=1, condim=3, friction=[friction, 0.5, 0.5], **attrs)


FEATURE_RGBA = (0.45, 0.6, 0.4, 1.0)
"""The colour of a terrain's features (steps, bumps): neither the floor's nor the robot's, so pictures
tell them apart. Give your own terrain's geoms ``rgba`` (physics ignores it); without one a geom takes
the robot's default colour."""


# -- registry ----------------------------------------------------------------------------------
#: The terrains by name; :func:`make_terrain` builds one, :func:`register_terrain` adds one.
TERRAINS = Registry("terrain", returns=Terrain, hint=USER_COMPONENTS_HINT)


def register_terrain(name_or_cls=None, cls: Callable[..., Terrain] | None = None, *, overwrite: bool = False):
    """Register a terrain class (or factory) under a name.

    Usable as ``@register_terrain`` (the class's ``name``), ``@register_terrain("ice")``, or a
    call ``register_terrain("ice", Ice)``. Registering a taken name raises unless ``overwrite``.
    """

    def _add(name: str, factory):
        if not callable(factory):
            raise TypeError(f"terrain {name!r} must be a Terrain class or factory, got {factory!r}")
        TERRAINS.register(name, factory, overwrite=overwrite)
        if isinstance(factory, type) and not factory.__dict__.get("name"):
            factory.name = name
        return factory

    if isinstance(name_or_cls, str):
        if cls is not None:
            return _add(name_or_cls, cls)
        return lambda c: _add(name_or_cls, c)
    if name_or_cls is None:
        raise TypeError("register_terrain needs a name or a Terrain class")
    name = getattr(name_or_cls, "name", "")
    if not name:
        raise ValueError(f"{name_or_cls!r} has no 'name'; use @register_terrain('my_name')")
    return _add(name, name_or_cls)


def available_terrains() -> list[str]:
    return TERRAINS.names()


def make_terrain(name: str, **params: Any) -> Terrain:
    """Build the terrain registered as ``name`` with constructor ``params``."""
    terrain = TERRAINS.make(name, **params)
    if not terrain.name:
        terrain.name = name
    return terrain


def terrain_key(name: str, params: Mapping[str, Any] | None = None) -> str:
    """The one text that names a terrain with its parameters, for evaluation jobs and the archive.

    The name alone when the parameters build the terrain's defaults (so a recipe that spells out
    a default keys the same evaluations as one that does not), else the name followed by the
    parameters as compact JSON, sorted: ``incline{"angle":10.0}``. :func:`resolve_terrain` (and
    so every evaluation worker) builds the terrain back from it.
    """
    params = dict(params or {})
    if not params or make_terrain(name, **params) == make_terrain(name):
        return name
    try:
        text = json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        raise ValueError(f"terrain {name!r}: parameters {params!r} must be JSON numbers, text, lists or "
                         f"mappings, so that evaluation workers can rebuild the terrain") from None
    return f"{name}{text}"


def parse_terrain_key(key: str) -> tuple[str, dict[str, Any]]:
    """A :func:`terrain_key` read back: ``(name, parameters)``. The one reader of the ``name{json}`` form."""
    name, brace, rest = key.partition("{")
    if not brace or key in TERRAINS:
        return key, {}
    try:
        params = json.loads(brace + rest)
    except json.JSONDecodeError:
        raise ValueError(f"terrain {key!r} is neither a registered name nor name{{JSON parameters}}") from None
    if not isinstance(params, dict):
        raise ValueError(f"terrain {key!r}: the parameters after the name must be a JSON object")
    return name, params


def terrain_name(key: str) -> str:
    """The registered name in a :func:`terrain_key` (``incline{"angle_deg":10}`` -> ``incline``)."""
    return key if key in TERRAINS else key.partition("{")[0]


def terrain_slug(key: str) -> str:
    """A file-name-safe form of a :func:`terrain_key`: the name, and a short hash of any parameters."""
    name = terrain_name(key)
    return name if name == key else f"{name}-{hashlib.sha1(key.encode()).hexdigest()[:8]}"


def _from_key(key: str) -> Terrain:
    name, params = parse_terrain_key(key)
    return make_terrain(name, **params)


def resolve_terrain(terrain: str | Terrain | dict) -> Terrain:
    """A terrain from a registered name, a :func:`terrain_key`, a ``{"name": ..., **params}`` dict or an instance."""
    if isinstance(terrain, Terrain):
        return terrain
    if isinstance(terrain, str):
        return _from_key(terrain)
    if isinstance(terrain, dict) and "name" in terrain:
        params = dict(terrain)
        return make_terrain(params.pop("name"), **params)
    raise TypeError(f"terrain must be a registered name, a dict with 'name' or a Terrain, got {terrain!r}")


# -- the shipped terrains --------------------------------------------------------------------------
@register_terrain
class Flat(Terrain):
    """Gymnasium Ant-v5's floor: a 40 m x 40 m plane at z = 0.

    Args:
        friction: sliding friction of the floor (MuJoCo's default 1).
    """

    name = "flat"

    def __init__(self, friction: float = 1.0):
        self.friction = float(friction)

    def add_to(self, arena) -> None:
        _ground_geom(arena, "floor", self.friction, type="plane", size=[40, 40, 40])

    def height(self, x, y) -> np.ndarray:
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)

    def height_near(self, x, y, radius) -> np.ndarray:
        return np.zeros(np.broadcast(np.asarray(x), np.asarray(y), np.asarray(radius)).shape)


@register_terrain
class Incline(Terrain):
    """A plane tilted by ``angle`` degrees about y so that +x goes uphill (the paper's 15°).

    Forward is along the slope, so a forward return is metres climbed along the surface; the
    torso's world z grows with uphill travel, which is why falls are judged by contact and by
    height above the terrain, never by world z.

    Args:
        angle: the tilt in degrees, in (-60, 60); negative goes downhill.
        friction: sliding friction of the plane.
    """

    name = "incline"

    def __init__(self, angle: float = 15.0, friction: float = 1.0):
        if not -60.0 < float(angle) < 60.0:
            raise ValueError(f"incline angle {angle!r} is not allowed; use degrees in (-60, 60)")
        self.angle = float(angle)
        self.friction = float(friction)

    def add_to(self, arena) -> None:
        # A plane is infinite for collisions; size only bounds its rendering.
        _ground_geom(arena, "floor", self.friction, type="plane", size=[40, 40, 40], euler=[0, -self.angle, 0])

    def height(self, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(x * math.tan(math.radians(self.angle)), np.broadcast(x, np.asarray(y)).shape).copy()

    def height_near(self, x, y, radius) -> np.ndarray:
        return self.height(x, y) + np.abs(np.asarray(radius, dtype=float) * math.tan(math.radians(self.angle)))

    @property
    def forward(self) -> np.ndarray:
        a = math.radians(self.angle)
        return np.array([math.cos(a), 0.0, math.sin(a)])


@register_terrain
class Stairs(Terrain):
    """A flight of ``num_steps`` steps rising along +x from ``start`` metres, then a landing.

    The worked example of extending: boxes on a floor, and the exact step function as ``height``.
    Progress is measured horizontally (forward is +x).

    Args:
        step_height: rise of each step in metres (> 0).
        step_depth: run of each step in metres (> 0).
        num_steps: steps in the flight (>= 1).
        start: where the first step begins, in metres along +x from the spawn.
        width: width of the flight across y, in metres (> 0).
        landing: length of the landing at the top, in metres.
        friction: sliding friction of the floor and the steps.
    """

    name = "stairs"

    def __init__(self, step_height: float = 0.05, step_depth: float = 0.5, num_steps: int = 10,
                 start: float = 1.5, width: float = 10.0, landing: float = 10.0, friction: float = 1.0):
        for k, v in (("step_height", step_height), ("step_depth", step_depth), ("width", width)):
            if not float(v) > 0:
                raise ValueError(f"stairs {k}={v!r} is not allowed; it must be > 0")
        if int(num_steps) < 1:
            raise ValueError(f"stairs num_steps={num_steps!r} is not allowed; it must be >= 1")
        self.step_height, self.step_depth, self.num_steps = float(step_height), float(step_depth), int(num_steps)
        self.start, self.width, self.landing, self.friction = float(start), float(width), float(landing), float(friction)

    def add_to(self, arena) -> None:
        Flat(self.friction).add_to(arena)
        for i in range(self.num_steps):
            x0 = self.start + i * self.step_depth
            x1 = x0 + self.step_depth + (self.landing if i == self.num_steps - 1 else 0.0)
            top = (i + 1) * self.step_height
            _ground_geom(arena, f"step_{i}", self.friction, type="box", rgba=FEATURE_RGBA,
                         pos=[(x0 + x1) / 2, 0, top / 2],
                         size=[(x1 - x0) / 2, self.width / 2, top / 2])

    def height(self, x, y) -> np.ndarray:
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        steps = np.clip(np.floor((x - self.start) / self.step_depth) + 1, 0, self.num_steps)
        end = self.start + self.num_steps * self.step_depth + self.landing
        on = (x >= self.start) & (x <= end) & (np.abs(y) <= self.width / 2)
        return np.where(on, steps * self.step_height, 0.0)
