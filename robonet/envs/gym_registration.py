"""The Gymnasium id of a found design, registered without importing the env itself.

:mod:`robonet.envs` calls :func:`register_gym` on import; the entry point is a string, so
Gymnasium imports :mod:`robonet.envs.gym_env` (and with it torch and TorchRL) only at
``gymnasium.make``.
"""

from __future__ import annotations

import gymnasium

__all__ = ["GYM_ID", "register_gym"]

GYM_ID = "robonet/Design-v0"


def register_gym() -> None:
    """Register :data:`GYM_ID` with Gymnasium (once; importing :mod:`robonet.envs` does it)."""
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="robonet.envs.gym_env:DesignGymEnv", disable_env_checker=False)
