"""The synthesis problem in scaled coordinates: indeterminates, the lifted successor, the SOS conditions.

The program works in `x = s / scale` and one lifting variable per uncertainty direction, `tau_d = t_d /
t_scale_d`, with the successor `s+ = A s + b + E t` (linear in `(s, t)`) and `t` on the box

    T(s) = {t : rho_d(s, t) = (t_d - z_d(s) - lo_d)(z_d(s) + hi_d - t_d) >= 0 for every d},

`z_d(s)` the backup law's closed-loop increment along direction d. Two forms of the law:

- *increment* (one direction, the pendulum's): `z(s)` is the synthesized polynomial and the action is
  `kappa = (z - n) / g`; the input bound is `|z - n| <= a_max g` (g > 0 on the box).
- *action* (any number of directions, one input): `kappa(s)` is the synthesized polynomial, `z_d = N_d +
  Gd_d kappa`; the terms of `N_d` above `lift_degree` and of `Gd_d` above `lift_degree - deg(kappa)` are
  bounded on C (`sum |c| prod bound^alpha` on the box, times `a_max` for the actuation's: `|kappa| <= a_max`
  is certified on C) and widen `[lo_d, hi_d]`, so every `rho_d` stays quadratic in `t_d`; the input bound is
  `|kappa| <= a_max`.

With the action form and a quadratic h, the uncertainty can instead be handled at the *vertices* of a box
(`uncertainty="vertices"`, the default there): each increment is split into its part of degree <= 2, `zq_d`,
kept exactly, and the rest, bounded on C by a quadratic envelope `rho_d(s) >= 0` (`envelope`), so that
`t_d` lies in the state-dependent box `[zq_d + lo_d - rho_d, zq_d + hi_d + rho_d]` and the successor at each
vertex is quadratic in s. Every quadratic barrier `h_j` whose restriction to the directions is concave
(`D^T H_j D <= 0`, `D = diag(1 / scale) E`; the walls are, the h-step enforces it for the free h) satisfies its
condition for every t in that box once it does at the box's vertices (a concave function's minimum on a box is
at a vertex). Each decrease condition is then one SOS condition in s of degree 4 per vertex of the directions
that move the barrier's variables.

`conditions` lists every SOS condition of the certificate (the paper's eqs. 15-16; docs/method.md) with its multipliers'
monomial bases; `Barriers` holds the current polynomials (walls, then the free h) and the law of each region.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym

from sosrl.barriers.synthesis.config import SynthesisConfig
from sosrl.barriers.synthesis.plant import Plant, scaled_terms
from sosrl.grids import box_grid
from sosrl.polynomial import coordinate_bounds, evaluate_terms, monomial_exponents
from sosrl.sos.program import numeric_polynomial, polynomial_terms

#: action form: terms of N_d, Gd_d whose bound on the box is below this are dropped (and widen the bound)
PRUNE_TOL = 1e-10
#: nodes per axis of the grid on which the lifting variables' ranges are measured (two states: 201)
RANGE_NODES = {2: 201}
RANGE_NODES_DEFAULT = 9


def _box_points(lo: np.ndarray, hi: np.ndarray, nodes: int) -> np.ndarray:
    return box_grid(lo, hi, nodes)


def _product(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    terms: dict[tuple[int, ...], float] = {}
    for e1, v1 in zip(*a):
        for e2, v2 in zip(*b):
            key = tuple(int(v) for v in np.add(e1, e2))
            terms[key] = terms.get(key, 0.0) + float(v1) * float(v2)
    keys = sorted(terms, key=lambda k: (sum(k), k))
    return np.array(keys, dtype=np.int64).reshape(-1, len(a[0][0])), np.array([terms[k] for k in keys])


def _terms_arrays(terms: dict[tuple[int, ...], float], n: int) -> tuple[np.ndarray, np.ndarray]:
    keys = sorted((k for k, v in terms.items() if v != 0.0), key=lambda k: (sum(k), k)) or [tuple([0] * n)]
    return np.array(keys, dtype=np.int64).reshape(-1, n), np.array([terms.get(k, 0.0) for k in keys])


def _add_terms(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    terms: dict[tuple[int, ...], float] = {}
    for E_, c_ in (a, b):
        for e, v in zip(E_, c_):
            key = tuple(int(u) for u in e)
            terms[key] = terms.get(key, 0.0) + float(v)
    return _terms_arrays(terms, a[0].shape[1])


def quadratic_matrix(terms: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """The symmetric H of the quadratic part x^T H x of a polynomial (E, c)."""
    H = np.zeros((n, n))
    for e, v in zip(*terms):
        if e.sum() != 2:
            continue
        idx = np.flatnonzero(e)
        if len(idx) == 1:
            H[idx[0], idx[0]] += v
        else:
            H[idx[0], idx[1]] += 0.5 * v
            H[idx[1], idx[0]] += 0.5 * v
    return H


def envelope(e: np.ndarray, bound: np.ndarray) -> dict[tuple[int, ...], float]:
    """A quadratic form q >= |x^e| on the box |x_i| <= bound_i, as {exponent: coefficient}.

    Degree 0 or 1: the box bound (a constant). Degree 2: `|x_p x_q| <= (x_p^2 + x_q^2) / 2` (or x_p^2 itself). Higher: keep a square `x_j^2` of a coordinate
    with e_j >= 2 (the one with the largest bound) and bound the other factors by the box; with every e_i <= 1,
    bound all but two factors p, q and use the degree-2 rule for them.
    """
    e = np.asarray(e, int)
    n = len(e)

    def sq(j: int) -> tuple[int, ...]:
        return tuple(2 * int(i == j) for i in range(n))

    if e.sum() <= 1:  # a constant or one coordinate: its box bound
        return {tuple([0] * n): float(np.prod(bound**e))}
    if e.sum() == 2:
        idx = np.flatnonzero(e)
        if len(idx) == 1:
            return {sq(int(idx[0])): 1.0}
        return {sq(int(idx[0])): 0.5, sq(int(idx[1])): 0.5}
    twice = [j for j in range(n) if e[j] >= 2]
    if twice:
        j = max(twice, key=lambda i: bound[i])
        rest = e.copy()
        rest[j] -= 2
        return {sq(j): float(np.prod(bound**rest))}
    p, q = sorted(np.flatnonzero(e), key=lambda i: -bound[i])[:2]
    rest = e.copy()
    rest[p] -= 1
    rest[q] -= 1
    k = float(np.prod(bound**rest))
    return {sq(int(p)): 0.5 * k, sq(int(q)): 0.5 * k}


def _split(terms: tuple[np.ndarray, np.ndarray], top: int):
    """(terms of degree <= top, the others); top < 0 keeps nothing."""
    E, c = terms
    deg = E.sum(axis=1)
    keep = (deg <= top) & (c != 0)
    rest = (deg > top) & (c != 0)
    return (E[keep], c[keep]), (E[rest], c[rest])


class Problem:
    """The synthesis problem in scaled coordinates x = s / scale, tau = t / t_scale (built once per model)."""

    def __init__(self, plant: Plant, cfg: SynthesisConfig, area_points: np.ndarray | None):
        self.sym = sym
        self.p, self.cfg = plant, cfg
        n, k = plant.n_states, plant.k
        self.n, self.k = n, k
        self.law = cfg.law(k)
        self.form = cfg.uncertainty_form(k)
        self.scale = cfg.scale_for(
            n, coordinate_bounds(plant.constraints, plant.box_lo, plant.box_hi), plant.box_lo, plant.box_hi
        )
        self.x = [sym.Variable(f"x{i}") for i in range(n)]
        if self.form == "lift":
            self.taus = [sym.Variable("tau")] if k == 1 else [sym.Variable(f"tau{d}") for d in range(k)]
            self.tau = self.taus[0]
        else:
            self.taus = []
        self.vars = self.x + self.taus
        self.xv = sym.Variables(self.x)
        self.xtv = sym.Variables(self.vars)
        S = _box_points(plant.box_lo, plant.box_hi, RANGE_NODES.get(n, RANGE_NODES_DEFAULT))
        if self.law == "increment":
            gv = plant.g(S)
            if np.any(gv <= 0):
                raise ValueError("the model's input gain g(s) must be positive on its box")
            t_max = float(np.max(np.abs(plant.n(S))) + plant.a_max * np.max(gv) + max(abs(plant.w_lo), abs(plant.w_hi)))
            t_base = np.array([t_max])
        else:
            t_base = np.array(
                [
                    float(
                        np.max(np.abs(plant.N[d](S)))
                        + plant.a_max * np.max(np.abs(plant.Gd[d](S)))
                        + max(abs(plant.lo[d]), abs(plant.hi[d]))
                    )
                    for d in range(k)
                ]
            )
        self.t_base = t_base
        self.t_scale = np.maximum(t_base / 2.0, 1e-3)
        self.t_max = 1.25 * t_base
        #: target states of the h-step (scaled); None until the driver sets them
        self.area_points = None if area_points is None else np.asarray(area_points, float) / self.scale
        self.walls = tuple(plant.constraints) if cfg.walls else ()
        self.fixed = [scaled_terms(c, self.scale) for c in self.walls]
        self.E = monomial_exponents(n, cfg.degree)  # monomials of the free h
        self.mono = [self.poly(e[None], np.ones(1)) for e in self.E]
        if self.form == "lift":
            self._y = self._successor_coordinates()
            self.succ = [self._successor(e) for e in self.E]  # x^e composed with the successor
        #: the uncertainty directions in x (n, k), and the directions that move each state coordinate
        self.D = plant.E / self.scale[:, None]
        self._moved_by = [set(np.flatnonzero(plant.E[i] != 0).tolist()) for i in range(n)]
        #: vertex form: the directions that move each barrier (walls, then the free h: all of them)
        self.barrier_dirs = [self.barrier_directions(t) for t in self.fixed] + [list(range(k))]
        self.N_terms = [scaled_terms(q, self.scale) for q in plant.N]
        self.G_terms = [scaled_terms(q, self.scale) for q in plant.Gd]
        #: the bound the certificate uses (k,): the plant's, widened in the action form by the negligible terms
        #: dropped from N_d and Gd_d (each at most PRUNE_TOL on the box; their box bound, times a_max for Gd)
        self.lo, self.hi = plant.lo.copy(), plant.hi.copy()
        if self.law == "increment":
            self.n_poly = self.poly(*self.N_terms[0])
            self.g_poly = self.poly(*self.G_terms[0])
        self.box = []
        for i in range(n):
            lo, hi = plant.box_lo[i] / self.scale[i], plant.box_hi[i] / self.scale[i]
            xi = sym.Polynomial(self.x[i], self.xv)
            self.box.append((xi - lo) * (hi - xi))
        self.contain = [] if cfg.walls else [self.poly(*scaled_terms(c, self.scale)) for c in plant.constraints]
        b = np.maximum(np.abs(plant.box_lo), np.abs(plant.box_hi)) / self.scale
        #: coordinates bounded by a wall |x_k| <= bound_k (no box condition needed for them)
        self.wall_bounds = coordinate_bounds(self.walls, plant.box_lo, plant.box_hi)
        for i, bk in self.wall_bounds.items():
            b[i] = min(b[i], bk / self.scale[i] + 1e-9)
        self.bound_x = b
        self.bound_xt = np.append(b, self.t_max / self.t_scale) if self.form == "lift" else b
        if self.law == "action":
            for d in range(k):
                self.N_terms[d], dn = self._prune(self.N_terms[d])
                self.G_terms[d], dg = self._prune(self.G_terms[d])
                self.lo[d] -= dn + plant.a_max * dg
                self.hi[d] += dn + plant.a_max * dg
        self.region_terms: list[tuple[np.ndarray, np.ndarray]] = []  # R_r = {r(x) >= 0}, empty: one region

    def set_regions(self, kappa: tuple[np.ndarray, np.ndarray]) -> None:
        """Three regions of the switched backup law from an affine action kappa(x) (in x):
        {l >= lo}, {hi^2 - l^2 >= 0}, {-l >= lo} with l = kappa / a_max; they overlap and cover the space."""
        lo, hi = self.cfg.region_split
        E, c = kappa
        c = np.asarray(c, float) / self.p.a_max
        terms = {}
        for e1, v1 in zip(E, c):
            for e2, v2 in zip(E, c):
                key = tuple(np.add(e1, e2))
                terms[key] = terms.get(key, 0.0) - v1 * v2
        zero = tuple([0] * self.n)
        terms[zero] = terms.get(zero, 0.0) + hi * hi
        keys = sorted(terms, key=lambda key: (sum(key), key))
        mid = (np.array(keys, dtype=np.int64), np.array([terms[key] for key in keys]))
        const = E.sum(axis=1) == 0
        up, down = c.copy(), -c.copy()
        up[const] -= lo
        down[const] -= lo
        self.region_terms = [(E.copy(), up), mid, (E.copy(), down)]

    def rate(self, j: int) -> float:
        """Decay rate of barrier j (walls first, then the free h)."""
        wg = self.cfg.wall_gamma
        return self.cfg.gamma if (wg is None or j >= len(self.fixed)) else wg

    @property
    def n_regions(self) -> int:
        return max(1, len(self.region_terms))

    # numeric polynomials -------------------------------------------------------------------------------
    def poly(self, E: np.ndarray, c: np.ndarray):
        return numeric_polynomial(E, c, self.vars)

    def terms(self, p, n_vars: int) -> tuple[np.ndarray, np.ndarray]:
        return polynomial_terms(p, self.vars[:n_vars])

    def _successor_coordinates(self) -> list:
        """The successor's scaled coordinates `(A s + b + E t)_i / scale_i` as expressions in (x, tau)."""
        S, st = self.scale, self.t_scale
        A, b, E = self.p.A, self.p.b, self.p.E
        x = self.x
        y = []
        for i in range(self.n):
            expr = A[i, 0] * S[0] * x[0]
            for j in range(1, self.n):
                expr = expr + A[i, j] * S[j] * x[j]
            expr = expr + b[i]
            for d in range(self.k):
                expr = expr + E[i, d] * st[d] * self.taus[d]
            y.append(expr / S[i])
        return y

    def _monomial(self, e, coef: float | None = None) -> sym.Expression:
        """`coef * y_0^e_0 * y_1^e_1 * ...`, multiplied left to right (the successor's coordinates y)."""
        y = self._y
        out = y[0] ** int(e[0]) if coef is None else coef * y[0] ** int(e[0])
        for i in range(1, self.n):
            out = out * y[i] ** int(e[i])
        return out

    def _successor(self, e: np.ndarray):
        return sym.Polynomial(self._monomial(e), self.xtv)

    def compose(self, E: np.ndarray, c: np.ndarray):
        """h(successor) for a numeric h given by (E, c) in x."""
        expr = sym.Expression(0.0)
        for ex, v in zip(E, c):
            if v != 0.0:
                expr += self._monomial(ex, float(v))
        return sym.Polynomial(expr, self.xtv)

    # the backup law ---------------------------------------------------------------------------------
    def lifted(self, law) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
        """`(z_d terms kept, lo'_d, hi'_d)`: the increments along each direction in x and their intervals.

        Increment form: z is the law itself, the bound the plant's. Action form: `z_d = N_d + Gd_d kappa`
        truncated at `lift_degree`, the interval widened by the rigorous bound of the dropped terms on the box.
        """
        p = self.p
        if self.law == "increment":
            return [law], p.lo, p.hi
        top = self.cfg.lift_degree
        law_degree = int(law[0][law[1] != 0].sum(axis=1).max()) if np.any(law[1] != 0) else 0
        zs, lo, hi = [], self.lo.copy(), self.hi.copy()
        for d in range(self.k):
            # z_d = N_keep + G_keep kappa (degree <= lift_degree) + N_rest + G_rest kappa, and on C
            # |N_rest + G_rest kappa| <= |N_rest|_box + a_max |G_rest|_box (|kappa| <= a_max is certified on C)
            n_keep, n_rest = _split(self.N_terms[d], top)
            g_keep, g_rest = _split(self.G_terms[d], top - law_degree)
            terms: dict[tuple[int, ...], float] = {}
            for E_, c_ in (n_keep, _product(g_keep, law) if len(g_keep[0]) else g_keep):
                for e, v in zip(E_, c_):
                    key = tuple(int(u) for u in e)
                    terms[key] = terms.get(key, 0.0) + float(v)
            bound = self._box_bound(n_rest) + p.a_max * self._box_bound(g_rest)
            lo[d] -= bound
            hi[d] += bound
            keys = sorted(terms, key=lambda key: (sum(key), key)) or [tuple([0] * self.n)]
            zs.append((np.array(keys, dtype=np.int64), np.array([terms.get(key, 0.0) for key in keys])))
        return zs, lo, hi

    def _prune(self, terms: tuple[np.ndarray, np.ndarray]) -> tuple[tuple[np.ndarray, np.ndarray], float]:
        """Drop the terms whose box bound is below PRUNE_TOL; returns the rest and the dropped terms' bound."""
        E, c = terms
        size = np.abs(c) * np.prod(self.bound_x[None, :] ** E, axis=1)
        drop = (size <= PRUNE_TOL) & (c != 0)
        keep = ~drop
        if not keep.any():
            keep = np.zeros(len(c), bool)
            E, c = np.zeros((1, self.n), dtype=np.int64), np.zeros(1)
            return (E, c), float(size[drop].sum())
        return (E[keep], c[keep]), float(size[drop].sum())

    def _box_bound(self, terms: tuple[np.ndarray, np.ndarray]) -> float:
        """`sum |c| prod bound_x^alpha`: a rigorous bound of |p(x)| on the (wall-bounded) box."""
        E, c = terms
        if not len(E):
            return 0.0
        return float(np.sum(np.abs(c) * np.prod(self.bound_x[None, :] ** E, axis=1)))

    def rhos(self, law) -> list:
        """`rho_d(x, tau)` for every direction (see the module docstring)."""
        zs, lo, hi = self.lifted(law)
        if self.law == "increment":
            zp = self.poly(*zs[0])
            t = self.sym.Polynomial(self.t_scale[0] * self.tau, self.xtv)
            return [(t - zp - self.p.w_lo) * (zp + self.p.w_hi - t)]
        out = []
        for d in range(self.k):
            zp = self.poly(*zs[d])
            t = self.sym.Polynomial(self.t_scale[d] * self.taus[d], self.xtv)
            out.append((t - zp - float(lo[d])) * (zp + float(hi[d]) - t))
        return out

    def bound_xt_for(self, law) -> np.ndarray:
        """The box of (x, tau) on which a certificate's residual is bounded (the lifting ranges included)."""
        if self.law == "increment":
            return self.bound_xt
        _, lo, hi = self.lifted(law)
        widen = (hi - self.p.hi) + (self.p.lo - lo)  # twice the truncation (and pruning) bound per direction
        return np.append(self.bound_x, 1.25 * (self.t_base + widen) / self.t_scale)

    def input_polys(self, law):
        """The input bound `a_max g -+ (z - n) >= 0` (increment form) or `a_max -+ kappa >= 0` (action form)."""
        zp = self.poly(*law)
        if self.law == "increment":
            return [self.p.a_max * self.g_poly - (zp - self.n_poly), (zp - self.n_poly) + self.p.a_max * self.g_poly]
        one = sym.Polynomial(sym.Expression(self.p.a_max))
        return [one - zp, zp + one]

    def law_values(self, law, X: np.ndarray) -> np.ndarray:
        """The backup action kappa at scaled states X (N, n)."""
        if self.law == "increment":
            return (evaluate_terms(*law, X) - evaluate_terms(*self.N_terms[0], X)) / evaluate_terms(*self.G_terms[0], X)
        return evaluate_terms(*law, X)

    # the vertex form --------------------------------------------------------------------------------
    def increments(self, law, d: int):
        """`(zq, rho)` of direction d: the closed-loop increment's part of degree <= 2 kept exactly, and a quadratic
        envelope `rho(x) >= |rest(x)|` of the rest on C.

        The rest of `N_d` (monomials of degree >= 3): `envelope`, box bounds times a square. The rest of the
        actuation, `Gd_rest kappa`: for a linear law, each monomial `c x^e` of `Gd_rest` as `c x_j x^(e - e_j) kappa`
        with `|x_j kappa| <= (a_max x_j^2 / b_j + b_j kappa^2 / a_max) / 2` (AM-GM; tight where |x_j| = b_j and
        |kappa| = a_max), quadratic since kappa is linear; for a law of higher degree, `a_max |Gd_rest|`
        (`|kappa| <= a_max` is certified on C)."""
        p, b = self.p, self.bound_x
        law_degree = int(law[0][law[1] != 0].sum(axis=1).max()) if np.any(law[1] != 0) else 0
        n_keep, n_rest = _split(self.N_terms[d], 2)
        g_keep, g_rest = _split(self.G_terms[d], 2 - law_degree)
        zq = _add_terms(n_keep, _product(g_keep, law) if len(g_keep[0]) else g_keep)
        env: dict[tuple[int, ...], float] = {}

        def add(terms: dict, factor: float) -> None:
            for key, w in terms.items():
                env[key] = env.get(key, 0.0) + factor * w

        for e, v in zip(*n_rest):
            add(envelope(e, b), abs(float(v)))
        kappa_sq = _product(law, law)
        for e, v in zip(*g_rest):
            if law_degree <= 1 and e.sum() >= 1:
                j = max(np.flatnonzero(e), key=lambda i: b[i])
                rest = e.copy()
                rest[j] -= 1
                k = abs(float(v)) * float(np.prod(b**rest))
                add({tuple(2 * int(i == j) for i in range(self.n)): 0.5 * p.a_max / b[j]}, k)
                add({tuple(int(u) for u in ee): float(vv) for ee, vv in zip(*kappa_sq)}, 0.5 * k * b[j] / p.a_max)
            else:
                add(envelope(e, b), p.a_max * abs(float(v)))
        return zq, _terms_arrays(env, self.n)

    def vertex_successor(self, law, sides: dict[int, int]) -> list:
        """The successor's scaled coordinates `(A s + b + E t)_i / scale_i` as numeric polynomials in x at a vertex
        of the increments' box: `t_d = zq_d + hi_d + rho_d` (side +1) or `zq_d + lo_d - rho_d` (side -1), see
        `increments`; coordinates moved by a direction not in `sides` are returned as None."""
        p, S = self.p, self.scale
        inc = {}
        out = []
        for i in range(self.n):
            dirs = self._moved_by[i]
            if not dirs <= set(sides):
                out.append(None)
                continue
            terms: dict[tuple[int, ...], float] = {}
            for j in range(self.n):
                if p.A[i, j] != 0.0:
                    key = tuple(int(j == q) for q in range(self.n))
                    terms[key] = terms.get(key, 0.0) + p.A[i, j] * S[j] / S[i]
            zero = tuple([0] * self.n)
            terms[zero] = terms.get(zero, 0.0) + p.b[i] / S[i]
            for d in sorted(dirs):
                if d not in inc:
                    inc[d] = self.increments(law, d)
                zq, rho = inc[d]
                f = p.E[i, d] / S[i]
                for e, v in zip(*zq):
                    key = tuple(int(u) for u in e)
                    terms[key] = terms.get(key, 0.0) + f * float(v)
                side = sides[d]
                for e, v in zip(*rho):
                    key = tuple(int(u) for u in e)
                    terms[key] = terms.get(key, 0.0) + f * side * float(v)
                terms[zero] = terms.get(zero, 0.0) + f * float(self.hi[d] if side > 0 else self.lo[d])
            out.append(_terms_arrays(terms, self.n))
        return out

    def barrier_directions(self, terms: tuple[np.ndarray, np.ndarray]) -> list[int]:
        """The uncertainty directions that move a barrier polynomial's variables."""
        E, c = terms
        used = np.flatnonzero(np.any(E[c != 0] > 0, axis=0))
        return sorted(set().union(*[self._moved_by[i] for i in used])) if len(used) else []

    def vertices(self, dirs: list[int]) -> list[dict[int, int]]:
        """The vertices of the increments' box along the given directions, as sides (-1 lower, +1 upper)."""
        return [dict(zip(dirs, v)) for v in itertools.product(*[(-1, 1) for _ in dirs])]

    def compose_vertex(self, terms: tuple[np.ndarray, np.ndarray], y: list) -> tuple[np.ndarray, np.ndarray]:
        """`h(y(x))` for a numeric h (E, c) and numeric successor coordinates y (exact polynomial arithmetic)."""
        E, c = terms
        out: dict[tuple[int, ...], float] = {}
        powers: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

        def power(i: int, k: int):
            if (i, k) not in powers:
                powers[(i, k)] = y[i] if k == 1 else _product(power(i, k - 1), y[i])
            return powers[(i, k)]

        for e, v in zip(E, c):
            if v == 0.0:
                continue
            term = (np.zeros((1, self.n), dtype=np.int64), np.array([float(v)]))
            for i, k in enumerate(e):
                if k:
                    term = _product(term, power(i, int(k)))
            for ee, vv in zip(*term):
                key = tuple(int(u) for u in ee)
                out[key] = out.get(key, 0.0) + float(vv)
        return _terms_arrays(out, self.n)

    def concavity(self, terms: tuple[np.ndarray, np.ndarray]) -> float:
        """Largest eigenvalue of `D^T H D` for a quadratic h = ... + x^T H x (<= 0: concave along the directions)."""
        return float(np.linalg.eigvalsh(self.D.T @ quadratic_matrix(terms, self.n) @ self.D)[-1])

    def successor_degree(self, law) -> int:
        """Degree of the closed-loop successor map in x at the vertices (vertex form: 1 or 2)."""
        degs = [1]
        for d in range(self.k):
            for E_, c_ in self.increments(law, d):
                nz = c_ != 0
                if nz.any():
                    degs.append(int(E_[nz].sum(axis=1).max()))
        return max(degs)

    # degrees --------------------------------------------------------------------------------------------
    @property
    def Du(self) -> int:
        cfg = self.cfg
        if self.law == "increment":
            d = max(cfg.degree + cfg.input_multiplier_degree, self.p.n.degree + 1, cfg.controller_degree + 1)
        else:
            d = max(cfg.degree + cfg.input_multiplier_degree, cfg.controller_degree + 1)
        return d + d % 2


@dataclass
class Barriers:
    """Current barrier polynomials in x: walls (fixed) then the free h; zs the backup law of each region
    (its closed-loop increment z, or its action kappa, by the problem's form; one entry without regions)."""

    h: tuple[np.ndarray, np.ndarray]
    zs: list

    @property
    def z(self):
        return self.zs[0]

    def all(self, prob: Problem) -> list[tuple[np.ndarray, np.ndarray]]:
        return list(prob.fixed) + [self.h]


def basis(vars_, max_total: int, max_x: int | None = None, max_t: int | None = None, n_x: int = 2):
    """Monomials in vars_ (the n_x state variables, then the lifting ones) with total degree <= max_total,
    state degree <= max_x, lifting degree <= max_t."""
    nv = len(vars_)
    out = []
    for e in monomial_exponents(nv, max(0, max_total)):
        if max_x is not None and sum(e[:n_x]) > max_x:
            continue
        if nv > n_x and max_t is not None and sum(e[n_x:]) > max_t:
            continue
        out.append(sym.Monomial({v: int(k) for v, k in zip(vars_, e) if k > 0}))
    return np.array(out, dtype=object)


def even_floor(d: int) -> int:
    return max(0, d - d % 2)


def conditions(prob: Problem, H: list, Hc: list, zs, degs: list[int]):
    """The SOS conditions as (name, base, [(set poly, multiplier Gram basis)], n_vars, residual box bound).

    H: barrier polynomials in x (drake); Hc: their successor compositions; degs: their degrees (the free h
    counted at the configured degree so that multipliers fit the h-step). The rho multipliers need
    tau-degree deg(h_j) - 2 to cancel the leading -tau^deg(h_j) of h_j(s+)."""
    cfg = prob.cfg
    n = prob.n
    xt, x = prob.vars, prob.vars[:n]
    Dl = cfg.degree + cfg.multiplier_degree
    Du = prob.Du
    out = []
    xsets = [(H[i], basis(x, even_floor(Du - degs[i]) // 2, n_x=n)) for i in range(len(H))]
    for r, z in enumerate(zs):
        tag = f".{r}" if prob.region_terms else ""
        if prob.form == "vertices":
            out += _vertex_decrease(prob, H, Hc, r, z, degs, tag)
            rxsets = _region_sets(prob, r, x, Du)
            for k, up in enumerate(prob.input_polys(z)):
                out.append((f"input{k}{tag}", up, xsets + rxsets, n, prob.bound_x))
            continue
        rhos = prob.rhos(z)
        bound_xt = prob.bound_xt_for(z)
        rsets, rxsets = [], []
        if prob.region_terms:
            E, c = prob.region_terms[r]
            rp, rd = prob.poly(E, c), int(E[c != 0].sum(axis=1).max())
            rsets = [(rp, basis(xt, even_floor(Dl - rd) // 2, n_x=n))]
            rxsets = [(rp, basis(x, even_floor(Du - rd) // 2, n_x=n))]
        for j in range(len(H)):
            sets = [(H[i], basis(xt, even_floor(Dl - degs[i]) // 2, n_x=n)) for i in range(len(H))] + rsets
            for rho in rhos:
                sets.append(
                    (
                        rho,
                        basis(
                            xt,
                            cfg.multiplier_degree // 2 + max(0, degs[j] - 2) // 2,
                            cfg.multiplier_degree // 2,
                            max(0, degs[j] - 2) // 2,
                            n_x=n,
                        ),
                    )
                )
            out.append((f"decrease{j}{tag}", Hc[j] - (1.0 - prob.rate(j)) * H[j], sets, n + prob.k, bound_xt))
        for k, up in enumerate(prob.input_polys(z)):
            out.append((f"input{k}{tag}", up, xsets + rxsets, n, prob.bound_x))
    for k, bp in enumerate(prob.box):
        if k in prob.wall_bounds:
            continue  # the walls bound this coordinate inside the box
        out.append((f"box{k}", bp, xsets, n, prob.bound_x))
    for k, cp in enumerate(prob.contain):
        out.append((f"contain{k}", cp, xsets, n, prob.bound_x))
    return out


def _region_sets(prob: Problem, r: int, vars_, D: int) -> list:
    if not prob.region_terms:
        return []
    E, c = prob.region_terms[r]
    rp, rd = prob.poly(E, c), int(E[c != 0].sum(axis=1).max())
    return [(rp, basis(vars_, even_floor(D - rd) // 2, n_x=prob.n))]


def _vertex_decrease(prob: Problem, H: list, Hc, r: int, z, degs: list[int], tag: str) -> list:
    """Decrease conditions of the vertex form for region r: one per barrier and vertex of its directions.

    `Hc(r, j, w)` returns barrier j composed with region r's successor at the directions' values w."""
    cfg, n = prob.cfg, prob.n
    x = prob.vars[:n]
    Dl = max(cfg.degree + cfg.multiplier_degree, cfg.degree * prob.successor_degree(z))
    Dl += Dl % 2
    rsets = _region_sets(prob, r, x, Dl)
    sets = [(H[i], basis(x, even_floor(Dl - degs[i]) // 2, n_x=n)) for i in range(len(H))] + rsets
    out = []
    for j in range(len(H)):
        for v, w in enumerate(prob.vertices(prob.barrier_dirs[j])):
            out.append((f"decrease{j}{tag}.v{v}", Hc(r, j, w) - (1.0 - prob.rate(j)) * H[j], sets, n, prob.bound_x))
    return out


def barrier_values(prob: Problem, bar: Barriers, X: np.ndarray) -> np.ndarray:
    """min_i h_i at scaled points X (N, n)."""
    return np.min(np.stack([evaluate_terms(*t, X) for t in bar.all(prob)], axis=1), axis=1)
