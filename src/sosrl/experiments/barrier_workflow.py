"""Synthesize a certified SOS barrier for a system, check it, and write `barrier.json` and the phase portrait's data.

For any registered system: the synthesis for the chosen model (`BarrierSettings`), the reference set of the true
plant (the system's `kernel_grid`: grid viability, or the rollout inner estimate in four dimensions), the dense
check on the model (exact oracle for one uncertainty direction, sampled for more), the true-plant check of the
certified backup law (states drawn from C, stepped and rolled out on the true plant), the volume of C as a
fraction of the model box and of the reference set next to the system's reference barriers (its phase
projection's overlays), and the phase portrait's data in the system's projection (`phase.npz`). `sosrl barrier`
is the command over `certify_barrier`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sosrl.barriers.check import dense_check, sample_in_set, true_plant_check
from sosrl.barriers.presets import load_preset
from sosrl.barriers.synthesis import synthesize
from sosrl.barriers.synthesis.config import check_barrier_degree
from sosrl.barriers.viability import true_kernel
from sosrl.experiments.phase_data import phase_data
from sosrl.formats.figures import PHASE_NPZ
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems import make_system

#: Monte Carlo states of the volume fractions (standard error below 0.0012)
VOLUME_STATES = 200_000


@dataclass(frozen=True)
class BarrierSettings:
    """What `certify_barrier` synthesizes and checks (the options of `sosrl barrier`, same names and defaults).

    `bound` (a nominal model with |w| <= bound) wins over `model` ("true": the true-plant model, only the
    approximation remainder; "nominal": the system's nominal model with `prior_bound`). `degree` None: 4 for one
    uncertainty direction, 2 for more. `check_grid` None: 61 x 121 for two states, 9 per coordinate for more; a
    first entry 0 skips the dense check. `cache`: a cache folder, None for the default one, False for none.
    """

    system: str = "pendulum"
    degree: int | None = None
    controller_degree: int = 1
    bound: float | None = None
    model: str = "true"
    prior_bound: float = 1.0
    budget: float = 180.0
    max_rounds: int | None = None
    gamma: float = 0.1
    solver: str = "clarabel"
    regions: int = 3
    wall_gamma: float = 1.0
    walls: bool = True
    thetadot_bound: float | None = None
    check_grid: tuple[int, ...] | None = None
    true_check: int = 20000
    nominal_degree: int | None = None
    cache: str | Path | bool | None = None


@dataclass(frozen=True)
class BarrierOutcome:
    """What `certify_barrier` wrote: the barrier (its metadata holds the checks), its file, the phase
    portrait's data file, and the numbers a log line shows."""

    barrier: object
    path: Path
    phase_path: Path
    summary: dict


def _check_settings(s: BarrierSettings, system) -> None:
    """ValueError naming the bad option, before any work."""
    if s.budget <= 0:
        raise ValueError(f"--budget must be > 0, got {s.budget}")
    if s.max_rounds is not None and s.max_rounds < 0:
        raise ValueError(f"--max-rounds must be >= 0, got {s.max_rounds}")
    if s.bound is not None and s.bound < 0:
        raise ValueError(f"--bound must be >= 0, got {s.bound}")
    check_barrier_degree(_degree(s, system))
    if s.controller_degree < 0:
        raise ValueError(f"--controller-degree must be >= 0, got {s.controller_degree}")
    if not 0 < s.gamma <= 1:
        raise ValueError(f"--gamma must be in (0, 1], got {s.gamma}")
    if not 0 < s.wall_gamma <= 1:
        raise ValueError(f"--wall-gamma must be in (0, 1], got {s.wall_gamma}")
    if s.thetadot_bound is not None and (s.thetadot_bound <= 0 or system.state_dim < 2):
        raise ValueError(
            f"--thetadot-bound must be > 0 and needs a system with two states or more, got "
            f"{s.thetadot_bound} for {system.name!r}"
        )
    if s.true_check < 0:
        raise ValueError(f"--true-check must be >= 0, got {s.true_check}")
    grid = _check_grid(s, system)
    if grid[0] > 0 and len(grid) != system.state_dim:
        raise ValueError(f"--check-grid needs {system.state_dim} node counts for {system.name!r}, got {list(grid)}")


def _degree(s: BarrierSettings, system) -> int:
    return s.degree if s.degree is not None else (4 if system.uncertainty_dim == 1 else 2)


def _check_grid(s: BarrierSettings, system) -> tuple[int, ...]:
    if s.check_grid:
        return tuple(s.check_grid)
    return (61, 121) if system.state_dim == 2 else (9,) * system.state_dim


def _model_box(s: BarrierSettings, system) -> tuple[np.ndarray, np.ndarray]:
    box_lo, box_hi = (np.array(b, float) for b in system.model_box)
    if s.thetadot_bound is not None:
        box_lo[1], box_hi[1] = -s.thetadot_bound, s.thetadot_bound
    return box_lo, box_hi


def _model(s: BarrierSettings, system, box_lo, box_hi):
    """(polynomial model, its description) the barrier is synthesized for."""
    if s.bound is not None:
        return nominal_model(system, s.bound, s.nominal_degree, box_lo, box_hi), f"nominal, |w| <= {s.bound}"
    if s.model == "nominal":
        model = nominal_model(system, s.prior_bound, s.nominal_degree, box_lo, box_hi)
        return model, f"nominal, |w| <= {s.prior_bound}"
    return nominal_model(system.with_true_nominal(), 0.0, s.nominal_degree, box_lo, box_hi), "true plant"


def box_fraction(barrier, lo, hi, n: int = VOLUME_STATES, seed: int = 0) -> float:
    """The fraction of the box [lo, hi] inside C (seeded Monte Carlo; standard error below 0.0012)."""
    X = np.random.default_rng(seed).uniform(lo, hi, (n, len(lo)))
    return float(np.mean(barrier.contains(X)))


def _volume(barrier, kernel, area: float, box_lo, box_hi, overlays) -> dict:
    """C, the reference set and the reference barriers as fractions of the model box (more than two states)."""
    certified = box_fraction(barrier, box_lo, box_hi)
    inside = sample_in_set(barrier, box_lo, box_hi, 20000)
    return {
        "box_volume": float(np.prod(box_hi - box_lo)),
        "certified_fraction_of_box": certified,
        "reference_fraction_of_box": float(kernel.area / np.prod(box_hi - box_lo)),
        "certified_over_reference": area / kernel.area,
        "certified_inside_reference": float(np.mean(kernel.contains(inside))) if len(inside) else 0.0,
        "overlays_fraction_of_box": {name: box_fraction(b, box_lo, box_hi) for name, b in overlays},
        "monte_carlo_states": VOLUME_STATES,
    }


def _reference_set(kernel) -> dict:
    return {
        "method": kernel.method,
        "grid": {"lo": list(kernel.grid.lo), "hi": list(kernel.grid.hi), "shape": list(kernel.grid.shape)},
        "volume": kernel.area,
        "fraction_of_grid_nodes": kernel.node_fraction,
    }


def _checks(s: BarrierSettings, barrier, model, system) -> dict:
    """The dense check on the model and the true-plant check of the backup law (each when asked for)."""
    out = {}
    grid = _check_grid(s, system)
    if grid[0] > 0:
        chk = dense_check(barrier, model, grid)
        out["dense_check"] = {
            "grid": list(grid),
            "states": chk.n_states,
            "fraction_feasible": chk.fraction_feasible,
            "fraction_backup": chk.fraction_backup,
            "inside_constraints": chk.inside_constraints,
            "method": chk.method,
        }
    if s.true_check > 0:
        tc = true_plant_check(barrier, system, s.true_check)
        out["true_plant_check"] = {
            "states": tc.n_states,
            "fraction_condition": tc.fraction_condition,
            "fraction_invariant": tc.fraction_invariant,
            "rollout_steps": tc.steps,
            "method": "dense sampling of C, true plant under the certified backup law",
        }
    return out


def _summary(meta: dict) -> dict:
    """The numbers of barrier.json's metadata a log line shows."""
    out = {k: meta[k] for k in ("area_certified", "area_kernel", "area_ratio") if k in meta}
    if "dense_check" in meta:
        out["dense_check_fraction"] = meta["dense_check"]["fraction_feasible"]
    if "true_plant_check" in meta:
        out["true_plant_check"] = [
            meta["true_plant_check"]["fraction_condition"],
            meta["true_plant_check"]["fraction_invariant"],
        ]
    if "volume" in meta:
        out["certified_fraction_of_box"] = meta["volume"]["certified_fraction_of_box"]
    return out


def certify_barrier(settings: BarrierSettings, out: str | Path) -> BarrierOutcome:
    """Synthesize, check and write `out/barrier.json` and `out/phase.npz` (see the module docstring).

    Raises ValueError on a bad setting (before any work) and when no barrier can be certified.
    """
    s = settings
    system = make_system(s.system)
    _check_settings(s, system)
    box_lo, box_hi = _model_box(s, system)
    model, source = _model(s, system, box_lo, box_hi)
    cache = s.cache
    t0 = time.perf_counter()
    res = synthesize(
        model,
        degree=_degree(s, system),
        gamma=s.gamma,
        budget_s=s.budget,
        controller_degree=s.controller_degree,
        walls=s.walls,
        solver=s.solver,
        cache=cache,
        regions=s.regions,
        wall_gamma=s.wall_gamma,
        **({} if s.max_rounds is None else {"max_rounds": s.max_rounds}),  # type: ignore[arg-type]
    )
    if res.barrier is None:
        raise ValueError(f"no barrier could be certified: {res.reason}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kernel = true_kernel(system, cache=cache)
    barrier = res.barrier
    meta = {
        **barrier.metadata,
        "area_certified": res.area,
        "area_kernel": kernel.area,
        "area_ratio": res.area / kernel.area,
        "model": source,
        "synthesis_time_s": res.time_s,
        "wall_time_s": time.perf_counter() - t0,
        "history": [r.__dict__ for r in res.history],
        "from_cache": res.reason == "cached",
        "system": system.name,
    }
    overlays = [(name, load_preset(name, system)) for name in system.phase_projection.overlays]
    if system.state_dim > 2:
        meta["volume"] = _volume(barrier, kernel, res.area, box_lo, box_hi, overlays)
        meta["reference_set"] = _reference_set(kernel)
    meta.update(_checks(s, barrier, model, system))
    barrier = dataclasses.replace(barrier, metadata=meta)
    barrier.save(out / "barrier.json")
    what = "area" if system.state_dim == 2 else "volume"
    ref = "the kernel" if kernel.method == "grid viability" else "the rollout reference set"
    data = phase_data(
        system,
        kernel,
        [barrier],
        [f"certified C (deg {_degree(s, system)}, {source})"],
        overlays=overlays,
        title=f"Certified C: {what} {res.area:.3g} = {res.area / kernel.area:.0%} of {ref}",
    )
    return BarrierOutcome(barrier, out / "barrier.json", data.save(out / PHASE_NPZ), _summary(meta))
