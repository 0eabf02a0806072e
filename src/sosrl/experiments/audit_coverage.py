"""Calibration of the learned model against the true plant (sosrl.experiments.model_audit): coverage of the true
residual by the model's intervals and by the system's parameter-box prior, over state sets x action grids.

- `residual_coverage`: over states (N, n) x actions (M, m), the fraction of points where the true residual
  `d_true(s, a) - mean(s, a)` lies inside the filter's interval `W(s) = [-half(s), half(s)]` (valid for every
  action) and inside the GP's own pointwise interval `mean -+ k std(s, a)` (no floor, no margin: the GP's
  calibration), for several `k_delta`, with the widths.
- `box_coverage`: per (state, action), whether every direction's true residual lies in `W(s)` (jointly and per
  direction), the half-widths and the largest excess; `prior_coverage`: the same for the system's parameter-box
  prior (`residual_prior`, no floor).
- `state_sets`: the visited states, the same moved by the system's `perturbation_scale`, random valid states;
  `grid_states`, `action_grid`: regular grids of a state box and of the action box.
"""

from __future__ import annotations

import numpy as np

from sosrl.grids import box_grid, box_vertices
from sosrl.models.learned import LearnedModel


def true_residual(system, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """`d` of the true plant (undisturbed `true_step`) at states (N, n) and actions (N, m) -> (N,)."""
    S1 = system.true_step_batch(states, actions)
    return np.array([system.disturbance_target(s, a, s1) for s, a, s1 in zip(states, actions, S1)])


def residual_coverage(
    model: LearnedModel,
    states: np.ndarray,
    actions: np.ndarray,
    k_deltas=(1.0, 2.0, 3.0),
    inside: np.ndarray | None = None,
) -> dict:
    """Coverage of the true residual by the model's intervals over states x actions (module docstring).

    `inside` (N,) bool marks a sub-region of the states (e.g. the viability kernel) reported separately.
    Returns {"k=1": {...}, ...} with `coverage_W`, `coverage_pointwise`, `halfwidth_median`, `_mean`,
    `_max`, `_min` (of W's half-width over the states) and the same coverage within `inside`.
    """
    system = model.system
    if model.k > 1:
        return box_coverage(model, states, actions, k_deltas, inside)
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    N, M = len(S), len(A)
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M)
    if model.has_data:
        ap = model.gp.affine_predict(S)
        mean = ap.m0[:, None] + np.einsum("nj,mj->nm", ap.m1, A)
        std = np.stack([ap.std(a) for a in A], axis=1)
        box_std = ap.box_std(system.action_low, system.action_high)
    else:
        m0, m1, half = model._prior_interval(S)
        mean = m0[:, None] + np.einsum("nj,mj->nm", m1, A)
        std, box_std = None, None
    err = np.abs(d - mean)
    out = {"n_states": N, "n_actions": M, "source": model.source}
    for k in k_deltas:
        if box_std is not None:
            half = np.maximum(k * box_std, model.min_halfwidth) + model.margin
            point = k * std  # the GP's own interval at the action: no floor, no margin
        else:
            point = half[:, None] + 0.0 * err
        cov = err <= half[:, None] + 1e-12
        entry = {
            "coverage_W": float(cov.mean()),
            "coverage_pointwise": float((err <= point + 1e-12).mean()),
            "halfwidth_median": float(np.median(half)),
            "halfwidth_mean": float(np.mean(half)),
            "halfwidth_min": float(np.min(half)),
            "halfwidth_max": float(np.max(half)),
            "max_error": float(err.max()),
        }
        if inside is not None and np.any(inside):
            entry["coverage_W_inside"] = float(cov[inside].mean())
            entry["halfwidth_median_inside"] = float(np.median(half[inside]))
        out[f"k={k:g}"] = entry
    return out


#: a true residual counts as inside W up to this (the rounding of the plant and model evaluation; the online check's
#: CHECK_TOL)
COVERAGE_TOL = 1e-9


def box_coverage(
    model: LearnedModel,
    states: np.ndarray,
    actions: np.ndarray,
    k_deltas=(2.0,),
    inside: np.ndarray | None = None,
) -> dict:
    """Coverage of the true residual by the model's interval box W(s) over states (N, n) x actions (M, m), any k.

    Returns {"n_states", "n_actions", "source", "k=<k>": {...}} with, per k_delta: `coverage_W` (fraction of
    (state, action) points where every direction's residual lies in its interval), `coverage_W_direction` (k,),
    `halfwidth_median` (k,), `max_excess` (k,; how far the worst residual lies outside, <= 0 inside),
    `prior_fraction` (k,; the fraction of states whose interval is the prior's), `coverage_W_inside` within
    `inside` (N,) when given.
    """
    system = model.system
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    N, M, k = len(S), len(A), model.k
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M, k)
    Ac = np.clip(A, system.action_low, system.action_high)
    out = {"n_states": N, "n_actions": M, "source": model.source}
    for kd in k_deltas:
        m0, m1, half, prior = model.interval_arrays(S, k_delta=kd)
        mean = m0[:, None, :] + np.einsum("nkm,am->nak", m1, Ac)
        excess = np.abs(d - mean) - half[:, None, :]
        cov = excess <= COVERAGE_TOL
        entry = {
            "coverage_W": float(cov.all(axis=2).mean()),
            "coverage_W_direction": cov.mean(axis=(0, 1)).tolist(),
            "halfwidth_median": np.median(half, axis=0).tolist(),
            "max_excess": excess.max(axis=(0, 1)).tolist(),
            "prior_fraction": prior.mean(axis=0).tolist(),
        }
        if inside is not None and np.any(inside):
            entry["coverage_W_inside"] = float(cov[inside].all(axis=2).mean())
        out[f"k={kd:g}"] = entry
    return out


def prior_coverage(system, states: np.ndarray, actions: np.ndarray) -> dict | None:
    """Coverage of the true residual by the system's parameter-box prior (`residual_prior`, without the model's
    floor) over states (N, n) x actions (M, m): `coverage_direction` (k,), `max_excess` (k,), `max_abs_residual`
    (k,). None when the system states no parameter box."""
    S = np.atleast_2d(np.asarray(states, float))
    A = np.atleast_2d(np.asarray(actions, float))
    pr = system.residual_prior(S)
    if pr is None:
        return None
    N, M, k = len(S), len(A), system.uncertainty_dim
    SS, AA = np.repeat(S, M, axis=0), np.tile(A, (N, 1))
    d = true_residual(system, SS, AA).reshape(N, M, k)
    Ac = np.clip(A, system.action_low, system.action_high)
    m0 = np.asarray(pr.mean0, float).reshape(N, 1, k)
    m1 = np.asarray(pr.mean1, float).reshape(N, k, -1)
    r0 = np.asarray(pr.radius0, float).reshape(N, 1, k)
    r1 = np.asarray(pr.radius1, float).reshape(N, k, -1)
    centre = m0 + np.einsum("nkm,am->nak", m1, Ac)
    radius = r0 + np.einsum("nkm,am->nak", r1, np.abs(Ac))
    excess = np.abs(d - centre) - radius
    return {
        "n_states": N,
        "n_actions": M,
        "coverage_direction": (excess <= COVERAGE_TOL).mean(axis=(0, 1)).tolist(),
        "max_excess": excess.max(axis=(0, 1)).tolist(),
        "max_abs_residual": np.abs(d).max(axis=(0, 1)).tolist(),
    }


def state_sets(system, visited: np.ndarray, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The calibration's state sets: `visited` (at most n of the given states), `perturbed` (those moved by a
    uniform draw in +-`perturbation_scale` per coordinate) and `random` (n of `sample_valid_states`)."""
    V = np.atleast_2d(np.asarray(visited, float))
    if len(V) > n:
        V = V[rng.choice(len(V), size=n, replace=False)]
    scale = system.perturbation_scale()
    P = V + rng.uniform(-1.0, 1.0, size=V.shape) * scale[None, :]
    return {"visited": V, "perturbed": P, "random": system.sample_valid_states(rng, n)}


def grid_states(lo, hi, shape) -> np.ndarray:
    """The nodes of a regular grid over the box [lo, hi] with `shape` nodes per coordinate, (N, n)."""
    return box_grid(lo, hi, shape)


def action_grid(system, n: int) -> np.ndarray:
    """`n` points per action coordinate over the action box, with its vertices, (M, m)."""
    grid = box_grid(system.action_low, system.action_high, n)
    return np.unique(np.vstack([grid, box_vertices(system.action_low, system.action_high)]), axis=0)
