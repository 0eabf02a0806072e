"""Systems, one file each, registered by name and Gymnasium id (the contract is sosrl.systems.base)."""

from sosrl.systems import car_following as _car_following  # noqa: F401  (registers "car-following")
from sosrl.systems import cartpole as _cartpole  # noqa: F401  (registers "cartpole")
from sosrl.systems import pendulum as _pendulum  # noqa: F401  (registers "pendulum")
from sosrl.systems.base import (
    AffineStep,
    ControlAffineSystem,
    DirectionInputs,
    EpisodeMetric,
    NominalPolynomial,
    PhaseProjection,
    ResidualBounds,
    Switch,
    wrap_periodic,
)
from sosrl.systems.car_following import CarFollowingParams, CarFollowingSystem
from sosrl.systems.cartpole import CartPoleParams, CartPoleSystem
from sosrl.systems.pendulum import PendulumParams, PendulumSystem, wrap_angle
from sosrl.systems.registry import SYSTEMS, SystemSpec, env_ids, make_system, register_system, system_spec

__all__ = [
    "SYSTEMS",
    "AffineStep",
    "CarFollowingParams",
    "CarFollowingSystem",
    "CartPoleParams",
    "CartPoleSystem",
    "ControlAffineSystem",
    "DirectionInputs",
    "EpisodeMetric",
    "NominalPolynomial",
    "PendulumParams",
    "PendulumSystem",
    "PhaseProjection",
    "ResidualBounds",
    "Switch",
    "SystemSpec",
    "env_ids",
    "make_system",
    "register_system",
    "system_spec",
    "wrap_angle",
    "wrap_periodic",
]
