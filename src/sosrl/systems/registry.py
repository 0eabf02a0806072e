"""The system registry: every system file registers its class under a short name and a Gymnasium id."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sosrl.systems.base import ControlAffineSystem


@dataclass(frozen=True)
class SystemSpec:
    """A registered system: its short name (`--system NAME`), its class and its Gymnasium id."""

    name: str
    cls: type[ControlAffineSystem]
    env_id: str


#: short name -> spec, in registration order
SYSTEMS: dict[str, SystemSpec] = {}


def register_system(name: str, env_id: str) -> Callable[[type[ControlAffineSystem]], type[ControlAffineSystem]]:
    """Class decorator: register a system under `name` (e.g. "pendulum") and `env_id` ("sosrl/Name-v0").

    Registering the same class again is a no-op; another class under a taken name or id is an error.
    """

    def deco(cls: type[ControlAffineSystem]) -> type[ControlAffineSystem]:
        for spec in SYSTEMS.values():
            if (spec.name == name or spec.env_id == env_id) and spec.cls is not cls:
                raise ValueError(
                    f"system name {name!r} or env id {env_id!r} is already registered (by {spec.cls.__name__})"
                )
        cls.name = name
        SYSTEMS[name] = SystemSpec(name, cls, env_id)
        return cls

    return deco


def system_spec(key: str) -> SystemSpec:
    """The spec of a registered system by short name or Gymnasium id; ValueError naming the choices."""
    if key in SYSTEMS:
        return SYSTEMS[key]
    for spec in SYSTEMS.values():
        if spec.env_id == key:
            return spec
    raise ValueError(
        f"unknown system {key!r}; registered: " + ", ".join(f"{s.name} ({s.env_id})" for s in SYSTEMS.values())
    )


def env_ids() -> tuple[str, ...]:
    """The Gymnasium ids of every registered system."""
    return tuple(s.env_id for s in SYSTEMS.values())


def make_system(key: str, params=None) -> ControlAffineSystem:
    """An instance of a registered system; `params` is its params dataclass, a dict of its fields, or None."""
    spec = system_spec(key)
    return spec.cls(spec.cls.make_params(params))
