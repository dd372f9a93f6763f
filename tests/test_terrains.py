import math

import mujoco
import numpy as np
import pytest

from robonet.envs.mjcf import compile_model
from robonet.envs.presets import ant_v5_design
from robonet.envs.terrains import (
    Flat,
    Incline,
    Stairs,
    Terrain,
    available_terrains,
    make_terrain,
    register_terrain,
    resolve_terrain,
)


def _mujoco_ground_height(model, x, y):
    """Ground height under (x, y) by casting a ray down at the worldbody's geoms only."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geomid = np.array([-1], dtype=np.int32)
    top = 50.0
    dist = mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
    return top - dist


def test_shipped_terrains_are_registered():
    assert {"flat", "incline", "stairs"} <= set(available_terrains())
    assert make_terrain("incline") == Incline(15.0)
    assert make_terrain("incline").angle == 15.0


@pytest.mark.parametrize("terrain", [Flat(), Incline(), Incline(-10.0), Stairs(step_height=0.1, num_steps=3)])
def test_height_matches_the_mujoco_geometry(terrain):
    model = compile_model(ant_v5_design(), terrain)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform(-4, 8, size=(12, 2)):
        if isinstance(terrain, Stairs) and abs(((x - terrain.start) / terrain.step_depth) % 1) < 0.02:
            continue  # right at a riser the ray may graze the edge
        if abs(x) < 1.5 and abs(y) < 1.5:
            continue  # the robot stands there
        assert _mujoco_ground_height(model, x, y) == pytest.approx(float(terrain.height(x, y)), abs=1e-6)


@pytest.mark.parametrize("terrain", [Flat(), Incline(), Stairs()])
def test_height_near_bounds_the_height_in_the_disc(terrain):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-3, 8, 200), rng.uniform(-3, 3, 200)
    r = 0.2
    near = terrain.height_near(x, y, r)
    ang = rng.uniform(0, 2 * np.pi, 200)
    assert np.all(near >= terrain.height(x, y) - 1e-12)
    if not isinstance(terrain, Stairs):  # exact for planes; sampled for steps
        assert np.all(near >= terrain.height(x + r * np.cos(ang), y + r * np.sin(ang)) - 1e-12)


def test_incline_forward_is_uphill_along_the_surface():
    inc = Incline(15.0)
    f = inc.forward
    assert np.linalg.norm(f) == pytest.approx(1.0)
    assert f[2] > 0 and f[2] / f[0] == pytest.approx(math.tan(math.radians(15)))
    # Moving along forward stays on the surface.
    assert inc.height(f[0], f[1]) == pytest.approx(f[2])
    assert np.allclose(Flat().forward, [1, 0, 0])


def test_identity_and_dict_round_trip():
    assert Incline(10) != Incline(15) and hash(Incline(15)) == hash(make_terrain("incline"))
    assert resolve_terrain({"name": "stairs", "step_height": 0.1}) == Stairs(step_height=0.1)
    assert resolve_terrain(Incline(5).to_dict()) == Incline(5)


def test_unknown_terrain_names_the_value_and_the_choices():
    with pytest.raises(ValueError) as err:
        make_terrain("lava")
    msg = str(err.value)
    assert "'lava'" in msg and "flat" in msg and "incline" in msg and "\n" not in msg
    with pytest.raises(ValueError, match=r"unknown parameters \['angel'\]; allowed: \['angle', 'friction'\]"):
        make_terrain("incline", angel=10)
    with pytest.raises(ValueError, match="angle 80"):
        Incline(80)
    with pytest.raises(TypeError, match="registered name"):
        resolve_terrain(3.5)


def test_register_terrain_forms(registry):
    @register_terrain("ice")
    class Ice(Flat):
        def __init__(self, friction: float = 0.1):
            super().__init__(friction=friction)

    @register_terrain
    class Tilted(Incline):
        name = "tilted"

    class Hill(Incline):
        pass

    register_terrain("hill", Hill)
    assert {"ice", "tilted", "hill"} <= set(available_terrains())
    assert make_terrain("ice").friction == 0.1 and make_terrain("ice").name == "ice"
    assert isinstance(make_terrain("tilted", angle=5), Tilted)
    with pytest.raises(ValueError, match="'ice' is already registered"):
        register_terrain("ice", Flat)
    register_terrain("ice", Flat, overwrite=True)
    assert type(make_terrain("ice")) is Flat
    with pytest.raises(TypeError, match="not a Terrain"):
        register_terrain("bad", lambda: 3)
        make_terrain("bad")


def test_a_user_terrain_compiles(registry):
    @register_terrain("plateau")
    class Plateau(Terrain):
        """Flat ground with a 0.2 m high plateau beyond x = 2."""

        def __init__(self, rise: float = 0.2):
            self.rise = rise

        def add_to(self, arena):
            Flat().add_to(arena)
            arena.worldbody.add("geom", name="plateau", type="box", pos=[12, 0, self.rise / 2],
                                size=[10, 10, self.rise / 2], conaffinity=1)

        def height(self, x, y):
            x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
            return np.where((x >= 2) & (np.abs(y) <= 10), self.rise, 0.0)

    model = compile_model(ant_v5_design(), "plateau")
    assert _mujoco_ground_height(model, 5.0, 1.0) == pytest.approx(0.2)
    assert _mujoco_ground_height(model, -3.0, 1.0) == pytest.approx(0.0)


def test_a_terrain_key_carries_the_parameters_a_worker_needs():
    from robonet.envs.terrains import resolve_terrain, terrain_key, terrain_slug

    assert terrain_key("incline") == terrain_key("incline", {"angle": 15.0}) == "incline"   # defaults: the name
    key = terrain_key("incline", {"angle": 10, "friction": 0.5})
    assert key == 'incline{"angle":10,"friction":0.5}'
    assert resolve_terrain(key) == make_terrain("incline", angle=10, friction=0.5)
    assert terrain_slug("incline") == "incline" and terrain_slug(key).startswith("incline-") and "{" not in terrain_slug(key)
    with pytest.raises(ValueError, match="unknown parameters"):
        resolve_terrain('incline{"angel":10}')
    with pytest.raises(ValueError, match="neither a registered name"):
        resolve_terrain("incline{oops")
