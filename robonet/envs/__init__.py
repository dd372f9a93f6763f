"""The two environments of robonet and what they stand on: designs, MJCF, terrains.

``LocomotionEnv`` is the MuJoCo env a candidate learns to walk in; ``DesignEnv`` is the
generator's env, whose actions grow the robot graph. ``make_gym`` (and ``gymnasium.make(
"robonet/Design-v0", design=..., terrain=...)``, registered on import) gives a design as a
Gymnasium env. Nothing here imports robonet above `robonet.core`.

The names below are loaded on first use (PEP 562), so that what needs only designs, MJCF or
terrains (``robonet export``, ``render``, ``report``) does not pay for importing torch and TorchRL.
"""

from robonet.core.lazy import lazy_exports
from robonet.envs.gym_registration import GYM_ID, register_gym

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    **dict.fromkeys(["DesignSpace", "RobotDesign"], "design"),
    "DesignEnv": "design_env",
    **dict.fromkeys(["DesignGymEnv", "make_gym"], "gym_env"),
    **dict.fromkeys(["ANT_V5_REWARD", "LocomotionEnv", "LocomotionSettings"], "locomotion"),
    **dict.fromkeys(["build_model", "compile_model", "export_xml"], "mjcf"),
    **dict.fromkeys(["check_body_plan", "check_terrain"], "preflight"),
    **dict.fromkeys(["ant_v5_design", "ant_v5_space", "random_design", "random_edit"], "presets"),
    **dict.fromkeys(["ATTRIBUTES", "DEFAULT_OPTIONS", "OPTION_LIMITS", "Node", "Slot", "SlotPath"], "slots"),
    **dict.fromkeys(["Flat", "Incline", "Stairs", "Terrain", "available_terrains", "make_terrain",
                     "register_terrain"], "terrains"),
})
__all__ += ["GYM_ID", "register_gym"]

register_gym()
