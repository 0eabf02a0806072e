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
that move the barrier's variables (vertex.py).

`Barriers` holds the current polynomials (walls, then the free h) and the law of each region, all
`sosrl.polynomial.Polynomial`s in x; `conditions` (conditions.py) lists every SOS condition of the certificate
(the paper's eqs. 15-16; docs/method.md) with its multipliers' monomial bases.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pydrake.symbolic as sym

from sosrl.barriers.synthesis.conditions import basis, conditions, even_floor
from sosrl.barriers.synthesis.config import SynthesisConfig
from sosrl.barriers.synthesis.plant import Plant
from sosrl.barriers.synthesis.vertex import VertexForm, envelope
from sosrl.grids import box_grid
from sosrl.polynomial import Polynomial, coordinate_bounds, monomial_exponents

__all__ = ["Barriers", "Problem", "barrier_values", "basis", "conditions", "envelope", "even_floor"]

#: action form: terms of N_d, Gd_d whose bound on the box is below this are dropped (and widen the bound)
PRUNE_TOL = 1e-10
#: nodes per axis of the grid on which the lifting variables' ranges are measured (two states: 201)
RANGE_NODES = {2: 201}
RANGE_NODES_DEFAULT = 9


class Problem(VertexForm):
    """The synthesis problem in scaled coordinates x = s / scale, tau = t / t_scale (built once per model)."""

    def __init__(self, plant: Plant, cfg: SynthesisConfig, area_points: np.ndarray | None):
        self.p, self.cfg = plant, cfg
        n, k = plant.n_states, plant.k
        self.n, self.k = n, k
        self.law = cfg.law(k)
        self.form = cfg.uncertainty_form(k)
        self.scale = cfg.scale_for(
            n, coordinate_bounds(plant.constraints, plant.box_lo, plant.box_hi), plant.box_lo, plant.box_hi
        )
        self.x = [sym.Variable(f"x{i}") for i in range(n)]
        self.taus = []
        if self.form == "lift":
            self.taus = [sym.Variable("tau")] if k == 1 else [sym.Variable(f"tau{d}") for d in range(k)]
            self.tau = self.taus[0]
        self.vars = self.x + self.taus
        self.xv = sym.Variables(self.x)
        self.xtv = sym.Variables(self.vars)
        self.t_base = self._lifting_base()
        self.t_scale = np.maximum(self.t_base / 2.0, 1e-3)
        self.t_max = 1.25 * self.t_base
        #: target states of the h-step (scaled); None until the driver sets them
        self.area_points = None if area_points is None else np.asarray(area_points, float) / self.scale
        self.walls = tuple(plant.constraints) if cfg.walls else ()
        self.fixed = [self.in_x(c) for c in self.walls]
        self.E = monomial_exponents(n, cfg.degree)  # monomials of the free h
        self.mono = [self.poly(Polynomial.monomial(e)) for e in self.E]
        if self.form == "lift":
            self._y = self._successor_coordinates()
            self.succ = [sym.Polynomial(Polynomial.monomial(e).to_expression(self._y), self.xtv) for e in self.E]
        #: the uncertainty directions in x (n, k), and the directions that move each state coordinate
        self.D = plant.E / self.scale[:, None]
        self._moved_by = [set(np.flatnonzero(plant.E[i] != 0).tolist()) for i in range(n)]
        #: vertex form: the directions that move each barrier (walls, then the free h: all of them)
        self.barrier_dirs = [self.barrier_directions(t) for t in self.fixed] + [list(range(k))]
        self.N_terms = [self.in_x(q) for q in plant.N]
        self.G_terms = [self.in_x(q) for q in plant.Gd]
        #: the bound the certificate uses (k,): the plant's, widened in the action form by the negligible terms
        #: dropped from N_d and Gd_d (each at most PRUNE_TOL on the box; their box bound, times a_max for Gd)
        self.lo, self.hi = plant.lo.copy(), plant.hi.copy()
        if self.law == "increment":
            self.n_poly = self.poly(self.N_terms[0])
            self.g_poly = self.poly(self.G_terms[0])
        self.box = [self._box_polynomial(i) for i in range(n)]
        self.contain = [] if cfg.walls else [self.poly(self.in_x(c)) for c in plant.constraints]
        self._state_bounds()
        if self.law == "action":
            self._prune_increments()
        self.region_terms: list[Polynomial] = []  # R_r = {r(x) >= 0}, empty: one region

    # construction ---------------------------------------------------------------------------------------
    def in_x(self, poly: Polynomial) -> Polynomial:
        """A polynomial in s written in x = s / scale (unnamed variables)."""
        return poly.scaled(self.scale).with_variables(())

    def _lifting_base(self) -> np.ndarray:
        """The range of each lifting variable (k,) measured on a grid of the model box: |N| + a_max |G| + |w|."""
        plant = self.p
        S = box_grid(plant.box_lo, plant.box_hi, RANGE_NODES.get(self.n, RANGE_NODES_DEFAULT))
        if self.law == "increment":
            gv = plant.g(S)
            if np.any(gv <= 0):
                raise ValueError("the model's input gain g(s) must be positive on its box")
            t_max = float(np.max(np.abs(plant.n(S))) + plant.a_max * np.max(gv) + max(abs(plant.w_lo), abs(plant.w_hi)))
            return np.array([t_max])
        return np.array(
            [
                float(
                    np.max(np.abs(plant.N[d](S)))
                    + plant.a_max * np.max(np.abs(plant.Gd[d](S)))
                    + max(abs(plant.lo[d]), abs(plant.hi[d]))
                )
                for d in range(self.k)
            ]
        )

    def _box_polynomial(self, i: int) -> sym.Polynomial:
        """`(x_i - lo_i)(hi_i - x_i)` of the model box in x."""
        lo, hi = self.p.box_lo[i] / self.scale[i], self.p.box_hi[i] / self.scale[i]
        xi = sym.Polynomial(self.x[i], self.xv)
        return (xi - lo) * (hi - xi)

    def _state_bounds(self) -> None:
        """`bound_x` (the box |x_k| <= bound_k, narrowed by the walls), `wall_bounds`, and `bound_xt` with the
        lifting variables' ranges."""
        plant = self.p
        b = np.maximum(np.abs(plant.box_lo), np.abs(plant.box_hi)) / self.scale
        #: coordinates bounded by a wall |x_k| <= bound_k (no box condition needed for them)
        self.wall_bounds = coordinate_bounds(self.walls, plant.box_lo, plant.box_hi)
        for i, bk in self.wall_bounds.items():
            b[i] = min(b[i], bk / self.scale[i] + 1e-9)
        self.bound_x = b
        self.bound_xt = np.append(b, self.t_max / self.t_scale) if self.form == "lift" else b

    def _prune_increments(self) -> None:
        """Action form: drop the negligible terms of N_d, Gd_d and widen [lo_d, hi_d] by their bound."""
        for d in range(self.k):
            self.N_terms[d], dn = self._prune(self.N_terms[d])
            self.G_terms[d], dg = self._prune(self.G_terms[d])
            self.lo[d] -= dn + self.p.a_max * dg
            self.hi[d] += dn + self.p.a_max * dg

    def _prune(self, q: Polynomial) -> tuple[Polynomial, float]:
        """Drop the terms whose box bound is below PRUNE_TOL; returns the rest and the dropped terms' bound."""
        E, c = q.exponents, q.coefficients
        size = np.abs(c) * np.prod(self.bound_x[None, :] ** E, axis=1)
        drop = (size <= PRUNE_TOL) & (c != 0)
        if drop.all():
            return Polynomial.zero(self.n), float(size[drop].sum())
        return Polynomial(E[~drop], c[~drop]), float(size[drop].sum())

    def set_regions(self, kappa: Polynomial) -> None:
        """Three regions of the switched backup law from an affine action kappa(x) (in x):
        {l >= lo}, {hi^2 - l^2 >= 0}, {-l >= lo} with l = kappa / a_max; they overlap and cover the space."""
        lo, hi = self.cfg.region_split
        ell = kappa / self.p.a_max
        mid = (Polynomial.constant(hi * hi, self.n) - ell * ell).sorted()
        self.region_terms = [ell - lo, mid, -ell - lo]

    def rate(self, j: int) -> float:
        """Decay rate of barrier j (walls first, then the free h)."""
        wg = self.cfg.wall_gamma
        return self.cfg.gamma if (wg is None or j >= len(self.fixed)) else wg

    @property
    def n_regions(self) -> int:
        return max(1, len(self.region_terms))

    @property
    def barrier_degrees(self) -> list[int]:
        """Degrees of the barrier polynomials as the conditions count them (the free h at the configured degree,
        so that the multipliers fit the h-step)."""
        return [t.degree for t in self.fixed] + [self.cfg.degree]

    # numeric polynomials -------------------------------------------------------------------------------
    def poly(self, q: Polynomial) -> sym.Polynomial:
        """A polynomial in x (or in (x, tau)) as a Drake polynomial in the problem's indeterminates."""
        return q.to_drake(self.vars[: q.n_vars])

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

    def compose(self, h: Polynomial) -> sym.Polynomial:
        """h(successor) for a numeric h in x, in (x, tau): Drake's expansion of `h.to_expression(y)`."""
        return sym.Polynomial(h.to_expression(self._y), self.xtv)

    # the backup law ---------------------------------------------------------------------------------
    def lifted(self, law: Polynomial) -> tuple[list[Polynomial], np.ndarray, np.ndarray]:
        """`(z_d kept, lo'_d, hi'_d)`: the increments along each direction in x and their intervals.

        Increment form: z is the law itself, the bound the plant's. Action form: `z_d = N_d + Gd_d kappa`
        truncated at `lift_degree`, the interval widened by the rigorous bound of the dropped terms on the box.
        """
        p = self.p
        if self.law == "increment":
            return [law], p.lo, p.hi
        top = self.cfg.lift_degree
        zs, lo, hi = [], self.lo.copy(), self.hi.copy()
        for d in range(self.k):
            # z_d = N_keep + G_keep kappa (degree <= lift_degree) + N_rest + G_rest kappa, and on C
            # |N_rest + G_rest kappa| <= |N_rest|_box + a_max |G_rest|_box (|kappa| <= a_max is certified on C)
            n_keep, n_rest = self.N_terms[d].split_degree(top)
            g_keep, g_rest = self.G_terms[d].split_degree(top - law.degree)
            bound = n_rest.box_bound(self.bound_x) + p.a_max * g_rest.box_bound(self.bound_x)
            lo[d] -= bound
            hi[d] += bound
            z = (n_keep + g_keep * law).sorted()
            zs.append(z if len(z) else Polynomial.zero(self.n))
        return zs, lo, hi

    def rhos(self, law: Polynomial) -> list:
        """`rho_d(x, tau)` for every direction (see the module docstring)."""
        zs, lo, hi = self.lifted(law)
        if self.law == "increment":
            zp = self.poly(zs[0])
            t = sym.Polynomial(self.t_scale[0] * self.tau, self.xtv)
            return [(t - zp - self.p.w_lo) * (zp + self.p.w_hi - t)]
        out = []
        for d in range(self.k):
            zp = self.poly(zs[d])
            t = sym.Polynomial(self.t_scale[d] * self.taus[d], self.xtv)
            out.append((t - zp - float(lo[d])) * (zp + float(hi[d]) - t))
        return out

    def bound_xt_for(self, law: Polynomial) -> np.ndarray:
        """The box of (x, tau) on which a certificate's residual is bounded (the lifting ranges included)."""
        if self.law == "increment":
            return self.bound_xt
        _, lo, hi = self.lifted(law)
        widen = (hi - self.p.hi) + (self.p.lo - lo)  # twice the truncation (and pruning) bound per direction
        return np.append(self.bound_x, 1.25 * (self.t_base + widen) / self.t_scale)

    def input_polys(self, law: Polynomial) -> list:
        """The input bound `a_max g -+ (z - n) >= 0` (increment form) or `a_max -+ kappa >= 0` (action form)."""
        zp = self.poly(law)
        if self.law == "increment":
            return [self.p.a_max * self.g_poly - (zp - self.n_poly), (zp - self.n_poly) + self.p.a_max * self.g_poly]
        one = sym.Polynomial(sym.Expression(self.p.a_max))
        return [one - zp, zp + one]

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

    h: Polynomial
    zs: list[Polynomial]

    def all(self, prob: Problem) -> list[Polynomial]:
        return list(prob.fixed) + [self.h]


def barrier_values(prob: Problem, bar: Barriers, X: np.ndarray) -> np.ndarray:
    """min_i h_i at scaled points X (N, n)."""
    return np.min(np.stack([t.evaluate(X) for t in bar.all(prob)], axis=1), axis=1)
