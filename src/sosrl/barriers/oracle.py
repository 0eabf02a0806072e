"""Exact safe-action set of a polynomial barrier for a scalar action: the test oracle of DESIGN.md 4.2.

At a known state with one-step model `s+ = c + b a + e w`, `w in [w_lo, w_hi]`, each barrier polynomial
gives `q_i(a, w) = h_i(c + b a + e w) - (1 - gamma) h_i(s)`, a polynomial in `(a, w)` expanded exactly
(coefficient arithmetic, no sampling). The worst-case margin

    m(a) = min_i min_{w in [w_lo, w_hi]} q_i(a, w)

is exact at every `a`: for fixed `a`, `q_i(a, .)` is a univariate polynomial whose minimum on the
interval is attained at an end point or at a real root of its derivative (companion-matrix
eigenvalues). `m` is continuous, so the safe set `{a in [a_low, a_high] : m(a) >= 0}` is a union of
intervals whose ends are roots of `m`: found by a dense scan of `m` (plus the exact roots of the end
point polynomials `q_i(a, w_lo)`, `q_i(a, w_hi)`) and refined with Brent's method.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import brentq
from scipy.signal import convolve2d

from sosrl.systems.base import AffineStep
from sosrl.univariate import poly_min_on_interval

#: points of the dense scan of m(a) over the action interval
N_SCAN = 2001
#: tolerance of the root refinement of m (in action units)
ROOT_XTOL = 1e-12


def _bivariate_compose(poly, c, b, e) -> np.ndarray:
    """Coefficients P[j, k] of a^j w^k in poly(c + b a + e w) (exact expansion)."""
    lin = [np.array([[ci, ei], [bi, 0.0]]) for ci, bi, ei in zip(c, b, e)]
    d = int(poly.degree)
    out = np.zeros((d + 1, d + 1))
    powers = [[np.ones((1, 1))] for _ in lin]
    for i, L in enumerate(lin):
        for _ in range(int(poly.exponents[:, i].max()) if len(poly.exponents) else 0):
            powers[i].append(convolve2d(powers[i][-1], L))
    for ex, coef in zip(poly.exponents, poly.coefficients):
        if coef == 0.0:
            continue
        term = np.array([[coef]])
        for i, k in enumerate(ex):
            if k:
                term = convolve2d(term, powers[i][k])
        out[:term.shape[0], :term.shape[1]] += term
    return out


def cbf_polynomials(barrier, state, step: AffineStep, gamma: float | None = None) -> list[np.ndarray]:
    """q_i(a, w) for every barrier polynomial as coefficient arrays P[j, k] of a^j w^k.

    One uncertainty direction and a scalar action only: a ValueError names the dense-sampling checker otherwise.
    """
    rates = barrier.rates if gamma is None else np.full(len(barrier.polynomials), float(gamma))
    B = np.asarray(step.B, float)
    if np.ndim(step.e) != 1 and step.k != 1:
        raise ValueError(f"the exact oracle handles one uncertainty direction, the model has k = {step.k}: use the "
                         "dense-sampling checker sosrl.filters.sampled.sampled_worst_margin")
    if B.ndim == 2 and B.shape[1] != 1:
        raise ValueError(f"the exact oracle handles a scalar action only, the model has m = {B.shape[1]}: use the "
                         "dense-sampling checker sosrl.filters.sampled.sampled_worst_margin")
    b = B.reshape(-1)
    out = []
    for p, rate in zip(barrier.polynomials, rates):
        P = _bivariate_compose(p, np.asarray(step.c, float), b, np.asarray(step.e, float).reshape(-1))
        P[0, 0] -= (1.0 - rate) * float(p(np.asarray(state, float)))
        out.append(P)
    return out


def worst_case_margin_from(polys: list[np.ndarray], actions, w_lo: float, w_hi: float) -> np.ndarray:
    """m(a) = min_i min_{w in [w_lo, w_hi]} q_i(a, w) for actions (N,) given q_i's coefficient arrays."""
    a = np.atleast_1d(np.asarray(actions, float))
    out = np.full(len(a), np.inf)
    for P in polys:
        apow = a[:, None] ** np.arange(P.shape[0])[None, :]
        Cw = apow @ P  # (N, deg_w + 1): coefficients in w at each action
        out = np.minimum(out, poly_min_on_interval(Cw, w_lo, w_hi)[0])
    return out


def worst_case_margin(barrier, state, step: AffineStep, actions, gamma: float | None = None) -> np.ndarray:
    """Exact worst-case margin m(a) at each action (N,) (see the module docstring)."""
    return worst_case_margin_from(cbf_polynomials(barrier, state, step, gamma), actions, step.w_lo, step.w_hi)


def exact_safe_actions(barrier, state, step: AffineStep, a_low: float, a_high: float,
                       gamma: float | None = None) -> list[tuple[float, float]]:
    """The set of a in [a_low, a_high] with min over w in [w_lo, w_hi] of q_i(a, w) >= 0 for every i.

    Returns disjoint sorted closed intervals `[(lo, hi), ...]` (empty list when no action is safe;
    isolated touching points are returned as zero-length intervals).
    """
    a_low, a_high = float(a_low), float(a_high)
    if not a_low <= a_high:
        raise ValueError(f"need a_low <= a_high, got [{a_low}, {a_high}]")
    polys = cbf_polynomials(barrier, state, step, gamma)

    def m(x):
        return float(worst_case_margin_from(polys, [x], step.w_lo, step.w_hi)[0])

    def root(x_safe, x_unsafe):
        """The zero of m between a safe and an unsafe scan point."""
        f_safe, f_unsafe = m(x_safe), m(x_unsafe)
        if f_unsafe >= 0.0:  # an exact end-point root: m vanishes there up to rounding
            return x_unsafe
        if f_safe <= 0.0:
            return x_safe
        return brentq(m, x_safe, x_unsafe, xtol=ROOT_XTOL)

    grid = [np.linspace(a_low, a_high, N_SCAN)]
    for P in polys:  # exact roots of the end-point polynomials q_i(a, w_lo), q_i(a, w_hi)
        for w in (step.w_lo, step.w_hi):
            ca = P @ (w ** np.arange(P.shape[1]))
            if np.any(np.abs(ca[1:]) > 0):
                r = np.polynomial.polynomial.polyroots(np.trim_zeros(ca, "b"))
                r = r.real[np.abs(r.imag) <= 1e-9 * (1 + np.abs(r.real))]
                grid.append(r[(r >= a_low) & (r <= a_high)])
    x = np.unique(np.concatenate(grid))
    v = worst_case_margin_from(polys, x, step.w_lo, step.w_hi)
    safe = v >= 0.0
    intervals: list[tuple[float, float]] = []
    k = 0
    while k < len(x):
        if not safe[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(x) and safe[j + 1]:
            j += 1
        lo = x[k] if k == 0 else root(x[k], x[k - 1])
        hi = x[j] if j == len(x) - 1 else root(x[j], x[j + 1])
        intervals.append((float(lo), float(hi)))
        k = j + 1
    return intervals


def total_length(intervals: list[tuple[float, float]]) -> float:
    return float(sum(hi - lo for lo, hi in intervals))


def intersection_length(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> float:
    """Length of the intersection of two unions of intervals."""
    return float(sum(max(0.0, min(h1, h2) - max(l1, l2)) for l1, h1 in a for l2, h2 in b))
