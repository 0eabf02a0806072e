"""The sparse polynomial type: arithmetic, composition, batched evaluation, Drake conversion, JSON form.

`p(x) = sum_k c_k prod_i x_i^{E_ki}`; `exponents` is (K, n) int, `coefficients` (K,), `variables` the names
(or `()`). The arithmetic is exact coefficient arithmetic in floating point with fixed rules for the order of
the terms and of every sum, so a result is the same number on every run and for every caller:

- `p + q`, `p - q` (polynomials): p's terms, then q's terms of exponents p lacks; each coefficient accumulated
  from 0.0 in that order (`0.0 + c_p + c_q`). Zero coefficients are kept.
- `p * q`: every product `c_i d_j` accumulated per exponent over p's terms (outer) and q's (inner), the result
  in graded order (`monomial_exponents`: degree, then lexicographic). Zeros kept; empty if a factor is.
- scalars: `a * p` and `p / a` scale every coefficient; `p + a` and `p - a` change the constant term (a
  constant term is appended when p has none); `-p` negates every coefficient.
- `p ** k`: `p * p * ... * p` from the left. `compose` substitutes polynomials for the variables,
  `compose_affine` an affine map `A y + b` of new variables.
- `sorted()` (graded order) and `drop_zeros(tol)` change the layout only when asked for.

Evaluation: `p(X)` multiplies the monomial matrix (`monomial_values`) with the coefficients; `p.evaluate(X)`
builds each coordinate's powers once (`evaluate_terms`), the fast path of repeated evaluations. They agree to
rounding. `to_drake` / `from_drake` convert to and from `pydrake.symbolic.Polynomial` in given indeterminates,
`to_expression` evaluates at Drake expressions (a composition Drake expands).
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pydrake.symbolic as sym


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

    The terms are added in their order, zero coefficients skipped (`Polynomial.evaluate`)."""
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


def gram_terms(Q: np.ndarray, monomials: Sequence, product) -> dict:
    """{monomial: coefficient} of `m^T Q m` for a symmetric Q: the upper triangle `Q_ab (2 - delta_ab) m_a m_b`
    row by row (`product(m_a, m_b)` the monomial of a pair: exponent tuples or Drake monomials), zero entries left
    out, equal monomials accumulated from 0.0 in that order."""
    acc: dict = {}
    n = len(monomials)
    for a in range(n):
        for b in range(a, n):
            v = Q[a, b] * (1.0 if a == b else 2.0)
            if v != 0.0:
                m = product(monomials[a], monomials[b])
                acc[m] = acc.get(m, 0.0) + float(v)
    return acc


def _graded(keys) -> list[tuple[int, ...]]:
    return sorted(keys, key=lambda k: (sum(k), k))


def _scalar(x) -> bool:
    return isinstance(x, numbers.Real)


@dataclass(frozen=True)
class Polynomial:
    """`sum_k c_k x^E_k` (module docstring): exponents (K, n), coefficients (K,), optional variable names."""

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
        object.__setattr__(self, "variables", tuple(self.variables))

    # -- construction ----------------------------------------------------------------------------------
    @classmethod
    def from_terms(cls, terms: Mapping[tuple[int, ...], float], variables: Sequence[str] | int) -> Polynomial:
        """From {exponent: coefficient} in its order, zero coefficients left out (the zero constant if none).

        variables: the names, or the number of (unnamed) variables."""
        names = () if isinstance(variables, int) else tuple(variables)
        n = variables if isinstance(variables, int) else len(names)
        items = [(tuple(k), float(v)) for k, v in terms.items() if v != 0.0]
        if not items:
            items = [(tuple([0] * n), 0.0)]
        return cls(np.array([k for k, _ in items]).reshape(-1, n), np.array([v for _, v in items]), names)

    @classmethod
    def constant(cls, value: float, n_vars: int, variables: Sequence[str] = ()) -> Polynomial:
        return cls(np.zeros((1, n_vars), dtype=np.int64), np.array([float(value)]), tuple(variables))

    @classmethod
    def zero(cls, n_vars: int, variables: Sequence[str] = ()) -> Polynomial:
        """The zero polynomial as one zero constant term."""
        return cls.constant(0.0, n_vars, variables)

    @classmethod
    def monomial(cls, exponent, coefficient: float = 1.0, variables: Sequence[str] = ()) -> Polynomial:
        return cls(
            np.asarray(exponent, dtype=np.int64).reshape(1, -1), np.array([float(coefficient)]), tuple(variables)
        )

    @classmethod
    def from_gram(cls, Q: np.ndarray, basis: np.ndarray, variables: Sequence[str] = ()) -> Polynomial:
        """`m^T Q m` for the monomials m with exponents `basis` (B, n) and a symmetric Q (B, B) (`gram_terms`; the
        zero constant when nothing is left)."""
        basis = np.asarray(basis, dtype=np.int64)
        keys = [tuple(e) for e in basis.tolist()]
        acc = gram_terms(Q, keys, lambda a, b: tuple(x + y for x, y in zip(a, b)))
        if not acc:
            return cls.zero(basis.shape[1], variables)
        return cls._from_dict(acc, basis.shape[1], variables)

    @classmethod
    def _from_dict(cls, acc: dict, n: int, variables, order: str = "insertion") -> Polynomial:
        keys = list(acc) if order == "insertion" else _graded(acc)
        return cls(np.array(keys, dtype=np.int64).reshape(-1, n), np.array([acc[k] for k in keys], float), variables)

    def with_variables(self, variables: Sequence[str]) -> Polynomial:
        return Polynomial(self.exponents, self.coefficients, tuple(variables))

    # -- reading -----------------------------------------------------------------------------------------
    @property
    def n_vars(self) -> int:
        return int(self.exponents.shape[1])

    @property
    def degree(self) -> int:
        """The largest total degree of a term with a nonzero coefficient (0 for the zero polynomial)."""
        nz = self.coefficients != 0
        return int(self.exponents[nz].sum(axis=1).max()) if nz.any() else 0

    def __len__(self) -> int:
        return len(self.coefficients)

    def _keys(self) -> list[tuple[int, ...]]:
        return [tuple(e) for e in self.exponents.tolist()]

    def terms(self) -> dict[tuple[int, ...], float]:
        """{exponent: coefficient}, equal exponents merged, in the order of first appearance."""
        out: dict[tuple[int, ...], float] = {}
        for e, c in zip(self._keys(), self.coefficients.tolist()):
            out[e] = out.get(e, 0.0) + c
        return out

    def affine_part(self) -> tuple[float, np.ndarray]:
        """`(p0, g)`: the constant term and the coefficients (n,) of the degree-1 terms, summed in term order."""
        p0, g = 0.0, np.zeros(self.n_vars)
        for e, c in zip(self.exponents, self.coefficients):
            d = int(e.sum())
            if d == 0:
                p0 += c
            elif d == 1:
                g[int(np.argmax(e))] += c
        return float(p0), g

    def quadratic_part(self) -> np.ndarray:
        """The symmetric H (n, n) of the degree-2 part `x^T H x`."""
        n = self.n_vars
        H = np.zeros((n, n))
        for e, v in zip(self.exponents, self.coefficients):
            if e.sum() != 2:
                continue
            idx = np.flatnonzero(e)
            if len(idx) == 1:
                H[idx[0], idx[0]] += v
            else:
                H[idx[0], idx[1]] += 0.5 * v
                H[idx[1], idx[0]] += 0.5 * v
        return H

    def split_degree(self, top: int) -> tuple[Polynomial, Polynomial]:
        """(the terms of degree <= top, the others), each without zero coefficients, in term order (top < 0
        keeps nothing in the first)."""
        deg = self.exponents.sum(axis=1)
        nz = self.coefficients != 0
        keep, rest = (deg <= top) & nz, (deg > top) & nz
        return (
            Polynomial(self.exponents[keep], self.coefficients[keep], self.variables),
            Polynomial(self.exponents[rest], self.coefficients[rest], self.variables),
        )

    def box_bound(self, bound: np.ndarray) -> float:
        """`sum_k |c_k| prod bound^E_k`: a bound of |p(x)| on the box |x_i| <= bound_i (0 for no terms)."""
        if not len(self):
            return 0.0
        return float(np.sum(np.abs(self.coefficients) * np.prod(np.asarray(bound)[None, :] ** self.exponents, axis=1)))

    # -- layout -----------------------------------------------------------------------------------------
    def sorted(self) -> Polynomial:
        """The same terms in graded order (a stable sort: equal exponents keep their order)."""
        order = sorted(range(len(self)), key=lambda k: (int(self.exponents[k].sum()), tuple(self.exponents[k])))
        return Polynomial(self.exponents[order], self.coefficients[order], self.variables)

    def drop_zeros(self, tol: float = 0.0) -> Polynomial:
        """The terms with |c| > tol, in order; the zero constant when none is left."""
        keep = np.abs(self.coefficients) > tol
        if not keep.any():
            return Polynomial.zero(self.n_vars, self.variables)
        return Polynomial(self.exponents[keep], self.coefficients[keep], self.variables)

    # -- arithmetic -------------------------------------------------------------------------------------
    def _partner(self, other: Polynomial) -> tuple[str, ...]:
        if other.n_vars != self.n_vars:
            raise ValueError(f"polynomials in {self.n_vars} and {other.n_vars} variables cannot be combined")
        if self.variables and other.variables and self.variables != other.variables:
            raise ValueError(f"polynomials in variables {self.variables} and {other.variables} cannot be combined")
        return self.variables or other.variables

    def _accumulate(self, other: Polynomial, sign: float) -> Polynomial:
        variables = self._partner(other)
        acc: dict[tuple[int, ...], float] = {}
        for e, c in zip(self._keys(), self.coefficients.tolist()):
            acc[e] = acc.get(e, 0.0) + c
        if sign > 0:
            for e, c in zip(other._keys(), other.coefficients.tolist()):
                acc[e] = acc.get(e, 0.0) + c
        else:
            for e, c in zip(other._keys(), other.coefficients.tolist()):
                acc[e] = acc.get(e, 0.0) - c
        return Polynomial._from_dict(acc, self.n_vars, variables)

    def _shift(self, value: float) -> Polynomial:
        const = np.flatnonzero(self.exponents.sum(axis=1) == 0)
        if not len(const):
            zero = np.zeros((1, self.n_vars), dtype=np.int64)
            return Polynomial(np.vstack([self.exponents, zero]), np.append(self.coefficients, value), self.variables)
        c = self.coefficients.copy()
        c[const[0]] += value
        return Polynomial(self.exponents, c, self.variables)

    def __add__(self, other):
        if isinstance(other, Polynomial):
            return self._accumulate(other, 1.0)
        if _scalar(other):
            return self._shift(float(other))
        return NotImplemented

    def __radd__(self, other):
        return self.__add__(other)

    def __sub__(self, other):
        if isinstance(other, Polynomial):
            return self._accumulate(other, -1.0)
        if _scalar(other):
            return self._shift(-float(other))
        return NotImplemented

    def __rsub__(self, other):
        if _scalar(other):
            return (-self)._shift(float(other))
        return NotImplemented

    def __neg__(self) -> Polynomial:
        return Polynomial(self.exponents, -self.coefficients, self.variables)

    def __mul__(self, other):
        if isinstance(other, Polynomial):
            variables = self._partner(other)
            acc: dict[tuple[int, ...], float] = {}
            right = list(zip(other._keys(), other.coefficients.tolist()))
            for e1, v1 in zip(self._keys(), self.coefficients.tolist()):
                for e2, v2 in right:
                    key = tuple(a + b for a, b in zip(e1, e2))
                    acc[key] = acc.get(key, 0.0) + v1 * v2
            if not acc:
                return Polynomial(np.zeros((0, self.n_vars), dtype=np.int64), np.zeros(0), variables)
            return Polynomial._from_dict(acc, self.n_vars, variables, order="graded")
        if _scalar(other):
            return Polynomial(self.exponents, self.coefficients * float(other), self.variables)
        return NotImplemented

    def __rmul__(self, other):
        return self.__mul__(other)

    def __truediv__(self, other):
        if _scalar(other):
            return Polynomial(self.exponents, self.coefficients / float(other), self.variables)
        return NotImplemented

    def __pow__(self, k: int) -> Polynomial:
        if int(k) != k or k < 0:
            raise ValueError(f"a polynomial power needs an integer exponent >= 0, got {k}")
        out = Polynomial.constant(1.0, self.n_vars, self.variables)
        for _ in range(int(k)):
            out = out * self
        return out

    def scaled(self, scale: np.ndarray) -> Polynomial:
        """`p(scale * x)` (scale (n,)): coefficients `c_k prod scale^E_k`."""
        return Polynomial(
            self.exponents, self.coefficients * np.prod(scale[None, :] ** self.exponents, axis=1), self.variables
        )

    def unscaled(self, scale: np.ndarray) -> Polynomial:
        """`p(s / scale)` (scale (n,)): coefficients `c_k / prod scale^E_k` (the inverse of `scaled`)."""
        return Polynomial(
            self.exponents, self.coefficients / np.prod(scale[None, :] ** self.exponents, axis=1), self.variables
        )

    def compose(self, values: Sequence[Polynomial | None]) -> Polynomial:
        """`p(y_0, ..., y_{n-1})` for polynomials y_i (all in the same variables; None for a variable p does not
        use). The powers `y_i^k` are built once each by repeated multiplication, every term is its coefficient times
        the powers in variable order, and the terms are accumulated in p's order (zero coefficients skipped)."""
        if len(values) != self.n_vars:
            raise ValueError(f"compose: {len(values)} values for a polynomial in {self.n_vars} variables")
        used = [i for i in range(self.n_vars) if np.any(self.exponents[:, i] > 0)]
        if any(values[i] is None for i in used):
            raise ValueError(f"compose: no value for variable(s) {[i for i in used if values[i] is None]} of p")
        given = [v for v in values if v is not None]
        if not given:
            raise ValueError("compose: needs at least one polynomial value")
        m = given[0].n_vars
        out_vars = given[0].variables
        powers: dict[tuple[int, int], Any] = {}

        def power(i: int, k: int) -> Polynomial:
            if (i, k) not in powers:
                powers[(i, k)] = values[i] if k == 1 else power(i, k - 1) * values[i]
            return powers[(i, k)]

        acc: dict[tuple[int, ...], float] = {}
        for e, v in zip(self.exponents.tolist(), self.coefficients.tolist()):
            if v == 0.0:
                continue
            term = Polynomial.constant(v, m, out_vars)
            for i, k in enumerate(e):
                if k:
                    term = term * power(i, k)
            for ee, vv in zip(term._keys(), term.coefficients.tolist()):
                acc[ee] = acc.get(ee, 0.0) + vv
        if not acc:
            return Polynomial.zero(m, out_vars)
        return Polynomial._from_dict(acc, m, out_vars)

    def compose_affine(self, A: np.ndarray, b: np.ndarray | None = None, variables: Sequence[str] = ()) -> Polynomial:
        """`p(A y + b)` as a polynomial in new variables y (m,): A (n, m), b (n,) (default 0) (`compose` with
        `y_i = b_i + sum_j A_ij y_j`, zero entries of A left out)."""
        A = np.atleast_2d(np.asarray(A, float))
        if A.shape[0] != self.n_vars:
            raise ValueError(f"compose_affine: A has {A.shape[0]} rows for a polynomial in {self.n_vars} variables")
        b = np.zeros(A.shape[0]) if b is None else np.asarray(b, float).reshape(-1)
        m = A.shape[1]
        eye = np.eye(m, dtype=np.int64)
        rows = []
        for i in range(self.n_vars):
            nz = np.flatnonzero(A[i])
            E = np.vstack([np.zeros((1, m), dtype=np.int64), eye[nz]])
            rows.append(Polynomial(E, np.concatenate([[b[i]], A[i, nz]]), tuple(variables)))
        return self.compose(rows)

    # -- evaluation ---------------------------------------------------------------------------------------
    def __call__(self, x: np.ndarray) -> np.ndarray | float:
        """Evaluate at x of shape (n,) (returns float) or (N, n) (returns (N,))."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        X = x.reshape(1, -1) if single else x
        if X.shape[1] != self.n_vars:
            raise ValueError(f"polynomial in {self.n_vars} variables evaluated at points of dimension {X.shape[1]}")
        vals = monomial_values(X, self.exponents) @ self.coefficients
        return float(vals[0]) if single else vals

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """Values (N,) at points X (N, n) from the powers of each coordinate (`evaluate_terms`)."""
        return evaluate_terms(self.exponents, self.coefficients, X)

    # -- Drake ---------------------------------------------------------------------------------------------
    def to_drake(self, indeterminates: Sequence) -> sym.Polynomial:
        """The numeric `pydrake.symbolic.Polynomial` in the indeterminates (Drake variables, one per variable of
        p): zero coefficients left out, equal exponents merged (the zero polynomial when nothing is left)."""
        if len(indeterminates) != self.n_vars:
            raise ValueError(f"to_drake: {len(indeterminates)} indeterminates for {self.n_vars} variables")
        terms: dict = {}
        for e, v in zip(self.exponents.tolist(), self.coefficients.tolist()):
            if v == 0.0:
                continue
            m = sym.Monomial({var: k for var, k in zip(indeterminates, e) if k > 0})
            terms[m] = terms.get(m, 0.0) + v
        if not terms:
            terms[sym.Monomial()] = 0.0
        return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})

    @classmethod
    def from_drake(cls, p: sym.Polynomial, indeterminates: Sequence, variables: Sequence[str] = ()) -> Polynomial:
        """A numeric Drake polynomial in the given indeterminates' order (its terms in Drake's order)."""
        E, c = [], []
        for m, coef in p.monomial_to_coefficient_map().items():
            E.append([m.degree(v) for v in indeterminates])
            c.append(coef.Evaluate())
        n = len(indeterminates)
        return cls(np.array(E, dtype=np.int64).reshape(-1, n), np.array(c, float), tuple(variables))

    def to_expression(self, values: Sequence) -> sym.Expression:
        """`p(values)` as a Drake expression for Drake variables or expressions (one per variable): the terms
        `c_k prod values_i^E_ki` summed in order, zero coefficients skipped. Expanded by `sym.Polynomial(expr,
        indeterminates)`, this is p composed with the values, in Drake's arithmetic."""
        if len(values) != self.n_vars:
            raise ValueError(f"to_expression: {len(values)} values for {self.n_vars} variables")
        out = sym.Expression(0.0)
        for ex, c in zip(self.exponents, self.coefficients):
            if c == 0.0:
                continue
            term = sym.Expression(float(c))
            for xi, k in zip(values, ex):
                if k:
                    term = term * xi ** int(k)
            out = out + term
        return out

    # -- file form -------------------------------------------------------------------------------------------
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
