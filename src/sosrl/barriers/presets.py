"""Named barriers: each system's presets (files shipped in sosrl/presets or inline barrier data) and lookup.

A barrier is given as a PolynomialBarrier, a preset name of the system (`system.barrier_presets()`;
"default" is the system's `default_barrier`) or a path to a barrier.json file.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from sosrl.barriers.barrier import PolynomialBarrier


def preset_names(system) -> list[str]:
    """The preset names the system offers."""
    return sorted(system.barrier_presets())


def load_preset(name: str, system) -> PolynomialBarrier:
    """A preset barrier of the system; ValueError naming the choices when unknown or not installed."""
    presets = system.barrier_presets()
    if name == "default" and "default" not in presets and system.default_barrier in presets:
        name = system.default_barrier
    if name not in presets:
        raise ValueError(
            f"unknown barrier preset {name!r} for system {system.name!r}; choose one of {preset_names(system)}"
        )
    spec = presets[name]
    if callable(spec):  # computed on request (e.g. a set from linear programs)
        spec = spec()
    if isinstance(spec, dict):
        return PolynomialBarrier.from_json(spec)
    try:
        text = resources.files("sosrl.presets").joinpath(spec).read_text()
    except FileNotFoundError:
        raise ValueError(f"barrier preset {name!r} ({spec}) is not installed") from None
    return PolynomialBarrier.from_json(json.loads(text))


def resolve_barrier(spec, system, gamma: float | None = None) -> PolynomialBarrier:
    """A PolynomialBarrier, a preset name of the system ("default", ...) or a path to barrier.json.

    `gamma` overrides the decay rate (voids certificates); the barrier must be a polynomial in the
    system's state (ValueError otherwise).
    """
    if isinstance(spec, PolynomialBarrier):
        b = spec
    elif isinstance(spec, (str, Path)):
        name = str(spec)
        if name in system.barrier_presets() or name == "default":
            b = load_preset(name, system)
        elif name.endswith(".json") or Path(name).exists():
            b = PolynomialBarrier.load(name)
        else:
            raise ValueError(
                f"filter.barrier: unknown barrier {name!r}; give a PolynomialBarrier, a preset of "
                f"{system.name!r} ({', '.join(preset_names(system))}) or a .json path"
            )
    else:
        raise ValueError(f"filter.barrier must be a PolynomialBarrier, a preset name or a path, got {type(spec)}")
    if gamma is not None:
        b = b.with_gamma(gamma)
    if b.polynomials[0].n_vars != system.state_dim:
        raise ValueError(
            f"filter.barrier has {b.polynomials[0].n_vars} variables, the system's state has {system.state_dim}"
        )
    return b
