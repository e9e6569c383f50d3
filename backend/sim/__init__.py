"""Simulated platforms: spaces, the platform interface, the AIBO soccer field and friends.

Importing this package is cheap (no world is built); it also registers the Gymnasium
environment ``RGame/AiboSoccer-v0`` (see :mod:`backend.sim.gym_env`).
"""

from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.field import Start
from backend.sim.platform import DT, TICK_HZ, Platform
from backend.sim.spaces import Dim, Kind, Space, SpaceError


def _register_gym_env() -> None:
    # Registration only records the entry point; the env module loads on gym.make.
    from gymnasium.envs.registration import register, registry

    if "RGame/AiboSoccer-v0" not in registry:
        register(id="RGame/AiboSoccer-v0", entry_point="backend.sim.gym_env:AiboSoccerEnv")


_register_gym_env()

__all__ = [
    "DT",
    "TICK_HZ",
    "AiboConfig",
    "AiboSoccer",
    "Dim",
    "Kind",
    "Platform",
    "Space",
    "SpaceError",
    "Start",
]
