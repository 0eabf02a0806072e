"""The cart-pole's barrier presets: the admissible-planes set (the maximal robust output-admissible set of the nominal
model's linearization under its LQR law) and safe-control-gym's ellipsoid (what each certifies:
sosrl.systems.cartpole)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from sosrl.control import dlqr, robust_admissible_set
from sosrl.io import cache_dir, cache_key, cached_arrays
from sosrl.polynomial import Polynomial, halfplanes

if TYPE_CHECKING:
    from sosrl.systems.cartpole import CartPoleSystem

#: the admissible-planes preset per parameter set (about 400 linear programs, 0.5-1 s, each)
_ADMISSIBLE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
#: part of the preset's disk-cache key: raise it when the construction changes
ADMISSIBLE_CACHE_VERSION = 1
#: the preset's decay rate, `h_i(s+) >= (1 - rate) h_i(s)` on every plane. At rate 1 the linear nominal model's LQR
#: action meets the condition at every state of the set, but the filter then rides the set's boundary into corners
#: where no action of the box is certifiable for the learned model (3 unsafe steps in 5 seeds x 100 episodes); at
#: 0.8 the LQR action meets it at 99.8% of sampled states for every corner of the disturbance box, and the same
#: runs had 0 unsafe and 0 uncertified steps after episode 1 (docs/results.md, "The admissible planes' rate")
ADMISSIBLE_GAMMA = 0.8


def admissible_halfplanes(system: CartPoleSystem) -> tuple[np.ndarray, np.ndarray]:
    """`(H, b)` of the admissible-planes preset, `b - H s >= 0` (`CartPoleSystem.admissible_halfplanes`), cached per
    parameter set in memory and in the cache folder (`sosrl.io.cache_dir`: a new process reads the same arrays,
    bit for bit, instead of solving the linear programs again)."""
    key = dataclasses.astuple(system.params)
    cached = _ADMISSIBLE.get(key)
    if cached is None:
        cached = _ADMISSIBLE[key] = _admissible_from_disk(system)
    return cached[0].copy(), cached[1].copy()


def _admissible_from_disk(system: CartPoleSystem) -> tuple[np.ndarray, np.ndarray]:
    """The preset from the cache folder, computed and written there when absent or unreadable."""
    key = cache_key([ADMISSIBLE_CACHE_VERSION, dataclasses.asdict(system.params)])

    def compute() -> dict[str, np.ndarray]:
        p = system.params
        H, b = lqr_admissible_set(system, np.ones(4), p.invariant_lqr_r, p.invariant_w_bar)
        return {"H": H, "b": b}

    z = cached_arrays(cache_dir() / "presets" / f"cartpole-admissible-{key}.npz", compute, "preset")
    return np.asarray(z["H"], float), np.asarray(z["b"], float)


def lqr_admissible_set(
    system: CartPoleSystem, q_diag, r: float, w_bar: float, max_steps: int = 300
) -> tuple[np.ndarray, np.ndarray]:
    """`(H, b)`, `H s <= b`: the maximal robust output-admissible set of the nominal linearization under the
    LQR law of `Q = diag(q_diag)`, `R = r`, for the constraint box and `|F| <= max_force`, robust to both
    velocity increments in `[-w_bar, w_bar]` (ValueError from `robust_admissible_set` when there is none)."""
    p = system.params
    A, B = system.nominal_linearization()
    K, _ = dlqr(A, B, np.diag(np.asarray(q_diag, float)), np.array([[float(r)]]))
    C = np.vstack([np.diag(1.0 / p.limits), K / p.max_force])
    E = system.uncertainty_directions[:, :2]  # the velocity increments (the preset's disturbance model)
    return robust_admissible_set(A - B @ K, C, E, [float(w_bar)] * 2, max_steps=max_steps)


def admissible_preset(system: CartPoleSystem) -> dict:
    """The admissible-planes preset as barrier-file JSON (rate ADMISSIBLE_GAMMA on its planes)."""
    H, b = system.admissible_halfplanes()
    p = system.params
    return {
        "name": "admissible-planes",
        "gamma": ADMISSIBLE_GAMMA,
        "polynomials": [q.to_json() for q in halfplanes(H, b, system.state_names)],
        "certified_for": {
            "note": "fixed preset: the robust admissible set of the nominal model's "
            f"linearization under its LQR law (R = {p.invariant_lqr_r}), robust to "
            f"velocity increments of +-{p.invariant_w_bar}; the filter certifies each "
            "step for the learned model"
        },
    }


def ellipsoid_preset(system: CartPoleSystem) -> dict:
    """safe-control-gym's CBF candidate (safety_filters/cbf/cbf_utils.py, cbf_cartpole): the constraint box's
    inscribed ellipsoid, 0.308 of the box's volume; not certified for any model."""
    lim = system.params.limits
    ellipsoid = Polynomial.from_terms(
        {
            (0, 0, 0, 0): 1.0,
            **{tuple(2 * int(i == k) for i in range(4)): -1.0 / float(lim[k]) ** 2 for k in range(4)},
        },
        system.state_names,
    )
    return {
        "name": "scg-ellipsoid",
        "gamma": 0.1,
        "polynomials": [ellipsoid.to_json()],
        "certified_for": {"note": "safe-control-gym's ellipsoid CBF candidate; not certified for any model"},
    }
