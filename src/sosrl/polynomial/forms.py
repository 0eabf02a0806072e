"""Polynomials of common shapes: quadratic forms, half-planes and their plane form, coordinate bounds of constraints."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from sosrl.polynomial.sparse import Polynomial


def quadratic_form(P: np.ndarray, variables: Iterable[str] = (), constant: float = 1.0) -> Polynomial:
    """`constant - x^T P x` for a symmetric P (n, n), from its upper triangle: `-P_ii x_i^2` and `-2 P_ij x_i x_j`
    (i < j), zero coefficients left out; variables: the names (none: unnamed). A P that is not symmetric (to
    rounding) is refused."""
    P = np.asarray(P, float)
    n = P.shape[0]
    if P.shape != (n, n) or not np.allclose(P, P.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(P).max()))):
        raise ValueError(f"quadratic_form: P must be a symmetric square matrix, got {P.tolist()}")
    terms: dict[tuple[int, ...], float] = {tuple([0] * n): constant}
    for i in range(n):
        for j in range(i, n):
            k = [0] * n
            k[i] += 1
            k[j] += 1
            terms[tuple(k)] = -P[i, i] if i == j else -2 * P[i, j]
    names = tuple(variables)
    return Polynomial.from_terms(terms, names or n)


def halfplanes(H: np.ndarray, b: np.ndarray, variables: Sequence[str]) -> list[Polynomial]:
    """The half-planes `b_i - H_i x >= 0` as polynomials of degree 1, one per row of H (N, n).

    >>> [p.terms() for p in halfplanes(np.array([[1.0, -2.0]]), np.array([3.0]), ("x", "y"))]
    [{(0, 0): 3.0, (1, 0): -1.0, (0, 1): 2.0}]
    """
    H, b = np.atleast_2d(np.asarray(H, float)), np.atleast_1d(np.asarray(b, float))
    if H.shape != (len(b), len(variables)):
        raise ValueError(f"halfplanes: H {H.shape} must be ({len(b)}, {len(variables)}) for {len(b)} offsets")
    zero = tuple([0] * H.shape[1])
    out = []
    for Hi, bi in zip(H, b):
        terms = {zero: float(bi)}
        for j in np.flatnonzero(Hi):
            e = [0] * H.shape[1]
            e[j] = 1
            terms[tuple(e)] = -float(Hi[j])
        out.append(Polynomial.from_terms(terms, tuple(variables)))
    return out


def plane_form(polys: Sequence[Polynomial]) -> tuple[np.ndarray, np.ndarray]:
    """`(h0 (P,), G (P, n))` with `p_i(x) = h0_i + G_i . x` for polynomials of degree <= 1 (`halfplanes`' inverse,
    `b = h0`, `H = -G`).

    >>> h0, G = plane_form(halfplanes(np.array([[1.0, -2.0]]), np.array([3.0]), ("x", "y")))
    >>> h0.tolist(), G.tolist()
    ([3.0], [[-1.0, 2.0]])
    """
    if any(p.degree > 1 for p in polys):
        raise ValueError("plane_form: every polynomial must have degree <= 1")
    n = polys[0].n_vars
    h0, G = np.zeros(len(polys)), np.zeros((len(polys), n))
    for i, p in enumerate(polys):
        h0[i], G[i] = p.affine_part()
    return h0, G


def coordinate_wall(p: Polynomial) -> tuple[int, float] | None:
    """`(k, b)` when `p(x) = c - a x_k^2` with `c, a > 0`, i.e. `p >= 0` is the slab `|x_k| <= b = sqrt(c / a)`;
    None for any other polynomial.

    >>> coordinate_wall(Polynomial.from_terms({(0, 0): 4.0, (0, 2): -1.0}, ("x", "y")))
    (1, 2.0)
    """
    terms = {k: v for k, v in p.terms().items() if v != 0.0}
    const = terms.pop(tuple([0] * p.n_vars), 0.0)
    if len(terms) != 1 or const <= 0:
        return None
    ((ex, coef),) = terms.items()
    k = int(np.argmax(ex))
    if coef < 0 and ex[k] == 2 and sum(ex) == 2:
        return k, float(np.sqrt(const / -coef))
    return None


def coordinate_bounds(constraints, box_lo, box_hi) -> dict[int, float]:
    """{k: b}: coordinates that a constraint `c - a x_k^2 >= 0` bounds to |x_k| <= b = sqrt(c / a) within the box.

    >>> coordinate_bounds([Polynomial.from_terms({(0, 0): 4.0, (2, 0): -1.0}, ("x", "y"))], [-3, -3], [3, 3])
    {0: 2.0}
    """
    out: dict[int, float] = {}
    for w in constraints:
        wall = coordinate_wall(w)
        if wall is None:
            continue
        k, bound = wall
        if bound <= max(abs(float(box_lo[k])), abs(float(box_hi[k]))):
            out[k] = min(out.get(k, np.inf), bound)
    return out


def proportional(p: Polynomial, q: Polynomial, rtol: float = 1e-9) -> bool:
    """Whether `q = lambda p` for some `lambda > 0` (the same set `{p >= 0}`), coefficient by coefficient to `rtol`.

    >>> p = Polynomial.from_terms({(0,): 1.0, (1,): -0.5}, ("x",))
    >>> proportional(p, Polynomial.from_terms({(0,): 2.0, (1,): -1.0}, ("x",)))
    True
    """
    if p.n_vars != q.n_vars:
        return False
    tp = {k: v for k, v in p.terms().items() if v != 0.0}
    tq = {k: v for k, v in q.terms().items() if v != 0.0}
    if not tp or set(tp) != set(tq):
        return False
    keys = sorted(tp)
    a, b = np.array([tp[k] for k in keys]), np.array([tq[k] for k in keys])
    lam = float(b @ a / (a @ a))
    return lam > 0 and bool(np.all(np.abs(b - lam * a) <= rtol * np.max(np.abs(b))))
