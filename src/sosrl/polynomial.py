"""Sparse multivariate polynomials with numpy evaluation and a JSON form (the barrier file format).

`p(x) = sum_k c_k prod_i x_i^{E_ki}`; `exponents` is (K, n) int, `coefficients` (K,).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np


def monomial_exponents(n_vars: int, degree: int) -> np.ndarray:
    """All exponent tuples of total degree <= degree in graded order (degree, then lexicographic), (K, n_vars).

    >>> monomial_exponents(2, 2).tolist()
    [[0, 0], [0, 1], [1, 0], [0, 2], [1, 1], [2, 0]]
    """
    exps = [e for d in range(degree + 1) for e in itertools.product(range(d + 1), repeat=n_vars) if sum(e) == d]
    return np.array(exps, dtype=np.int64).reshape(-1, n_vars)


def monomial_values(X: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """The monomials `x^e` for each row e of exponents (K, n) at points X (N, n) -> (N, K)."""
    X = np.atleast_2d(np.asarray(X, float))
    return np.prod(X[:, None, :] ** np.asarray(exponents)[None, :, :], axis=2)


def evaluate_terms(exponents: np.ndarray, coefficients: np.ndarray, X: np.ndarray) -> np.ndarray:
    """`sum_k c_k x^E_k` at points X (N, n), from the powers of each coordinate (no per-monomial pow).

    The fast path of repeated evaluations (barrier synthesis); `Polynomial.__call__` is the general one.
    """
    E, c = exponents, coefficients
    X = np.asarray(X, float)
    if len(E) == 0:
        return np.zeros(len(X))
    d = int(E.max())
    powers = []
    for i in range(X.shape[1]):
        P = np.ones((d + 1, len(X)))
        for k in range(1, d + 1):
            P[k] = P[k - 1] * X[:, i]
        powers.append(P)
    out = np.zeros(len(X))
    for e, v in zip(E, c):
        if v == 0.0:
            continue
        term = np.full(len(X), float(v))
        for i, k in enumerate(e):
            if k:
                term = term * powers[i][k]
        out += term
    return out


@dataclass(frozen=True)
class Polynomial:
    exponents: np.ndarray
    coefficients: np.ndarray
    variables: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        e = np.asarray(self.exponents, dtype=np.int64)
        c = np.asarray(self.coefficients, dtype=float)
        if e.ndim != 2 or c.ndim != 1 or e.shape[0] != c.shape[0]:
            raise ValueError(f"exponents must be (K, n) and coefficients (K,), got {e.shape} and {c.shape}")
        if (e < 0).any():
            raise ValueError("exponents must be non-negative")
        if not np.all(np.isfinite(c)):
            raise ValueError("polynomial coefficients must be finite")
        if self.variables and len(self.variables) != e.shape[1]:
            raise ValueError(f"{len(self.variables)} variable names for {e.shape[1]} variables")
        object.__setattr__(self, "exponents", e)
        object.__setattr__(self, "coefficients", c)

    @classmethod
    def from_terms(cls, terms: Mapping[tuple[int, ...], float], variables: Sequence[str]) -> Polynomial:
        n = len(variables)
        items = [(tuple(k), float(v)) for k, v in terms.items() if v != 0.0]
        if not items:
            items = [(tuple([0] * n), 0.0)]
        return cls(np.array([k for k, _ in items]).reshape(-1, n), np.array([v for _, v in items]), tuple(variables))

    @property
    def n_vars(self) -> int:
        return int(self.exponents.shape[1])

    @property
    def degree(self) -> int:
        nz = self.coefficients != 0
        return int(self.exponents[nz].sum(axis=1).max()) if nz.any() else 0

    def terms(self) -> dict[tuple[int, ...], float]:
        out: dict[tuple[int, ...], float] = {}
        for e, c in zip(self.exponents, self.coefficients):
            out[tuple(int(v) for v in e)] = out.get(tuple(int(v) for v in e), 0.0) + float(c)
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray | float:
        """Evaluate at x of shape (n,) (returns float) or (N, n) (returns (N,))."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        X = x.reshape(1, -1) if single else x
        if X.shape[1] != self.n_vars:
            raise ValueError(f"polynomial in {self.n_vars} variables evaluated at points of dimension {X.shape[1]}")
        vals = monomial_values(X, self.exponents) @ self.coefficients
        return float(vals[0]) if single else vals

    def to_json(self) -> dict:
        return {
            "variables": list(self.variables),
            "terms": [[list(map(int, e)), float(c)] for e, c in zip(self.exponents, self.coefficients)],
        }

    @classmethod
    def from_json(cls, data: Mapping) -> Polynomial:
        try:
            variables = tuple(data["variables"])
            terms = data["terms"]
            exps = np.array([t[0] for t in terms], dtype=np.int64).reshape(-1, len(variables))
            coefs = np.array([t[1] for t in terms], dtype=float)
        except (KeyError, TypeError, IndexError, ValueError) as err:
            raise ValueError(f"malformed polynomial: {err}") from err
        return cls(exps, coefs, variables)

    def __repr__(self) -> str:
        names = self.variables or tuple(f"x{i}" for i in range(self.n_vars))
        parts = []
        for e, c in zip(self.exponents, self.coefficients):
            mono = "*".join(f"{v}^{k}" if k > 1 else v for v, k in zip(names, e) if k > 0)
            parts.append(f"{c:+.6g}" + (f"*{mono}" if mono else ""))
        return "Polynomial(" + " ".join(parts) + ")"


def quadratic_form(P: np.ndarray, variables: Iterable[str], constant: float = 1.0) -> Polynomial:
    """`constant - x^T P x` for symmetric P (n, n)."""
    P = np.asarray(P, float)
    n = P.shape[0]
    terms: dict[tuple[int, ...], float] = {tuple([0] * n): constant}
    for i in range(n):
        for j in range(n):
            k = [0] * n
            k[i] += 1
            k[j] += 1
            terms[tuple(k)] = terms.get(tuple(k), 0.0) - P[i, j]
    return Polynomial.from_terms(terms, tuple(variables))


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
        for e, c in zip(p.exponents, p.coefficients):
            if e.sum() == 0:
                h0[i] += c
            else:
                G[i, int(np.argmax(e))] += c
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
