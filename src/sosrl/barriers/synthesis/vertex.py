"""The vertex form of the synthesis problem: increments split into an exact quadratic part and an envelope.

With the action form and a quadratic h (`uncertainty="vertices"`, problem.py), each closed-loop increment
`z_d = N_d + Gd_d kappa` is split into its part of degree <= 2, `zq_d`, kept exactly, and the rest, bounded on C
by a quadratic envelope `rho_d(x) >= |rest(x)|` (`envelope`). Then `t_d` lies in the state-dependent box
`[zq_d + lo_d - rho_d, zq_d + hi_d + rho_d]`, the successor at each of its vertices is quadratic in x
(`vertex_successor`), and a barrier concave along the uncertainty directions meets its condition on the whole box
once it does at the vertices (`concavity`).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from sosrl.polynomial import Polynomial


def _square(j: int, n: int) -> tuple[int, ...]:
    return tuple(2 * int(i == j) for i in range(n))


def envelope(e: np.ndarray, bound: np.ndarray) -> Polynomial:
    """A quadratic form q >= |x^e| on the box |x_i| <= bound_i (a polynomial of one or two terms).

    Degree 0 or 1: the box bound (a constant). Degree 2: `|x_p x_q| <= (x_p^2 + x_q^2) / 2` (or x_p^2 itself).
    Higher: keep a square `x_j^2` of a coordinate with e_j >= 2 (the one with the largest bound) and bound the
    other factors by the box; with every e_i <= 1, bound all but two factors p, q and use the degree-2 rule for them.
    """
    e = np.asarray(e, int)
    n = len(e)
    if e.sum() <= 1:  # a constant or one coordinate: its box bound
        return Polynomial.from_terms({tuple([0] * n): float(np.prod(bound**e))}, n)
    if e.sum() == 2:
        idx = np.flatnonzero(e)
        if len(idx) == 1:
            return Polynomial.from_terms({_square(int(idx[0]), n): 1.0}, n)
        return Polynomial.from_terms({_square(int(idx[0]), n): 0.5, _square(int(idx[1]), n): 0.5}, n)
    twice = [j for j in range(n) if e[j] >= 2]
    if twice:
        j = max(twice, key=lambda i: bound[i])
        rest = e.copy()
        rest[j] -= 2
        return Polynomial.from_terms({_square(j, n): float(np.prod(bound**rest))}, n)
    p, q = sorted(np.flatnonzero(e), key=lambda i: -bound[i])[:2]
    rest = e.copy()
    rest[p] -= 1
    rest[q] -= 1
    k = float(np.prod(bound**rest))
    return Polynomial.from_terms({_square(int(p), n): 0.5 * k, _square(int(q), n): 0.5 * k}, n)


class VertexForm:
    """The vertex form's part of `Problem` (it supplies `p`, `n`, `k`, `scale`, `bound_x`, `lo`, `hi`, `D`,
    `N_terms`, `G_terms`, `_moved_by`)."""

    # supplied by Problem
    p: Any
    n: int
    k: int
    scale: Any
    bound_x: Any
    lo: Any
    hi: Any
    D: Any
    N_terms: Any
    G_terms: Any
    _moved_by: Any

    def increments(self, law: Polynomial, d: int) -> tuple[Polynomial, Polynomial]:
        """`(zq, rho)` of direction d: the closed-loop increment's part of degree <= 2 kept exactly, and a quadratic
        envelope `rho(x) >= |rest(x)|` of the rest on C.

        The rest of `N_d` (monomials of degree >= 3): `envelope`, box bounds times a square. The rest of the
        actuation, `Gd_rest kappa`: for a linear law, each monomial `c x^e` of `Gd_rest` as `c x_j x^(e - e_j) kappa`
        with `|x_j kappa| <= (a_max x_j^2 / b_j + b_j kappa^2 / a_max) / 2` (AM-GM; tight where |x_j| = b_j and
        |kappa| = a_max), quadratic since kappa is linear; for a law of higher degree, `a_max |Gd_rest|`
        (`|kappa| <= a_max` is certified on C)."""
        p, b = self.p, self.bound_x
        law_degree = law.degree
        n_keep, n_rest = self.N_terms[d].split_degree(2)
        g_keep, g_rest = self.G_terms[d].split_degree(2 - law_degree)
        zq = (n_keep + g_keep * law).drop_zeros().sorted()
        env = Polynomial(np.zeros((0, self.n), dtype=np.int64), np.zeros(0))
        for e, v in zip(n_rest.exponents, n_rest.coefficients):
            env = env + envelope(e, b) * abs(float(v))
        kappa_sq = law * law
        for e, v in zip(g_rest.exponents, g_rest.coefficients):
            if law_degree <= 1 and e.sum() >= 1:
                j = max(np.flatnonzero(e), key=lambda i: b[i])
                rest = e.copy()
                rest[j] -= 1
                k = abs(float(v)) * float(np.prod(b**rest))
                env = env + Polynomial.monomial(_square(int(j), self.n), 0.5 * p.a_max / b[j]) * k
                env = env + kappa_sq * (0.5 * k * b[j] / p.a_max)
            else:
                env = env + envelope(e, b) * (p.a_max * abs(float(v)))
        return zq, env.drop_zeros().sorted()

    def vertex_successor(self, law: Polynomial, sides: dict[int, int]) -> list[Polynomial | None]:
        """The successor's scaled coordinates `(A s + b + E t)_i / scale_i` as numeric polynomials in x at a vertex
        of the increments' box: `t_d = zq_d + hi_d + rho_d` (side +1) or `zq_d + lo_d - rho_d` (side -1), see
        `increments`; coordinates moved by a direction not in `sides` are returned as None."""
        p, S, n = self.p, self.scale, self.n
        inc: dict[int, tuple[Polynomial, Polynomial]] = {}
        out: list[Polynomial | None] = []
        for i in range(n):
            dirs = self._moved_by[i]
            if not dirs <= set(sides):
                out.append(None)
                continue
            nz = np.flatnonzero(p.A[i] != 0.0)
            y = Polynomial(
                np.vstack([np.eye(n, dtype=np.int64)[nz], np.zeros((1, n), dtype=np.int64)]),
                np.append(p.A[i, nz] * S[nz] / S[i], p.b[i] / S[i]),
            )
            for d in sorted(dirs):
                if d not in inc:
                    inc[d] = self.increments(law, d)
                zq, rho = inc[d]
                f = p.E[i, d] / S[i]
                side = sides[d]
                y = y + zq * f + rho * (f * side) + f * float(self.hi[d] if side > 0 else self.lo[d])
            out.append(y.drop_zeros().sorted())
        return out

    def compose_vertex(self, h: Polynomial, y: list) -> Polynomial:
        """`h(y(x))` for a numeric h and numeric successor coordinates y (`Polynomial.compose`; exact arithmetic)."""
        return h.compose(y).drop_zeros().sorted()

    def barrier_directions(self, h: Polynomial) -> list[int]:
        """The uncertainty directions that move a barrier polynomial's variables."""
        used = np.flatnonzero(np.any(h.exponents[h.coefficients != 0] > 0, axis=0))
        return sorted(set().union(*[self._moved_by[i] for i in used])) if len(used) else []

    def vertices(self, dirs: list[int]) -> list[dict[int, int]]:
        """The vertices of the increments' box along the given directions, as sides (-1 lower, +1 upper)."""
        return [dict(zip(dirs, v)) for v in itertools.product(*[(-1, 1) for _ in dirs])]

    def concavity(self, h: Polynomial) -> float:
        """Largest eigenvalue of `D^T H D` for a quadratic h = ... + x^T H x (<= 0: concave along the directions)."""
        return float(np.linalg.eigvalsh(self.D.T @ h.quadratic_part() @ self.D)[-1])

    def successor_degree(self, law: Polynomial) -> int:
        """Degree of the closed-loop successor map in x at the vertices (vertex form: 1 or 2)."""
        degs = [1]
        for d in range(self.k):
            for q in self.increments(law, d):
                if np.any(q.coefficients != 0):
                    degs.append(q.degree)
        return max(degs)
