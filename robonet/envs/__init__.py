"""The two environments of robonet and what they stand on: designs, MJCF, terrains.

``LocomotionEnv`` is the MuJoCo env a candidate learns to walk in; ``DesignEnv`` is the
generator's env, whose actions grow the robot graph. ``make_gym`` (and ``gymnasium.make(
"robonet/Design-v0", design=..., terrain=...)``, registered on import) gives a design as a
Gymnasium env. Nothing here imports the rest of robonet.
"""

from robonet.envs.design import DesignSpace, RobotDesign
from robonet.envs.design_env import DesignEnv
from robonet.envs.gym_env import GYM_ID, DesignGymEnv, make_gym, register_gym
from robonet.envs.locomotion import ANT_V5_REWARD, LocomotionEnv, LocomotionSettings
from robonet.envs.mjcf import build_model, compile_model, export_xml
from robonet.envs.preflight import check_body_plan, check_terrain
from robonet.envs.presets import ant_v5_design, ant_v5_space, random_design
from robonet.envs.slots import ATTRIBUTES, DEFAULT_OPTIONS, OPTION_LIMITS, Node, Slot, SlotPath
from robonet.envs.terrains import (
    Flat,
    Incline,
    Stairs,
    Terrain,
    available_terrains,
    make_terrain,
    register_terrain,
)

__all__ = [
    "check_body_plan",
    "check_terrain",
    "ANT_V5_REWARD",
    "ATTRIBUTES",
    "DEFAULT_OPTIONS",
    "DesignEnv",
    "DesignGymEnv",
    "GYM_ID",
    "DesignSpace",
    "Flat",
    "Incline",
    "LocomotionEnv",
    "LocomotionSettings",
    "Node",
    "OPTION_LIMITS",
    "RobotDesign",
    "Slot",
    "SlotPath",
    "Stairs",
    "Terrain",
    "ant_v5_design",
    "ant_v5_space",
    "available_terrains",
    "build_model",
    "compile_model",
    "export_xml",
    "make_gym",
    "make_terrain",
    "random_design",
    "register_terrain",
]

register_gym()
