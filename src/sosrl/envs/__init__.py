"""System registry: each system is one file that registers its Gymnasium id and its system class."""
from __future__ import annotations

import gymnasium as gym

from sosrl.envs.base import AffineStep, ControlAffineSystem
from sosrl.envs.pendulum import PendulumParams, PendulumSystem, SafePendulumEnv

#: env id -> (env class, params class); experiments look systems up here
SYSTEMS = {"sosrl/SafePendulum-v0": (SafePendulumEnv, PendulumParams)}


def register_all() -> None:
    for env_id, (cls, _) in SYSTEMS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{cls.__module__}:{cls.__name__}")


__all__ = [
    "SYSTEMS",
    "AffineStep",
    "ControlAffineSystem",
    "PendulumParams",
    "PendulumSystem",
    "SafePendulumEnv",
    "register_all",
]
