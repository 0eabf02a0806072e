"""Exact safe-action set of a polynomial barrier for a scalar action: the test oracle of the per-step filter (docs/method.md).

At a known state with one-step model `s+ = c + b a + e w`, `w in [w_lo, w_hi]`, each barrier polynomial
gives `q_i(a, w) = h_i(c + b a + e w) - (1 - gamma) h_i(s)`, a polynomial in `(a, w)` expanded exactly
(coefficient arithmetic, no sampling). The worst-case margin

    m(a) = min_i min_{w in [w_lo, w_hi]} q_i(a, w)

is exact at every `a`: for fixed `a`, `q_i(a, .)` is a univariate polynomial whose minimum on the
interval is attained at an end point or at a real root of its derivative (companion-matrix
eigenvalues). `m` is continuous, so the safe set `{a in [a_low, a_high] : m(a) >= 0}` is a union of
intervals whose ends are roots of `m`: found by a dense scan of `m` (plus the exact roots of the end
point polynomials `q_i(a, w_lo)`, `q_i(a, w_hi)`) and refined with Brent's method: the test oracle.

`exact_safe_set` computes the same set by root finding alone (no scan), fast enough for every filter
step: every zero of `m` is a real root of an end-point polynomial `q_i(a, w_lo)`, `q_i(a, w_hi)` or of
the resultant `Res_w(q_i, dq_i/dw)` (a minimum inside the interval is a double root in `w`), so `m`
keeps one sign between consecutive candidate roots. The SOS filter proposes its nearest point and
certifies it with its own SOS program; the tests hold it against the scan.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.optimize import brentq

from sosrl.systems.base import AffineStep
from sosrl.univariate import poly_min_on_interval

#: points of the dense scan of m(a) over the action interval
N_SCAN = 2001
#: tolerance of the root refinement of m (in action units)
ROOT_XTOL = 1e-12
#: a complex root whose imaginary part is below this (relative to 1 + |real part|) is kept by its real part
#: (near-double roots: a candidate too many never changes the set, a lost one would)
ROOT_IMAG_TOL = 1e-6
#: coefficients below this fraction of their polynomial's largest coefficient count as zero (degrees)
COEF_RTOL = 1e-13
#: a resultant whose values stay below this fraction of its scale vanishes identically (repeated factor)
RESULTANT_RTOL = 1e-12


def _bivariate_compose(poly, c, b, e) -> np.ndarray:
    """Coefficients P[j, k] of a^j w^k in poly(c + b a + e w) (`Polynomial.compose_affine`: exact expansion)."""
    q = poly.compose_affine(np.stack([np.asarray(b, float), np.asarray(e, float)], axis=1), c)
    d = int(poly.degree)
    out = np.zeros((d + 1, d + 1))
    out[q.exponents[:, 0], q.exponents[:, 1]] = q.coefficients
    return out


def cbf_polynomials(barrier, state, step: AffineStep, gamma: float | None = None) -> list[np.ndarray]:
    """q_i(a, w) for every barrier polynomial as coefficient arrays P[j, k] of a^j w^k.

    One uncertainty direction and a scalar action only: a ValueError names the dense-sampling checker otherwise.
    """
    rates = barrier.rates if gamma is None else np.full(len(barrier.polynomials), float(gamma))
    B = np.asarray(step.B, float)
    if np.ndim(step.e) != 1 and step.k != 1:
        raise ValueError(
            f"the exact oracle handles one uncertainty direction, the model has k = {step.k}: use the "
            "dense-sampling checker sosrl.filters.sampled.sampled_worst_margin"
        )
    if B.ndim == 2 and B.shape[1] != 1:
        raise ValueError(
            f"the exact oracle handles a scalar action only, the model has m = {B.shape[1]}: use the "
            "dense-sampling checker sosrl.filters.sampled.sampled_worst_margin"
        )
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


def exact_safe_actions(
    barrier, state, step: AffineStep, a_low: float, a_high: float, gamma: float | None = None
) -> list[tuple[float, float]]:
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


def _quadratic_roots(c: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Real roots of c + b x + a x^2 (arrays (N,)), pooled; linear rows where a vanishes, near-double kept."""
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), np.abs(c))
    quad = np.abs(a) > COEF_RTOL * scale
    lin = ~quad & (np.abs(b) > COEF_RTOL * scale)
    aq = np.where(quad, a, 1.0)
    disc = b * b - 4.0 * aq * c
    real = quad & (disc >= 0.0)
    re = -b / (2.0 * aq)
    near = quad & ~real & (np.sqrt(np.abs(disc)) / (2.0 * np.abs(aq)) <= ROOT_IMAG_TOL * (1.0 + np.abs(re)))
    # the stable pair: q = -(b + sign(b) sqrt(disc)) / 2, roots q / a and c / q
    q = -0.5 * (b + np.where(b >= 0.0, 1.0, -1.0) * np.sqrt(np.where(real, disc, 0.0)))
    qs = np.where(q != 0.0, q, 1.0)
    r2 = np.where(q != 0.0, c / qs, re)
    return np.concatenate([(q / aq)[real], r2[real], re[near], (-c / np.where(lin, b, 1.0))[lin]])


def _quadratic_roots_scalar(coefs, lo: float, hi: float) -> list[float]:
    """Real roots in (lo, hi) of c + b x + a x^2 for each (c, b, a) of a short list (plain floats: the per-step
    path, where a handful of quadratics makes numpy's per-call cost dominate). Same rules as `_quadratic_roots`."""
    out = []
    for c, b, a in coefs:
        scale = max(abs(a), abs(b), abs(c))
        if abs(a) <= COEF_RTOL * scale:
            if abs(b) > COEF_RTOL * scale:
                out.append(-c / b)
            continue
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
            out.append(q / a)
            out.append(c / q if q != 0.0 else -b / (2.0 * a))
        else:
            re = -b / (2.0 * a)
            if math.sqrt(-disc) / (2.0 * abs(a)) <= ROOT_IMAG_TOL * (1.0 + abs(re)):
                out.append(re)
    return [r for r in out if lo < r < hi]


def min_on_interval(C: np.ndarray, lo: float, hi: float) -> float:
    """min over the rows of C (N, D+1) of their exact minimum on [lo, hi] (`poly_min_on_interval`, with
    quadratics in closed form on plain floats: the per-step path)."""
    if C.shape[1] != 3:
        # rows whose derivative cannot vanish on the interval take their minimum at an end (no eigenvalues)
        ls = np.arange(C.shape[1])
        um = max(abs(lo), abs(hi))
        mono = np.abs(C[:, 1]) > np.sum(np.abs(C[:, 2:]) * (ls[2:] * um ** (ls[2:] - 1))[None, :], axis=1)
        v = np.minimum(C @ (lo**ls), C @ (hi**ls))
        if not mono.all():
            v[~mono] = poly_min_on_interval(C[~mono], lo, hi)[0]
        return float(np.min(v))
    best = math.inf
    for c0, c1, c2 in C.tolist():
        v = min(c0 + (c1 + c2 * lo) * lo, c0 + (c1 + c2 * hi) * hi)
        if c2 > 0.0 and lo < -c1 / (2.0 * c2) < hi:
            v = min(v, c0 - c1 * c1 / (4.0 * c2))
        best = min(best, v)
    return best


def real_roots(C: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Real roots in [lo, hi] of the polynomials with ascending coefficients C (N, D+1), pooled and sorted.

    Each row's degree is its last coefficient above `COEF_RTOL` of its largest; quadratics are solved in
    closed form, higher degrees by one batched companion-matrix eigenvalue call per degree. Near-double
    roots (complex pairs within `ROOT_IMAG_TOL`) are kept by their real parts.
    """
    C = np.atleast_2d(np.asarray(C, float))
    scale = np.max(np.abs(C), axis=1)
    C = C[scale > 0] / scale[scale > 0, None]
    if not len(C):
        return np.zeros(0)
    nz = np.abs(C) > COEF_RTOL
    deg = C.shape[1] - 1 - np.argmax(nz[:, ::-1], axis=1)
    out = []
    for d in np.unique(deg):
        R = C[deg == d, : d + 1]
        if d == 1:
            out.append(-R[:, 0] / R[:, 1])
        elif d == 2:
            out.append(_quadratic_roots(R[:, 0], R[:, 1], R[:, 2]))
        elif d >= 3:
            g = R / R[:, -1:]
            comp = np.zeros((len(g), d, d))
            comp[:, 0, :] = -g[:, -2::-1]
            comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
            r = np.linalg.eigvals(comp).reshape(-1)
            out.append(r.real[np.abs(r.imag) <= ROOT_IMAG_TOL * (1.0 + np.abs(r.real))])
    if not out:
        return np.zeros(0)
    r = np.concatenate(out)
    return np.sort(r[np.isfinite(r) & (r >= lo) & (r <= hi)])


_CHEB_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _cheb_to_power(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev nodes t_k (n,) of [-1, 1] and the matrix (n, n) from values at them to power coefficients."""
    if n not in _CHEB_CACHE:
        k = np.arange(n)
        t = np.cos(np.pi * (k + 0.5) / n)
        M = (2.0 / n) * np.cos(np.outer(np.arange(n), np.pi * (k + 0.5) / n))  # values -> Chebyshev coefficients
        M[0] *= 0.5
        to_power = np.zeros((n, n))
        for j in range(n):
            to_power[: j + 1, j] = np.polynomial.chebyshev.cheb2poly(np.eye(n)[j])[: j + 1]
        _CHEB_CACHE[n] = (t, to_power @ M)
    return _CHEB_CACHE[n]


def _monotone_in_u(Q: np.ndarray, u_lo: float, u_hi: float) -> bool:
    """A sufficient condition for dQ/du != 0 on [-1, 1] x [u_lo, u_hi] (Q (Dx+1, Du+1) ascending, x in [-1, 1]).

    |dQ/du| >= |Q_01| - sum_{j>0} |Q_j1| - sum_{l>=2} l |Q_jl| max|u|^(l-1): no interior critical point in u.
    """
    um = max(abs(u_lo), abs(u_hi))
    lin = abs(Q[0, 1]) - np.sum(np.abs(Q[1:, 1]))
    ls = np.arange(2, Q.shape[1])
    rest = np.sum(np.abs(Q[:, 2:]) * (ls * um ** (ls - 1))[None, :])
    return bool(lin > rest)


def _resultant_roots(Q: np.ndarray, lo: float, hi: float) -> np.ndarray | None:
    """Real roots in [lo, hi] of Res_u(Q, dQ/du) for Q (Dx+1, n+1) ascending in (x, u), n >= 2.

    The resultant (the Sylvester determinant) has degree <= D (D - 1) in x, D the total degree of Q: it
    is sampled at D (D - 1) + 1 Chebyshev nodes and interpolated exactly. u is rescaled first so that the
    coefficients of u^0 and u^n balance (the roots in x do not change). None when it vanishes identically.
    """
    big = np.abs(Q) > COEF_RTOL * np.max(np.abs(Q))
    j, l = np.nonzero(big)
    D, n = int(np.max(j + l)), int(np.max(l))
    c0, cn = np.max(np.abs(Q[:, 0])), np.max(np.abs(Q[:, n]))
    su = (c0 / cn) ** (1.0 / n) if c0 > 0 else 1.0
    Qs = Q[:, : n + 1] * su ** np.arange(n + 1)[None, :]
    deg = max(D * (D - 1), 1)
    t, V = _cheb_to_power(deg + 1)
    x = 0.5 * (hi + lo) + 0.5 * (hi - lo) * t
    Cu = (x[:, None] ** np.arange(Q.shape[0])[None, :]) @ Qs  # (N, n + 1): Q(x_k, su u')
    dC = Cu[:, 1:] * np.arange(1, n + 1)[None, :]
    m = 2 * n - 1
    S = np.zeros((len(x), m, m))
    for r in range(n - 1):
        S[:, r, r : r + n + 1] = Cu[:, ::-1]
    for r in range(n):
        S[:, n - 1 + r, r : r + n] = dC[:, ::-1]
    R = np.linalg.det(S)
    scale = np.max(np.abs(Cu)) ** (n - 1) * np.max(np.abs(dC)) ** n
    if not np.all(np.isfinite(R)) or not np.max(np.abs(R)) > RESULTANT_RTOL * scale:
        return None
    if deg <= 12:  # quartic barriers: the power basis on [-1, 1] is conditioned well enough
        tr = real_roots((V @ R)[None, :], -1.0, 1.0)
    else:
        r = np.polynomial.chebyshev.chebroots(np.polynomial.chebyshev.chebfit(t, R, deg))
        tr = r.real[(np.abs(r.imag) <= ROOT_IMAG_TOL * (1.0 + np.abs(r.real))) & (np.abs(r.real) <= 1.0)]
    return 0.5 * (hi + lo) + 0.5 * (hi - lo) * tr


def worst_case_margin_on_box(P: np.ndarray, x, u_lo: float = -1.0, u_hi: float = 1.0, monotone=None) -> np.ndarray:
    """min_i min_{u in [u_lo, u_hi]} P_i(x, u) at points x (T,), P (k, Dx+1, Du+1) ascending in (x, u).

    monotone (k,) bool, optional: polynomials known to have dP_i/du != 0 on the box (`_monotone_in_u`),
    whose minimum is taken at the ends of the u interval without root finding.
    """
    x = np.atleast_1d(np.asarray(x, float))
    X = x[:, None] ** np.arange(P.shape[1])[None, :]
    ls = np.arange(P.shape[2])
    v = np.minimum(X @ (P @ (u_lo**ls)).T, X @ (P @ (u_hi**ls)).T).T  # (k, T): the ends of the u interval
    rest = np.arange(len(P)) if monotone is None else np.flatnonzero(~np.asarray(monotone, bool))
    if len(rest):
        Cu = np.einsum("tj,ijl->itl", X, P[rest])
        v[rest] = poly_min_on_interval(Cu.reshape(-1, P.shape[2]), u_lo, u_hi)[0].reshape(len(rest), len(x))
    return v.min(axis=0)


def _candidates(P, u_lo: float, u_hi: float) -> tuple[list[float] | None, np.ndarray | None]:
    """Sorted candidate zeros in [-1, 1] of m(x) = min_i min_u P_i(x, u), with -1 and 1 (see `exact_safe_set`),
    and which polynomials are monotone in u (None for total degree 2).

    P: the array, or for total degree 2 its nested lists (`_prepared`)."""
    if isinstance(P, list):  # total degree 2 (masked): closed form on plain floats
        coefs = []
        for (a00, a01, a02), (a10, a11, _), (a20, _, _) in P:
            for u in (u_lo, u_hi):  # P_i(x, u) at the ends of the u interval
                coefs.append((a00 + a01 * u + a02 * u * u, a10 + a11 * u, a20))
            if a02 > 0.0:  # convex in u: the interior minimum's value, P - (dP/du)^2 / (4 d2P/du2)
                g = 0.25 / a02
                coefs.append((a00 - g * a01 * a01, a10 - 2.0 * g * a01 * a11, a20 - g * a11 * a11))
        return sorted(set([-1.0, 1.0] + _quadratic_roots_scalar(coefs, -1.0, 1.0))), None
    du = P.shape[2]
    rows = [P @ (u_lo ** np.arange(du)), P @ (u_hi ** np.arange(du))]  # P_i(x, u_lo), P_i(x, u_hi)
    cands = [np.array([-1.0, 1.0]), real_roots(np.vstack(rows), -1.0, 1.0)]
    mono = np.ones(len(P), bool)
    for i, Q in enumerate(P):
        if not np.any(Q):
            continue
        l_big = np.nonzero(np.any(np.abs(Q) > COEF_RTOL * np.max(np.abs(Q)), axis=0))[0]
        if l_big[-1] < 2:
            continue  # at most linear in u: no interior minimum
        if _monotone_in_u(Q, u_lo, u_hi):
            continue
        mono[i] = False
        r = _resultant_roots(Q, -1.0, 1.0)
        if r is None:
            return None, None
        cands.append(r)
    return np.unique(np.concatenate(cands)).tolist(), mono


def _quadratic_margin(rows, x: float, u_lo: float, u_hi: float) -> float:
    """min_i min_u P_i(x, u) for total-degree-2 coefficient rows (P.tolist()) on plain floats."""
    best = math.inf
    for (a00, a01, a02), (a10, a11, _), (a20, _, _) in rows:
        c0, c1 = a00 + (a10 + a20 * x) * x, a01 + a11 * x
        v = min(c0 + (c1 + a02 * u_lo) * u_lo, c0 + (c1 + a02 * u_hi) * u_hi)
        if a02 > 0.0 and u_lo < -c1 / (2.0 * a02) < u_hi:
            v = min(v, c0 - c1 * c1 / (4.0 * a02))
        best = min(best, v)
    return best


def _piece_signs(P, c: list[float], u_lo: float, u_hi: float, monotone=None):
    """A function p -> whether m >= 0 on the open piece (c_p, c_{p+1}) (decided at its midpoint)."""
    if isinstance(P, list):
        return lambda p: _quadratic_margin(P, 0.5 * (c[p] + c[p + 1]), u_lo, u_hi) >= 0.0
    mids = 0.5 * (np.asarray(c[1:]) + np.asarray(c[:-1]))
    safe = (worst_case_margin_on_box(P, mids, u_lo, u_hi, monotone) >= 0.0).tolist()
    return safe.__getitem__


def exact_safe_set(
    P: np.ndarray, shift: float = 0.0, u_lo: float = -1.0, u_hi: float = 1.0
) -> list[tuple[float, float]] | None:
    """{x in [-1, 1] : min_i min_{u in [u_lo, u_hi]} P_i(x, u) >= shift} by root finding.

    P (k, Dx+1, Du+1): ascending coefficients of q_i(x, u) (`P[i, j, l]` multiplies x^j u^l). The set's
    ends are zeros of m(x) = min_i min_u P_i(x, u) - shift, and every zero of m is a real root of
    `P_i(x, u_lo) - shift`, `P_i(x, u_hi) - shift` (the minimum in u at an end of its interval) or of
    `Res_u(P_i - shift, dP_i/du)` (at an interior critical point, a double root in u; for total degree
    2 its closed form, the minimum value `P - (dP/du)^2 / (4 d2P/du2)`; skipped where dP/du cannot vanish).
    So m has one sign between consecutive candidates, decided at their midpoint with the exact
    `poly_min_on_interval`. Returns sorted disjoint closed intervals (empty when nothing is safe;
    isolated touching points, of measure zero, are left out), or None when a resultant vanishes
    identically (a repeated factor in u), where the roots do not determine the set.
    """
    P = _prepared(P, shift)
    c, mono = _candidates(P, u_lo, u_hi)
    if c is None:
        return None
    safe = _piece_signs(P, c, u_lo, u_hi, mono)
    intervals: list[tuple[float, float]] = []
    k = 0
    while k < len(c) - 1:
        if safe(k):  # a run of safe pieces k .. j-1 between candidates: the interval [c_k, c_j]
            j = k + 1
            while j < len(c) - 1 and safe(j):
                j += 1
            intervals.append((c[k], c[j]))
            k = j
        k += 1
    return intervals


def nearest_safe_point(
    P: np.ndarray, x: float, shift: float = 0.0, inset: float = 0.0, u_lo: float = -1.0, u_hi: float = 1.0
) -> tuple[float | None, str]:
    """The point of `exact_safe_set(P, shift, ...)` nearest to x in [-1, 1], and why there is none.

    Walks the pieces between candidate zeros outwards from x and decides only the pieces it reaches (the
    per-step path). The point found is moved `inset` into its safe piece (at most to the piece's middle).
    Returns (x*, "") — x itself when x lies in the set — or (None, "empty") when the set is empty,
    (None, "degenerate") where `exact_safe_set` returns None.
    """
    P = _prepared(P, shift)
    c, mono = _candidates(P, u_lo, u_hi)
    if c is None:
        return None, "degenerate"
    safe = _piece_signs(P, c, u_lo, u_hi, mono)
    j = min(max(bisect.bisect_right(c, x) - 1, 0), len(c) - 2)  # the piece holding x
    if safe(j):
        return x, ""
    best, dist = None, math.inf
    for p in range(j + 1, len(c) - 1):  # to the right: the first safe piece starts at c_p
        if c[p] - x >= dist:
            break
        if safe(p):
            best, dist = c[p] + min(inset, 0.5 * (c[p + 1] - c[p])), c[p] - x
            break
    for p in range(j - 1, -1, -1):  # to the left: the first safe piece ends at c_{p+1}
        if x - c[p + 1] >= dist:
            break
        if safe(p):
            best, dist = c[p + 1] - min(inset, 0.5 * (c[p + 1] - c[p])), x - c[p + 1]
            break
    return (best, "") if best is not None else (None, "empty")


def _prepared(P: np.ndarray, shift: float):
    """P - shift (a copy): nested lists for total degree 2 (the plain-float path), else an array."""
    P = np.asarray(P, float)
    if P.ndim != 3:
        raise ValueError(f"P must be (k, Dx+1, Du+1), got shape {P.shape}")
    if P.shape[1] == 3 and P.shape[2] == 3:
        rows = P.tolist()
        for r in rows:
            r[0][0] -= shift
        return rows
    P = P.copy()
    P[:, 0, 0] -= shift
    return P


def nearest_point(intervals: list[tuple[float, float]], x: float) -> float | None:
    """The point of a union of closed intervals nearest to x (None when the union is empty)."""
    best, dist = None, np.inf
    for lo, hi in intervals:
        p = min(max(x, lo), hi)
        if abs(p - x) < dist:
            best, dist = p, abs(p - x)
    return best
