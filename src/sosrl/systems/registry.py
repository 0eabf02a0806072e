"""The system registry: every system registers its class under a short name and a Gymnasium id.

A system is found by its short name (`pendulum`), its Gymnasium id (`sosrl/SafePendulum-v0`) or, for a system
outside the package, an import string `MODULE:NAME` in the form of Gymnasium's `module:Env-v0`: `MODULE` is imported
(it registers its systems with :func:`register_system` as it loads) and `NAME` is one of them, by short name, id or
class name. An installed package can also declare its systems in the entry-point group `sosrl.systems`
(`name = "package.module:Class"` or `"package.module"`), loaded the first time a name is not found.

A module is imported as Python would import it; when it is not found, the current working folder is put on the
module search path and the import tried again (as `python -m` does), so `sosrl train --system acc:acc` finds
`./acc.py`. Every process that runs a system re-imports its module from `SystemSpec.ref`, the string a
configuration records (`env_id` in config.yaml and run.json), so pool workers, Ray tasks and `--resume` see it too.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

from sosrl.systems.base import ControlAffineSystem

#: the entry-point group of installed packages' systems
ENTRY_POINT_GROUP = "sosrl.systems"
#: the Gymnasium entry point of every registered system (imported by Gymnasium only when an env is made)
ENV_ENTRY_POINT = "sosrl.envs:SafeControlEnv"


@dataclass(frozen=True)
class SystemSpec:
    """A registered system: its short name (`--system NAME`), its class and its Gymnasium id."""

    name: str
    cls: type[ControlAffineSystem]
    env_id: str

    @property
    def module(self) -> str | None:
        """The module to import for this system in another process (None: a system of the package)."""
        mod = self.cls.__module__
        return None if mod == "sosrl" or mod.startswith("sosrl.") else mod

    @property
    def ref(self) -> str:
        """The string that finds this system in any process: the env id, `MODULE:env_id` for an outside system."""
        return self.env_id if self.module is None else f"{self.module}:{self.env_id}"


#: short name -> spec, in registration order
SYSTEMS: dict[str, SystemSpec] = {}
_entry_points_loaded = False


def register_system(name: str, env_id: str) -> Callable[[type[ControlAffineSystem]], type[ControlAffineSystem]]:
    """Class decorator: register a system under `name` (e.g. "pendulum") and its Gymnasium id `env_id`
    ("sosrl/Name-v0"), so that `gymnasium.make(env_id)` builds its environment (sosrl.envs.SafeControlEnv).

    Registering the same class again is a no-op; another class under a taken name or id is a ValueError, as is a
    name with a ':' (the import-string separator).
    """

    def deco(cls: type[ControlAffineSystem]) -> type[ControlAffineSystem]:
        if not name or ":" in name or ":" in env_id:
            raise ValueError(f"system name {name!r} / env id {env_id!r}: non-empty, without ':'")
        for spec in SYSTEMS.values():
            if (spec.name == name or spec.env_id == env_id) and not _same_class(spec.cls, cls):
                raise ValueError(
                    f"system name {name!r} or env id {env_id!r} is already registered (by {spec.cls.__name__})"
                )
        cls.name = name
        SYSTEMS[name] = SystemSpec(name, cls, env_id)
        _register_env(name, env_id)
        return cls

    return deco


def _same_class(a: type, b: type) -> bool:
    # a module imported twice (as a file and by name, or reloaded) defines its class twice: the same system
    return a is b or (a.__module__, a.__qualname__) == (b.__module__, b.__qualname__)


def _register_env(name: str, env_id: str) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=ENV_ENTRY_POINT, kwargs={"system": name})


def register_all() -> None:
    """Register the Gymnasium id of every registered system (idempotent; `register_system` already does)."""
    for spec in SYSTEMS.values():
        _register_env(spec.name, spec.env_id)


def import_system_module(module: str) -> None:
    """Import `module` (which registers its systems); the current folder is tried when it is not found.

    ValueError naming the module when it cannot be imported; an error raised inside the module propagates.
    """
    try:
        importlib.import_module(module)
        return
    except ModuleNotFoundError as err:
        if err.name is None or module.split(".")[0] != err.name.split(".")[0]:
            raise  # the module exists but imports something missing: the user's error, shown as is
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
        try:
            importlib.import_module(module)
            return
        except ModuleNotFoundError as err:
            if err.name is None or module.split(".")[0] != err.name.split(".")[0]:
                raise
    raise ValueError(
        f"system module {module!r} cannot be imported: no such module on the module search path or in the "
        f"current folder {cwd} (install it, or set PYTHONPATH)"
    )


def _lookup(key: str) -> SystemSpec | None:
    if key in SYSTEMS:
        return SYSTEMS[key]
    for spec in SYSTEMS.values():
        if spec.env_id == key or spec.ref == key:
            return spec
    return None


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as err:  # one broken plug-in must not hide the others
            raise ValueError(
                f"the entry point {ep.name!r} = {ep.value!r} of group {ENTRY_POINT_GROUP!r} fails to "
                f"load: {type(err).__name__}: {err}"
            ) from err
        if isinstance(obj, type) and issubclass(obj, ControlAffineSystem) and _lookup(ep.name) is None:
            register_system(ep.name, f"{ep.name}-v0")(obj)


def _choices() -> str:
    return ", ".join(f"{s.name} ({s.env_id})" for s in SYSTEMS.values())


def system_spec(key: str) -> SystemSpec:
    """The spec of a system by short name, Gymnasium id or import string `MODULE:NAME` (see the module docstring).

    ValueError naming the choices when nothing matches, or the module when it cannot be imported.
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"a system is named by a non-empty string, got {key!r}")
    spec = _lookup(key)
    if spec is not None:
        return spec
    if ":" in key:
        module, name = key.split(":", 1)
        if not module or not name:
            raise ValueError(f"system {key!r}: the import form is MODULE:NAME (e.g. mypackage.acc:acc)")
        import_system_module(module)
        spec = _lookup(name)
        if spec is None:
            mod = sys.modules[module]
            cls = getattr(mod, name, None)
            spec = next((s for s in SYSTEMS.values() if cls is not None and s.cls is cls), None)
        if spec is None:
            mine = [s for s in SYSTEMS.values() if s.cls.__module__ == module]
            raise ValueError(
                f"module {module!r} registers no system {name!r}"
                + (
                    f"; it registers {', '.join(f'{s.name} ({s.env_id})' for s in mine)}"
                    if mine
                    else " (a system registers itself with @sosrl.register_system(name, env_id))"
                )
            )
        return spec
    _load_entry_points()
    spec = _lookup(key)
    if spec is not None:
        return spec
    raise ValueError(
        f"unknown system {key!r}; registered: {_choices()}; a system outside the package is named MODULE:NAME"
    )


def env_ids() -> tuple[str, ...]:
    """The Gymnasium ids of every registered system."""
    return tuple(s.env_id for s in SYSTEMS.values())


def make_system(key: str, params=None) -> ControlAffineSystem:
    """An instance of a system (any key of :func:`system_spec`); `params` is its params dataclass, a dict of its
    fields, or None."""
    spec = system_spec(key)
    return spec.cls(spec.cls.make_params(params))
