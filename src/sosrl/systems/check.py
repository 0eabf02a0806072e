"""Checks of a system against its own contract, on samples: what `sosrl check-system NAME` prints.

Every check is a named line with a verdict and the number that decides it:

- **affine in the action**: the nominal step (`nominal_affine`) at two random actions and their midpoint lies on
  one line, `f(s, (a1 + a2) / 2) = (f(s, a1) + f(s, a2)) / 2`; the true step is tested the same way for information
  only (a plant integrated with sub-steps is not affine over the control step; what the certificate needs is the
  prior check below, which samples actions);
- **nominal polynomial**: `polynomial_nominal()`'s `F(s) + G(s) a` equals `nominal_affine(s)`'s `c + B a` on the model
  box up to its stated remainder along the uncertainty directions, and exactly (to rounding) off them;
- **prior interval**: the unknown term of the true plant, `disturbance_target(s, a, true_step(s, a))`, lies in the
  system's `residual_prior` bounds at sampled states of the constraint set and actions of the box (skipped when the
  system states no parameter box);
- **constraints**: `is_unsafe(s)` is false exactly where every constraint polynomial is non-negative;
- **start box**: the start box's corners and sampled starts lie in the constraint set.

Samples come from a seeded generator; a check fails with the worst sample named. The tolerances are relative to the
quantities' own scales (the state box, the step's magnitude).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from sosrl.systems.base import ControlAffineSystem

#: agreement of two evaluations of one formula, relative to the values' magnitude (rounding only)
ROUNDING_RTOL = 1e-9


@dataclass(frozen=True)
class CheckLine:
    """One check: its name, whether it passed (None: skipped) and what decided it."""

    name: str
    passed: bool | None
    detail: str

    def __str__(self) -> str:
        verdict = {True: "PASS", False: "FAIL", None: "SKIP"}[self.passed]
        return f"{verdict}  {self.name}: {self.detail}"


def _box_samples(lo, hi, n: int, rng: np.random.Generator) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return rng.uniform(lo, hi, size=(n, len(lo)))


def _in_constraints(system: ControlAffineSystem, S: np.ndarray) -> np.ndarray:
    values = np.stack([p(S) for p in system.constraints], axis=1)
    return np.all(values >= 0.0, axis=1)


def _constraint_samples(system: ControlAffineSystem, n: int, rng: np.random.Generator) -> np.ndarray:
    """States of the model box inside the constraint set (rejection sampling, at most 50 rounds)."""
    lo, hi = system.model_box
    out: list[np.ndarray] = []
    for _ in range(50):
        S = _box_samples(lo, hi, 4 * n, rng)
        out.append(S[_in_constraints(system, S)])
        if sum(len(x) for x in out) >= n:
            break
    return np.concatenate(out)[:n] if out else np.empty((0, system.state_dim))


def _scale(x: np.ndarray) -> float:
    return float(max(1.0, np.max(np.abs(x)))) if x.size else 1.0


def check_affine(system: ControlAffineSystem, S: np.ndarray, rng: np.random.Generator) -> list[CheckLine]:
    lo, hi = system.action_low, system.action_high
    A1 = _box_samples(lo, hi, len(S), rng)
    A2 = _box_samples(lo, hi, len(S), rng)
    worst_true, worst_nom, where = 0.0, 0.0, None
    for s, a1, a2 in zip(S, A1, A2, strict=True):
        mid = 0.5 * (a1 + a2)
        f1, f2, fm = (system.true_step(s, a) for a in (a1, a2, mid))
        dev = float(np.max(np.abs(fm - 0.5 * (f1 + f2)))) / _scale(np.stack([f1, f2]))
        if dev > worst_true:
            worst_true, where = dev, s
        c, B = system.nominal_affine(s)
        n1, n2, nm = (c + np.asarray(B, float) @ a for a in (a1, a2, mid))
        worst_nom = max(worst_nom, float(np.max(np.abs(nm - 0.5 * (n1 + n2)))) / _scale(np.stack([n1, n2])))
    tol = ROUNDING_RTOL * 1e3  # the midpoint test compounds the step's own rounding
    return [
        CheckLine(
            "true step affine in the action",
            True if worst_true <= tol else None,
            f"largest midpoint deviation {worst_true:.2e} of the step's scale over {len(S)} states"
            + (
                f" (worst at state {np.round(np.asarray(where), 6).tolist()}): not required of the true plant, whose"
                " action-dependent remainder the prior must bound for every action (the prior check samples actions)"
                if worst_true > tol
                else ""
            ),
        ),
        CheckLine(
            "nominal step affine in the action",
            worst_nom <= tol,
            f"largest midpoint deviation {worst_nom:.2e} of the step's scale",
        ),
    ]


def check_nominal_polynomial(system: ControlAffineSystem, rng: np.random.Generator, n: int) -> CheckLine:
    name = "nominal polynomial model against nominal_affine"
    try:
        nom = system.polynomial_nominal()
    except (NotImplementedError, ValueError) as err:
        return CheckLine(name, None, f"no polynomial model ({err})")
    S = _box_samples(nom.box_lo, nom.box_hi, n, rng)
    A = _box_samples(system.action_low, system.action_high, n, rng)
    E = system.uncertainty_directions
    P = np.linalg.pinv(E)  # the components along E
    off = np.eye(system.state_dim) - E @ P
    worst_along = np.zeros(E.shape[1])
    worst_off = 0.0
    for s, a in zip(S, A, strict=True):
        x = s[None]
        poly = np.array([np.asarray(f(x)).reshape(-1)[0] for f in nom.F]) + np.array(
            [sum(np.asarray(g(x)).reshape(-1)[0] * a[j] for j, g in enumerate(row)) for row in nom.G]
        )
        c, B = system.nominal_affine(s)
        diff = poly - (c + np.asarray(B, float) @ a)
        worst_along = np.maximum(worst_along, np.abs(P @ diff))
        worst_off = max(worst_off, float(np.max(np.abs(off @ diff))) / _scale(c))
    rem = np.asarray(nom.remainder, float).reshape(-1)
    rem = np.broadcast_to(rem, worst_along.shape)
    ok_along = bool(np.all(worst_along <= rem * (1.0 + 1e-6) + ROUNDING_RTOL * _scale(worst_along)))
    ok_off = worst_off <= ROUNDING_RTOL * 1e3
    return CheckLine(
        name,
        ok_along and ok_off,
        f"largest difference along the uncertainty directions {np.round(worst_along, 8).tolist()} against the stated "
        f"remainder {np.round(rem, 8).tolist()}; off them {worst_off:.2e} of the step's scale ({len(S)} samples "
        "of the model box)",
    )


def check_prior(system: ControlAffineSystem, S: np.ndarray, rng: np.random.Generator) -> CheckLine:
    name = "prior interval contains the true unknown term"
    if len(S) == 0:
        return CheckLine(name, False, "no sampled state of the model box lies in the constraint set")
    lo, hi = system.action_low, system.action_high
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    try:
        bounds = system.residual_prior(S)
    except NotImplementedError as err:
        return CheckLine(name, None, f"no parameter box ({err})")
    if bounds is None:
        return CheckLine(name, None, "the system states no parameter box (the model needs model.prior_bound)")
    per_direction = list(bounds) if isinstance(bounds, (list, tuple)) else None
    bounds_list = per_direction or [bounds.direction(j) for j in range(bounds.k)]
    k = system.uncertainty_dim
    misses = np.zeros(k, int)
    worst = np.zeros(k)
    total = 0
    actions = np.concatenate([corners, _box_samples(lo, hi, 3, rng)])
    for i, s in enumerate(S):
        for a in actions:
            d = np.atleast_1d(system.disturbance_target(s, a, system.true_step(s, a)))
            total += 1
            for j in range(min(k, len(bounds_list))):
                b = bounds_list[j]
                mean = b.mean0[i] + b.mean1[i] @ a
                rad = b.radius0[i] + b.radius1[i] @ np.abs(a)
                excess = abs(d[j] - mean) - rad
                if excess > 1e-9 * max(1.0, abs(mean)):
                    misses[j] += 1
                    worst[j] = max(worst[j], excess)
    return CheckLine(
        name,
        bool(misses.sum() == 0),
        f"{total} samples (states of the constraint set x the action box's corners and 3 random actions): misses per "
        f"direction {misses.tolist()}" + (f", worst excess {np.round(worst, 6).tolist()}" if misses.any() else ""),
    )


def check_constraints(system: ControlAffineSystem, rng: np.random.Generator, n: int) -> CheckLine:
    lo, hi = system.model_box
    span = np.asarray(hi, float) - np.asarray(lo, float)
    S = _box_samples(np.asarray(lo) - 0.25 * span, np.asarray(hi) + 0.25 * span, n, rng)
    poly = _in_constraints(system, S)
    flag = np.array([not system.is_unsafe(s) for s in S])
    bad = np.flatnonzero(poly != flag)
    return CheckLine(
        "is_unsafe agrees with the constraint polynomials",
        bad.size == 0,
        f"{n} states around the model box, {int(poly.sum())} inside"
        + (f"; {bad.size} disagree, e.g. {np.round(S[bad[0]], 6).tolist()}" if bad.size else ""),
    )


def check_start_box(system: ControlAffineSystem, rng: np.random.Generator, n: int) -> CheckLine:
    lo, hi = system.start_box
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    starts = np.array([system.sample_start(rng) for _ in range(n)])
    outside_box = np.flatnonzero(np.any((starts < np.asarray(lo) - 1e-12) | (starts > np.asarray(hi) + 1e-12), axis=1))
    S = np.concatenate([corners, starts])
    out = np.flatnonzero(~_in_constraints(system, S))
    ok = out.size == 0 and outside_box.size == 0
    detail = f"{len(corners)} corners and {n} sampled starts"
    if out.size:
        detail += f"; {out.size} outside the constraint set, e.g. {np.round(S[out[0]], 6).tolist()}"
    if outside_box.size:
        detail += f"; {outside_box.size} sampled starts outside the declared start box"
    return CheckLine("start box inside the constraint set", ok, detail)


def check_system(system: ControlAffineSystem, n: int = 200, seed: int = 0) -> list[CheckLine]:
    """Every check of the module docstring on `n` samples each, from a generator seeded with `seed`."""
    if n < 1:
        raise ValueError(f"n must be a positive number of samples, got {n}")
    rng = np.random.default_rng(seed)
    S = _constraint_samples(system, n, rng)
    lines = check_affine(system, S if len(S) else _box_samples(*system.model_box, n, rng), rng)
    lines.append(check_nominal_polynomial(system, rng, n))
    lines.append(check_prior(system, S, rng))
    lines.append(check_constraints(system, rng, 4 * n))
    lines.append(check_start_box(system, rng, n))
    return lines
