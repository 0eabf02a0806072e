"""SOS synthesis of a certified polynomial barrier and backup controller (Huang, Li, Han 2022, eqs. 15-16).

Model (a :class:`~sosrl.models.polynomial_model.PolynomialModel` with the actuation along `e`):

    s+ = A s + b + e (n(s) + g(s) a + w),   w in [w_lo, w_hi],   |a| <= a_max,

`A s + b` the affine part of `F`, `n` its nonlinear part along `e`. The backup controller is
parametrised by the closed-loop increment `z(s) = n(s) + g(s) kappa(s)` (DESIGN.md 5: the successor is
then polynomial in `s`), and the successor is lifted to an indeterminate `t` on the segment
`T(s) = {t : rho(s, t) = (t - z(s) - w_lo)(z(s) + w_hi - t) >= 0}`, so every decrease condition has the
degree of `h` instead of `deg(h) deg(z)`. With `C = {h_i >= 0 for all i}` (the system's constraint
polynomials, the "walls", and one free polynomial `h`), the certificate is, for every barrier `j`:

    h_j(A s + b + e t) - (1 - gamma) h_j(s) - sum_i L_ji h_i - M_j rho    SOS in (s, t)   (decrease, eq. 16)
    a_max g - (z - n) - sum_i N_i h_i,   (z - n) + a_max g - sum_i N'_i h_i    SOS in s     (|kappa| <= a_max)
    (s_k - lo_k)(hi_k - s_k) - sum_i P_ki h_i                              SOS in s     (C in the model's box)
    c(s) - sum_i R_i h_i  (only without walls)                           SOS in s     (C in the constraint set)

with `L, M, N, P, R` SOS. Two options change the conditions (DESIGN.md 5 left both open):

- `wall_gamma`: the walls' own decay rate. With rate 1 their condition is `wall(s+) >= 0`, "the successor
  stays inside the walls": still a valid certificate of forward invariance for the intersection (each
  `h_i(s+) >= (1 - gamma_i) h_i(s) >= 0`), and it removes the walls' demand that the distance to a wall
  shrink by at most `gamma` per step, which excludes every fast approach the plant could still brake
  (the walls at rate 0.1 cap `C` near 60% of the viability kernel). The barrier records the rates
  (`PolynomialBarrier.gammas`) and every filter enforces each polynomial at its own rate.
- `regions=3`: a switched backup law. The plane is covered by three overlapping regions of the saturated
  LQR law `l(s) = kappa_lqr(s) / a_max`: `{l >= lo}`, `{hi^2 - l^2 >= 0}`, `{-l >= lo}`; each region `r`
  has its own increment `z_r`, and the decrease and input conditions are required on `C` intersected with
  region `r` (one more multiplier on the region polynomial). A single polynomial law must stay within
  `|kappa| <= a_max` on all of `C`, which keeps its gains low and its braking weak near the boundary; the
  switched law can brake at full torque in the saturated regions. Each `z_r` is refit on the states of
  its region.

This implies, for every s in C, every w in the bound, `h_j(s+) >= (1 - gamma) h_j(s)`
under an admissible action: the discrete-time robust CBF condition. The program is bilinear; it is solved
by alternation started from a certified LQR ellipse: (1) `h`, `z` fixed, maximise the Gram margin over
the multipliers (this is also the certificate of the round, checked a posteriori: Gram matrices clipped
PSD, identity residual bounded on the box); (2) multipliers fixed, maximise the integral of `h` over the
kernel grid with `h(0) = 1` and `h - s0 h_old - sum s_i c_i` SOS, so `C` only grows; every few rounds `z`
is refit to the middle of the safe increments on a grid of `C` and accepted through a blend line search.
Clarabel is the default solver, CSDP then SCS the fallbacks when it reports a numerical error.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.control import dlqr
from sosrl.io import atomic_write_text, cache_dir
from sosrl.polynomial import Polynomial, coordinate_bounds, monomial_exponents, monomial_values

log = logging.getLogger(__name__)

SOLVERS = ("clarabel", "csdp", "scs")


# ----------------------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class RoundRecord:
    """One alternation round: the certified area after it, what was tried, how long it took."""

    round: int
    area: float
    certified: bool
    step: str
    solver: str
    margin: float
    time_s: float
    note: str = ""


@dataclass(frozen=True)
class SynthesisResult:
    """A certified barrier (None if even the initial set failed), its area, the rounds and the controller.

    `barrier.certified_for` holds the model hash, the uncertainty bound, the torque bound, gamma, solver.
    `controller` is the backup law `kappa(s) = (z(s) - n(s)) / g(s)` as (numerator, denominator) polynomials.
    """

    barrier: PolynomialBarrier | None
    area: float
    rounds: int
    history: tuple[RoundRecord, ...]
    controller: tuple[Polynomial, Polynomial] | None
    time_s: float
    certified: bool
    reason: str = ""

    @property
    def increment(self) -> Polynomial | None:
        return None if self.barrier is None else Polynomial.from_json(self.barrier.metadata["backup_increment"])


@dataclass(frozen=True)
class SynthesisConfig:
    """Everything that defines one synthesis (also the cache key, with the model's hash)."""

    degree: int = 6
    controller_degree: int = 3
    gamma: float = 0.1
    budget_s: float = 180.0
    max_rounds: int = 60
    walls: bool = True
    multiplier_degree: int = 2          # of L_ji, M_j (in (s, t)) for the free h
    input_multiplier_degree: int = 4    # of N_i, P_ki, R_i (in s) for the free h
    min_halfwidth: float = 0.005        # the bound is widened to at least this half-width (numerics)
    refit_every: int = 2
    eps_cap: float = 1e-3
    tol_growth: float = 2e-3            # stop when the area grows less than this fraction over 3 rounds
    solver: str = "clarabel"
    grid_n: tuple[int, int] = (101, 161)
    coordinate_scale: tuple[float, ...] = (1.0, 10.0)  # the program works in x = s / coordinate_scale
    band: float = 0.3                   # h-step pushes h up at kernel states this close to C (scaled units)
    mean_weight: float = 0.01
    wall_gamma: float | None = None     # decay rate of the walls' condition (None: gamma); 1 = stay inside
    regions: int = 1                    # 1: one polynomial backup law; 3: switched (saturated-LQR regions)
    region_split: tuple[float, float] = (0.8, 1.2)  # |kappa_lqr| / a_max thresholds of the 3 regions

    def __post_init__(self) -> None:
        if not 2 <= self.degree <= 8 or self.degree % 2:
            raise ValueError(f"barrier degree must be even in [2, 8], got {self.degree}")
        if not 1 <= self.controller_degree <= 5:
            raise ValueError(f"controller degree must be in [1, 5], got {self.controller_degree}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not self.budget_s > 0:
            raise ValueError(f"budget must be > 0 seconds, got {self.budget_s}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}: choose from {', '.join(SOLVERS)}")
        if self.wall_gamma is not None and not 0 < self.wall_gamma <= 1:
            raise ValueError(f"wall_gamma must be in (0, 1], got {self.wall_gamma}")
        if self.regions not in (1, 3):
            raise ValueError(f"regions must be 1 or 3, got {self.regions}")
        lo, hi = self.region_split
        if not 0 < lo < hi:
            raise ValueError(f"region_split must be 0 < low < high, got {self.region_split}")


# ----------------------------------------------------------------------------------------------------------
# small numeric polynomial helpers (exponent arrays in scaled coordinates)


def _scaled_terms(poly: Polynomial, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p(s) with s = scale * x: coefficients in x."""
    return poly.exponents, poly.coefficients * np.prod(scale[None, :] ** poly.exponents, axis=1)


def _unscaled(E: np.ndarray, c: np.ndarray, scale: np.ndarray, names) -> Polynomial:
    """q(x) with x = s / scale as a polynomial in s."""
    return Polynomial(E, c / np.prod(scale[None, :] ** E, axis=1), tuple(names))


# ----------------------------------------------------------------------------------------------------------
# the model in the form the synthesis needs


@dataclass(frozen=True)
class _Plant:
    """`s+ = A s + b + e (n(s) + g(s) a + w)` in original coordinates."""

    A: np.ndarray
    b: np.ndarray
    e: np.ndarray
    n: Polynomial
    g: Polynomial
    w_lo: float
    w_hi: float
    a_max: float
    box_lo: np.ndarray
    box_hi: np.ndarray
    names: tuple[str, ...]
    constraints: tuple[Polynomial, ...]


def _plant(model, constraints: Sequence[Polynomial], min_halfwidth: float) -> _Plant:
    e = np.asarray(model.e, float)
    names = model.F[0].variables
    if not names:
        raise ValueError("the model's polynomials carry no variable names")
    if len(model.F) != 2 or len(model.G[0]) != 1:
        raise ValueError("barrier synthesis supports two states and one action")
    k = int(np.argmax(np.abs(e)))
    A, b = np.zeros((2, 2)), np.zeros(2)
    nonlin = []
    for i, f in enumerate(model.F):
        rest = {}
        for ex, c in f.terms().items():
            d = sum(ex)
            if d == 0:
                b[i] += c
            elif d == 1:
                A[i, ex.index(1)] += c
            else:
                rest[ex] = c
        nonlin.append(rest)
    n = Polynomial.from_terms({ex: c / e[k] for ex, c in nonlin[k].items()}, names)
    for i in range(2):
        for ex, c in nonlin[i].items():
            if abs(c - e[i] * nonlin[k].get(ex, 0.0) / e[k]) > 1e-9 * max(1.0, abs(c)):
                raise ValueError("the model's nonlinear part must enter along e for barrier synthesis")
    gk = model.G[k][0]
    g = Polynomial(gk.exponents, gk.coefficients / e[k], names)
    for i in range(2):
        gi = model.G[i][0]
        diff = {ex: c - e[i] * g.terms().get(ex, 0.0) for ex, c in gi.terms().items()}
        if any(abs(v) > 1e-9 for v in diff.values()):
            raise ValueError("the model's actuation must enter along e for barrier synthesis")
    lo, hi = float(model.w_lo), float(model.w_hi)
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo), min_halfwidth)
    a_max = float(min(-np.asarray(model.action_low)[0], np.asarray(model.action_high)[0]))
    return _Plant(A, b, e, n, g, mid - half, mid + half, a_max, np.asarray(model.box_lo, float),
                  np.asarray(model.box_hi, float), tuple(names), tuple(constraints))


def model_hash(model, constraints: Sequence[Polynomial] = ()) -> str:
    from sosrl.barriers.viability import model_fingerprint
    extra = json.dumps([p.to_json() for p in constraints], sort_keys=True)
    return hashlib.sha256((model_fingerprint(model) + extra).encode()).hexdigest()[:20]


# ----------------------------------------------------------------------------------------------------------
# solving


def _solve(prog, solver: str):
    """Solve with the named solver; on failure (e.g. Clarabel's NumericalError) fall back to the others."""
    from pydrake.solvers import ClarabelSolver, CsdpSolver, ScsSolver, SolutionResult
    makers = {"clarabel": ClarabelSolver, "csdp": CsdpSolver, "scs": ScsSolver}
    order = [solver] + [s for s in SOLVERS if s != solver]
    last = (None, "none")
    for name in order:
        s = makers[name]()
        if not s.available():
            continue
        try:
            res = s.Solve(prog)
        except RuntimeError as err:  # e.g. CSDP refusing a trivially infeasible constraint
            log.debug("solver %s raised: %s", name, err)
            continue
        if res.is_success():
            return res, name
        status = res.get_solution_result()
        log.debug("solver %s failed: %s", name, status)
        last = (res, name)
        if status in (SolutionResult.kInfeasibleConstraints, SolutionResult.kDualInfeasible,
                      SolutionResult.kInfeasibleOrUnbounded):
            break  # a proved infeasibility is an answer, not a numerical failure
    return last


def _eigclip(Q: np.ndarray) -> np.ndarray:
    Q = 0.5 * (Q + Q.T)
    lam, V = np.linalg.eigh(Q)
    return (V * np.maximum(lam, 0.0)) @ V.T


class _Problem:
    """The synthesis problem in scaled coordinates x = s / scale, tau = t / t_scale (built once per model)."""

    def __init__(self, plant: _Plant, cfg: SynthesisConfig, area_points: np.ndarray):
        import pydrake.symbolic as sym
        self.sym = sym
        self.p, self.cfg = plant, cfg
        self.scale = np.asarray(cfg.coordinate_scale, float)
        self.x = [sym.Variable("x0"), sym.Variable("x1")]
        self.tau = sym.Variable("tau")
        self.vars = self.x + [self.tau]
        self.xv = sym.Variables(self.x)
        self.xtv = sym.Variables(self.vars)
        th = np.linspace(plant.box_lo[0], plant.box_hi[0], 201)
        wd = np.linspace(plant.box_lo[1], plant.box_hi[1], 201)
        S = np.stack(np.meshgrid(th, wd, indexing="ij"), -1).reshape(-1, 2)
        gv = plant.g(S)
        if np.any(gv <= 0):
            raise ValueError("the model's input gain g(s) must be positive on its box")
        t_max = float(np.max(np.abs(plant.n(S))) + plant.a_max * np.max(gv)
                      + max(abs(plant.w_lo), abs(plant.w_hi)))
        self.t_scale = max(t_max / 2.0, 1e-3)
        self.t_max = 1.25 * t_max
        self.area_points = np.asarray(area_points, float) / self.scale
        self.walls = tuple(plant.constraints) if cfg.walls else ()
        self.fixed = [_scaled_terms(c, self.scale) for c in self.walls]
        self.E = monomial_exponents(2, cfg.degree)                 # monomials of the free h
        self.mono = [self.poly(e[None], np.ones(1)) for e in self.E]
        self.succ = [self._successor(e) for e in self.E]  # x^e composed with the successor
        self.n_poly = self.poly(*_scaled_terms(plant.n, self.scale))
        self.g_poly = self.poly(*_scaled_terms(plant.g, self.scale))
        self.box = []
        for k in range(2):
            lo, hi = plant.box_lo[k] / self.scale[k], plant.box_hi[k] / self.scale[k]
            xk = sym.Polynomial(self.x[k], self.xv)
            self.box.append((xk - lo) * (hi - xk))
        self.contain = [] if cfg.walls else [self.poly(*_scaled_terms(c, self.scale)) for c in plant.constraints]
        b = np.maximum(np.abs(plant.box_lo), np.abs(plant.box_hi)) / self.scale
        #: coordinates bounded by a wall |x_k| <= bound_k (no box condition needed for them)
        self.wall_bounds = coordinate_bounds(self.walls, plant.box_lo, plant.box_hi)
        for k, bk in self.wall_bounds.items():
            b[k] = min(b[k], bk / self.scale[k] + 1e-9)
        self.bound_x = b
        self.bound_xt = np.append(b, self.t_max / self.t_scale)
        self.region_terms: list[tuple[np.ndarray, np.ndarray]] = []   # R_r = {r(x) >= 0}, empty: one region

    def set_regions(self, kappa: tuple[np.ndarray, np.ndarray]) -> None:
        """Three regions of the switched backup law from an affine action kappa(x) (in x):
        {l >= lo}, {hi^2 - l^2 >= 0}, {-l >= lo} with l = kappa / a_max; they overlap and cover the plane."""
        lo, hi = self.cfg.region_split
        E, c = kappa
        c = np.asarray(c, float) / self.p.a_max
        terms = {}
        for e1, v1 in zip(E, c):
            for e2, v2 in zip(E, c):
                k = tuple(np.add(e1, e2))
                terms[k] = terms.get(k, 0.0) - v1 * v2
        terms[(0, 0)] = terms.get((0, 0), 0.0) + hi * hi
        keys = sorted(terms, key=lambda k: (sum(k), k))
        mid = (np.array(keys, dtype=np.int64), np.array([terms[k] for k in keys]))
        const = (E.sum(axis=1) == 0)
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
        sym = self.sym
        vars_ = self.vars[:E.shape[1]]
        terms = {}
        for e, v in zip(E, c):
            if v == 0.0:
                continue
            m = sym.Monomial({var: int(k) for var, k in zip(vars_, e) if k > 0})
            terms[m] = terms.get(m, 0.0) + float(v)
        if not terms:
            terms[sym.Monomial()] = 0.0
        return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})

    def terms(self, p, n: int) -> tuple[np.ndarray, np.ndarray]:
        vars_ = self.vars[:n]
        E, c = [], []
        for m, coef in p.monomial_to_coefficient_map().items():
            E.append([m.degree(v) for v in vars_])
            c.append(coef.Evaluate())
        return np.array(E, dtype=np.int64).reshape(-1, n), np.array(c, float)

    def _successor(self, e: np.ndarray):
        sym, S, st = self.sym, self.scale, self.t_scale
        A, b, ee = self.p.A, self.p.b, self.p.e
        x, tau = self.x, self.tau
        y = [(A[i, 0] * S[0] * x[0] + A[i, 1] * S[1] * x[1] + b[i] + ee[i] * st * tau) / S[i] for i in range(2)]
        return sym.Polynomial(y[0] ** int(e[0]) * y[1] ** int(e[1]), self.xtv)

    def compose(self, E: np.ndarray, c: np.ndarray):
        """h(successor) for a numeric h given by (E, c) in x."""
        sym, S, st = self.sym, self.scale, self.t_scale
        A, b, ee = self.p.A, self.p.b, self.p.e
        x, tau = self.x, self.tau
        y = [(A[i, 0] * S[0] * x[0] + A[i, 1] * S[1] * x[1] + b[i] + ee[i] * st * tau) / S[i] for i in range(2)]
        expr = sym.Expression(0.0)
        for ex, v in zip(E, c):
            if v != 0.0:
                expr += float(v) * y[0] ** int(ex[0]) * y[1] ** int(ex[1])
        return sym.Polynomial(expr, self.xtv)

    def rho(self, z):
        zp = self.poly(*z)
        t = self.sym.Polynomial(self.t_scale * self.tau, self.xtv)
        return (t - zp - self.p.w_lo) * (zp + self.p.w_hi - t)

    def input_polys(self, z):
        zp = self.poly(*z)
        return [self.p.a_max * self.g_poly - (zp - self.n_poly), (zp - self.n_poly) + self.p.a_max * self.g_poly]

    # degrees --------------------------------------------------------------------------------------------
    @property
    def Du(self) -> int:
        cfg = self.cfg
        d = max(cfg.degree + cfg.input_multiplier_degree, self.p.n.degree + 1, cfg.controller_degree + 1)
        return d + d % 2


@dataclass
class _Barriers:
    """Current barrier polynomials in x: walls (fixed) then the free h; zs the closed-loop increment of
    each region of the backup law (one entry without regions)."""

    h: tuple[np.ndarray, np.ndarray]
    zs: list

    @property
    def z(self):
        return self.zs[0]

    def all(self, prob: _Problem) -> list[tuple[np.ndarray, np.ndarray]]:
        return list(prob.fixed) + [self.h]


def _basis(vars_, max_total: int, max_x: int | None = None, max_t: int | None = None):
    """Monomials in vars_ (x0, x1[, tau]) with total degree <= max_total, x-degree <= max_x, tau-degree <= max_t."""
    import pydrake.symbolic as sym
    nv = len(vars_)
    out = []
    for e in monomial_exponents(nv, max(0, max_total)):
        if max_x is not None and e[0] + e[1] > max_x:
            continue
        if nv == 3 and max_t is not None and e[2] > max_t:
            continue
        out.append(sym.Monomial({v: int(k) for v, k in zip(vars_, e) if k > 0}))
    return np.array(out, dtype=object)


def _conditions(prob: _Problem, H: list, Hc: list, zs, degs: list[int]):
    """The SOS conditions as (name, base, [(set poly, multiplier Gram basis)], n_vars).

    H: barrier polynomials in x (drake); Hc: their successor compositions; degs: their degrees (the free h
    counted at the configured degree so that multipliers fit the h-step). The rho multiplier needs
    tau-degree deg(h_j) - 2 to cancel the leading -tau^deg(h_j) of h_j(s+)."""
    cfg = prob.cfg
    xt, x = prob.vars, prob.vars[:2]
    Dl = cfg.degree + cfg.multiplier_degree
    Du = prob.Du
    out = []
    xsets = [(H[i], _basis(x, _even_floor(Du - degs[i]) // 2)) for i in range(len(H))]
    for r, z in enumerate(zs):
        rho = prob.rho(z)
        tag = f".{r}" if prob.region_terms else ""
        rsets, rxsets = [], []
        if prob.region_terms:
            E, c = prob.region_terms[r]
            rp, rd = prob.poly(E, c), int(E[c != 0].sum(axis=1).max())
            rsets = [(rp, _basis(xt, _even_floor(Dl - rd) // 2))]
            rxsets = [(rp, _basis(x, _even_floor(Du - rd) // 2))]
        for j in range(len(H)):
            sets = [(H[i], _basis(xt, _even_floor(Dl - degs[i]) // 2)) for i in range(len(H))] + rsets
            sets.append((rho, _basis(xt, cfg.multiplier_degree // 2 + max(0, degs[j] - 2) // 2,
                                     cfg.multiplier_degree // 2, max(0, degs[j] - 2) // 2)))
            out.append((f"decrease{j}{tag}", Hc[j] - (1.0 - prob.rate(j)) * H[j], sets, 3))
        for k, up in enumerate(prob.input_polys(z)):
            out.append((f"input{k}{tag}", up, xsets + rxsets, 2))
    for k, bp in enumerate(prob.box):
        if k in prob.wall_bounds:
            continue  # the walls bound this coordinate inside the box
        out.append((f"box{k}", bp, xsets, 2))
    for k, cp in enumerate(prob.contain):
        out.append((f"contain{k}", cp, xsets, 2))
    return out


def _even_floor(d: int) -> int:
    return max(0, d - d % 2)


@dataclass
class _Certificate:
    multipliers: dict          # name -> list of numeric multiplier polynomials (one per set)
    margin: float              # worst a posteriori margin over the conditions (> 0 certifies)
    solver: str
    ok: bool
    failed: str = ""


def _certify(prob: _Problem, bar: _Barriers, stop_at_failure: bool = True) -> _Certificate:
    """Step 1: h and z fixed, one SDP per condition maximising the Gram margin; checked a posteriori."""
    from pydrake.solvers import MathematicalProgram
    sym = prob.sym
    Hterms = bar.all(prob)
    H = [prob.poly(*t) for t in Hterms]
    Hc = [prob.compose(*t) for t in Hterms]
    degs = [int(t[0][t[1] != 0].sum(axis=1).max()) if i < len(prob.fixed) else prob.cfg.degree
            for i, t in enumerate(Hterms)]
    mult, worst, solvers, failed = {}, np.inf, set(), ""
    for name, base, sets, nv in _conditions(prob, H, Hc, bar.zs, degs):
        prog = MathematicalProgram()
        vars_ = prob.vars[:nv]
        prog.AddIndeterminates(vars_)
        expr = base
        grams = []
        for sp, m in sets:
            if len(m) == 1:
                c = prog.NewContinuousVariables(1)[0]
                prog.AddBoundingBoxConstraint(0.0, np.inf, c)
                expr = expr - c * sp
                grams.append(("const", c, None))
            else:
                lam, Q = prog.NewSosPolynomial(m)
                expr = expr - lam * sp
                grams.append(("sos", Q, m))
        eps = prog.NewContinuousVariables(1)[0]
        prog.AddBoundingBoxConstraint(-1.0, prob.cfg.eps_cap, eps)
        # constant margin: expr - eps = m^T Q m with the constant monomial in m, so expr >= eps - |residual|
        Qe, basis = prog.AddSosConstraint(expr - eps)
        prog.AddLinearCost(-eps)
        res, sname = _solve(prog, prob.cfg.solver)
        solvers.add(sname)
        if res is None or not res.is_success():
            worst, failed = -np.inf, f"{name}: {res.get_solution_result() if res else 'no solver'}"
            if stop_at_failure:
                break
            continue
        # a posteriori: multipliers rebuilt from PSD-clipped Grams; residual bounded on the box
        ms, val = [], base
        for (kind, obj, m), (sp, _) in zip(grams, sets):
            if kind == "const":
                lm = sym.Polynomial(sym.Expression(max(res.GetSolution(obj), 0.0)))
            else:
                Qv = _eigclip(res.GetSolution(obj))
                lm = _gram_poly(Qv, m)
            ms.append(lm)
            val = val - lm * sp
        ev = float(res.GetSolution(eps))
        Qv = _eigclip(res.GetSolution(Qe))
        gram = _gram_poly(Qv, basis)
        E, c = prob.terms(val - gram, nv)  # = eps + residual
        const = E.sum(axis=1) == 0
        lead = float(c[const].sum())
        bound = prob.bound_xt if nv == 3 else prob.bound_x
        resid = float(np.sum(np.abs(c[~const]) * np.prod(bound[None, :] ** E[~const], axis=1)))
        margin = lead - resid
        log.debug("certificate %s: margin %.3g (eps %.3g, residual %.3g)", name, margin, ev, resid)
        mult[name] = ms
        worst = min(worst, margin)
        if margin <= 0 and not failed:
            failed = f"{name}: margin {margin:.3g} (eps {ev:.3g}, residual {resid:.3g})"
            if stop_at_failure:
                break
    return _Certificate(mult, float(worst), "+".join(sorted(solvers)), bool(worst > 0 and not failed), failed)


def _gram_poly(Q: np.ndarray, basis):
    """m^T Q m as a numeric drake polynomial."""
    import pydrake.symbolic as sym
    terms = {}
    n = len(basis)
    for a in range(n):
        for b in range(a, n):
            v = Q[a, b] * (1.0 if a == b else 2.0)
            if v != 0.0:
                m = basis[a] * basis[b]
                terms[m] = terms.get(m, 0.0) + float(v)
    if not terms:
        terms[sym.Monomial()] = 0.0
    return sym.Polynomial({m: sym.Expression(v) for m, v in terms.items()})


def _h_step(prob: _Problem, bar: _Barriers, cert: _Certificate) -> tuple[np.ndarray, np.ndarray] | None:
    """Step 2: multipliers and z fixed, the free h maximises its mean over the kernel points, C only grows."""
    from pydrake.solvers import MathematicalProgram
    sym, cfg = prob.sym, prob.cfg
    prog = MathematicalProgram()
    prog.AddIndeterminates(prob.vars)
    c = prog.NewContinuousVariables(len(prob.E), "c")
    h = sym.Polynomial()
    hc = sym.Polynomial()
    for k in range(len(prob.E)):
        h = h + prob.mono[k] * c[k]
        hc = hc + prob.succ[k] * c[k]
    H = [prob.poly(*t) for t in prob.fixed] + [h]
    Hc = [prob.compose(*t) for t in prob.fixed] + [hc]
    degs = [int(t[0][t[1] != 0].sum(axis=1).max()) for t in prob.fixed] + [cfg.degree]
    for name, base, sets, _nv in _conditions(prob, H, Hc, bar.zs, degs):
        expr = base
        for (sp, _), lm in zip(sets, cert.multipliers[name]):
            expr = expr - lm * sp
        prog.AddSosConstraint(expr)
    # growth: h - s0 h_old - sum s_i wall_i SOS, so C_old is inside C_new
    old = prob.poly(*bar.h)
    dold = int(bar.h[0][bar.h[1] != 0].sum(axis=1).max())
    grow = h
    s0deg = _even_floor(cfg.degree - dold)
    if s0deg == 0:
        s0 = prog.NewContinuousVariables(1)[0]
        prog.AddBoundingBoxConstraint(0.0, np.inf, s0)
        grow = grow - s0 * old
    else:
        s0, _ = prog.NewSosPolynomial(prob.xv, s0deg)
        grow = grow - s0 * old
    for t in prob.fixed:
        dw = int(t[0][t[1] != 0].sum(axis=1).max())
        si, _ = prog.NewSosPolynomial(prob.xv, _even_floor(cfg.degree - dw))
        grow = grow - si * prob.poly(*t)
    prog.AddSosConstraint(grow, sym.MonomialBasis(prob.xv, cfg.degree // 2))
    # normalisation and objective: h(0) = 1; raise h towards 0 at kernel states just outside C (a hinge
    # sum min(h(p), 0), the area proxy), plus a small reward for the mean over the kernel
    k0 = int(np.flatnonzero(prob.E.sum(axis=1) == 0)[0])
    prog.AddLinearEqualityConstraint(c[k0] == 1.0)
    pts = prob.area_points
    vals = _barrier_values(prob, bar, pts)
    out = pts[vals < 0]
    if len(out):
        inside = pts[vals >= 0]
        if len(inside):
            from scipy.spatial import cKDTree
            dist, _ = cKDTree(inside).query(out)
            out = out[dist <= cfg.band]
        if len(out) > 600:
            out = out[np.random.default_rng(0).choice(len(out), 600, replace=False)]
    if len(out) == 0:
        log.debug("h-step: no kernel states left outside C")
        return None
    Phi = monomial_values(out, prob.E)
    u = prog.NewContinuousVariables(len(out), "u")
    prog.AddBoundingBoxConstraint(-np.inf, 0.0, u)
    # u_p <= h(p)
    prog.AddLinearConstraint(np.hstack([Phi, -np.eye(len(out))]), np.zeros(len(out)),
                             np.full(len(out), np.inf), np.concatenate([c, u]))
    w = monomial_values(pts, prob.E).mean(axis=0)
    prog.AddLinearCost(-np.concatenate([cfg.mean_weight * w, np.full(len(out), 1.0 / len(out))]),
                       np.concatenate([c, u]))
    res, _ = _solve(prog, cfg.solver)
    if res is None or not res.is_success():
        log.debug("h-step failed (%s)", res.get_solution_result() if res else "no solver")
        return None
    return prob.E.copy(), np.asarray(res.GetSolution(c), float)


# ----------------------------------------------------------------------------------------------------------
# numeric evaluation, controller refit, initial set


def _eval(terms, X: np.ndarray) -> np.ndarray:
    """sum_k c_k x^E_k at points X (N, n), from the powers of each coordinate (no per-monomial pow)."""
    E, c = terms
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


def _barrier_values(prob: _Problem, bar: _Barriers, X: np.ndarray) -> np.ndarray:
    """min_i h_i at scaled points X (N, 2)."""
    return np.min(np.stack([_eval(t, X) for t in bar.all(prob)], axis=1), axis=1)


class _AreaGrid:
    def __init__(self, prob: _Problem, n=(201, 401)):
        p = prob.p
        lo, hi = p.box_lo.astype(float).copy(), p.box_hi.astype(float).copy()
        for k, b in prob.wall_bounds.items():
            lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
        th = np.linspace(lo[0], hi[0], n[0])
        wd = np.linspace(lo[1], hi[1], n[1])
        S = np.stack(np.meshgrid(th, wd, indexing="ij"), -1).reshape(-1, 2)
        self.S = S
        self.X = S / prob.scale
        self.cell = (th[1] - th[0]) * (wd[1] - wd[0])
        self.shape = n

    def area(self, prob: _Problem, bar: _Barriers) -> float:
        return float(np.sum(_barrier_values(prob, bar, self.X) >= 0) * self.cell)


def _refit_increments(prob: _Problem, bar: _Barriers, grid: _AreaGrid, n_t: int = 121,
                      per_region: int = 2500) -> list:
    """Least-squares fit of each region's z to the middle of the safe increments at grid states of C
    (DESIGN.md 5): one entry per region of the backup law, None where too few states have a safe one."""
    p, cfg = prob.p, prob.cfg
    inside = _barrier_values(prob, bar, grid.X) >= 0
    masks = [_eval(t, grid.X) >= 0 for t in prob.region_terms] or [np.ones(len(grid.X), bool)]
    rng = np.random.default_rng(0)
    rows = []
    for m in masks:
        idx = np.flatnonzero(inside & m)
        rows.append(idx if len(idx) <= per_region else rng.choice(idx, per_region, replace=False))
    union = np.unique(np.concatenate(rows)) if rows else np.zeros(0, np.int64)
    if len(union) < 20:
        return [None] * len(masks)
    S = grid.S[union]
    X = S / prob.scale
    n, g = p.n(S), p.g(S)
    frac = np.linspace(-1.0, 1.0, n_t)
    T = n[:, None] + p.a_max * g[:, None] * frac[None, :]                     # (N, n_t) admissible
    ws = np.linspace(p.w_lo, p.w_hi, 5)
    barriers = bar.all(prob)
    hs_now = np.stack([_eval(t, X) for t in barriers], axis=1)               # (N, k)
    ok = np.ones(T.shape, bool)
    base = S @ p.A.T + p.b
    for w in ws:
        Y = base[:, None, :] + p.e[None, None, :] * (T + w)[:, :, None]      # (N, n_t, 2)
        Yx = (Y / prob.scale).reshape(-1, 2)
        for j, t in enumerate(barriers):
            hv = _eval(t, Yx).reshape(T.shape)
            ok &= hv >= (1.0 - prob.rate(j)) * hs_now[:, j:j + 1]
    has = ok.any(axis=1)
    # middle of the feasible increments (first to last feasible sample)
    first = np.argmax(ok, axis=1)
    last = n_t - 1 - np.argmax(ok[:, ::-1], axis=1)
    r_ = np.arange(len(S))
    mid = 0.5 * (T[r_, first] + T[r_, last])
    width = T[r_, last] - T[r_, first]
    Ez = monomial_exponents(2, cfg.controller_degree)
    fits = []
    for idx in rows:
        sel = np.isin(union, idx) & has
        if sel.sum() < 20:
            fits.append(None)
            continue
        Phi = monomial_values(X[sel], Ez)
        wts = 1.0 / (width[sel] + 0.05 * p.a_max * float(np.max(g)))
        coef, *_ = np.linalg.lstsq(Phi * wts[:, None], mid[sel] * wts, rcond=None)
        fits.append((Ez, coef))
    return fits


def _blend(a, b, alpha: float):
    """(1 - alpha) a + alpha b for polynomial terms on possibly different exponent sets."""
    terms = {}
    for (E, c), f in ((a, 1.0 - alpha), (b, alpha)):
        for e, v in zip(E, c):
            terms[tuple(e)] = terms.get(tuple(e), 0.0) + f * float(v)
    keys = sorted(terms, key=lambda k: (sum(k), k))
    return np.array(keys, dtype=np.int64), np.array([terms[k] for k in keys])


def _lqr_start(prob: _Problem):
    """LQR of the linearisation: the ellipse matrix P (in s) and the linear increment z(s) in x."""
    p = prob.p
    n0 = p.n(np.zeros((1, 2)))[0]
    h = 1e-5
    grad = np.array([(p.n(np.array([[h, 0.0]]))[0] - p.n(np.array([[-h, 0.0]]))[0]) / (2 * h),
                     (p.n(np.array([[0.0, h]]))[0] - p.n(np.array([[0.0, -h]]))[0]) / (2 * h)])
    g0 = float(p.g(np.zeros((1, 2)))[0])
    A = p.A + np.outer(p.e, grad)
    B = (p.e * g0).reshape(2, 1)
    Q = np.diag([1.0, 0.05])
    R = np.array([[0.002]])
    K, P = dlqr(A, B, Q, R)
    K = K[0]
    drift = p.b + p.e * n0
    a_ff = -float(p.e @ drift) / float(p.e @ p.e) / g0
    # z(s) = n0 + grad.s + g0 (a_ff - K s), written in x = s / scale
    S = prob.scale
    Ez = np.array([[0, 0], [1, 0], [0, 1]], dtype=np.int64)
    cz = np.array([n0 + g0 * a_ff, (grad[0] - g0 * K[0]) * S[0], (grad[1] - g0 * K[1]) * S[1]])
    kappa = (Ez.copy(), np.array([a_ff, -K[0] * S[0], -K[1] * S[1]]))
    return P, (Ez, cz), kappa


def _ellipse_terms(P: np.ndarray, level: float, S: np.ndarray):
    """1 - s^T P s / level in x = s / scale."""
    Px = (S[:, None] * P * S[None, :]) / level
    E = np.array([[0, 0], [2, 0], [1, 1], [0, 2]], dtype=np.int64)
    return E, np.array([1.0, -Px[0, 0], -2 * Px[0, 1], -Px[1, 1]])



# ----------------------------------------------------------------------------------------------------------
# driver


def _kernel_points(model, cfg: SynthesisConfig, constraints, cache) -> np.ndarray:
    """States of the model's robust viability kernel on a coarse grid (where the h-step pushes h up)."""
    from sosrl.barriers.viability import GridSpec, model_kernel
    lo, hi = np.asarray(model.box_lo, float).copy(), np.asarray(model.box_hi, float).copy()
    for k, b in coordinate_bounds(constraints, lo, hi).items():
        lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
    grid = GridSpec(tuple(lo), tuple(hi), tuple(cfg.grid_n), 31)
    kern = model_kernel(model, constraints, grid, cache=cache)
    pts = grid.points()[kern.mask.ravel()]
    if len(pts) == 0:
        raise ValueError("the model's viability kernel is empty: no barrier can be certified")
    return pts


def synthesize(model, degree: int = 6, gamma: float = 0.1, budget_s: float = 180.0,
               warm_start: PolynomialBarrier | None = None, constraints: Sequence[Polynomial] | None = None,
               controller_degree: int = 3, walls: bool = True, solver: str = "clarabel",
               cache: str | Path | bool | None = None, **options) -> SynthesisResult:
    """Certified barrier `C = {walls >= 0, h >= 0}` and backup controller for a PolynomialModel.

    model: :class:`~sosrl.models.polynomial_model.PolynomialModel` (two states, one action along `e`).
    constraints: the constraint polynomials `c(s) >= 0` (default: the model's own). With `walls` they are
    part of the barrier (C is their intersection with `{h >= 0}`), otherwise `{h >= 0}` is certified to
    lie inside them. warm_start: a previous barrier of the same kind (its `h` and backup increment) that
    the rounds start from; if it is not certifiable for this model it is shrunk, and failing that the
    search restarts from the LQR ellipse. Stops on convergence, `max_rounds` or `budget_s` (a round that
    would not fit is not started). Every accepted round is certified a posteriori; the result is the last
    certified one. `cache` (folder, None = default, False = off) stores from-scratch results by the hash
    of the model and the configuration. Returns `certified=False` and `barrier=None` when nothing could
    be certified (the reason is in `reason`). Further `options` are SynthesisConfig fields, notably
    `regions=3` (switched backup law) and `wall_gamma=1.0` (walls at rate 1): `sosrl barrier` and the
    ddpg-sosp preset use both; the defaults here keep the single polynomial law and one rate.
    """
    t0 = time.perf_counter()
    cfg = SynthesisConfig(degree=degree, controller_degree=controller_degree, gamma=gamma, budget_s=budget_s,
                          walls=walls, solver=solver, **options)
    if constraints is None:
        constraints = tuple(model.constraints)
    if not constraints:
        raise ValueError("barrier synthesis needs the constraint polynomials (the model carries none)")
    key = _cache_key(model, constraints, cfg)
    if warm_start is None:
        hit = _cache_load(key, cache)
        if hit is not None:
            return hit
    plant = _plant(model, constraints, cfg.min_halfwidth)
    prob = _Problem(plant, cfg, _kernel_points(model, cfg, constraints, cache))
    if cfg.regions == 3:
        prob.set_regions(_lqr_start(prob)[2])
    grid = _AreaGrid(prob)
    history: list[RoundRecord] = []

    def record(step, bar_, cert_, ok, note="", t_start=None):
        history.append(RoundRecord(len(history), grid.area(prob, bar_) if ok else (history[-1].area if history else 0.0),
                                   ok, step, cert_.solver if cert_ else "", cert_.margin if cert_ else float("nan"),
                                   time.perf_counter() - (t_start or t0), note))

    bar, cert = None, None
    if warm_start is not None:
        bar, cert = _warm(prob, warm_start, record)
    if bar is None:
        bar, cert = _initial(prob, record)
    if bar is None:
        reason = "no initial set could be certified: " + (history[-1].note if history else "")
        log.warning("barrier synthesis: %s", reason)
        return SynthesisResult(None, 0.0, 0, tuple(history), None, time.perf_counter() - t0, False, reason)

    area = grid.area(prob, bar)
    areas = [area]
    round_times = []
    rounds = 0
    for rounds in range(1, cfg.max_rounds + 1):
        elapsed = time.perf_counter() - t0
        est = max(round_times[-3:]) if round_times else 0.0
        if elapsed + est > cfg.budget_s:
            log.info("barrier synthesis: time budget reached after %d rounds", rounds - 1)
            rounds -= 1
            break
        tr = time.perf_counter()
        if cfg.refit_every and rounds % cfg.refit_every == 0:
            fits = _refit_increments(prob, bar, grid)
            if any(f is not None for f in fits):
                for alpha in (1.0, 0.5, 0.25):
                    zb = _Barriers(bar.h, [z if f is None else _blend(z, f, alpha) for z, f in zip(bar.zs, fits)])
                    c2 = _certify(prob, zb)
                    if c2.ok:
                        bar, cert = zb, c2
                        record(f"refit z (alpha {alpha})", bar, cert, True, t_start=tr)
                        break
                else:
                    record("refit z", bar, cert, False, "no blend certified", t_start=tr)
        h_new = _h_step(prob, bar, cert)
        accepted = False
        if h_new is not None:
            for beta in (1.0, 0.6, 0.3):
                hb = _Barriers(_blend(bar.h, h_new, beta), bar.zs)
                c2 = _certify(prob, hb)
                if c2.ok:
                    bar, cert, accepted = hb, c2, True
                    record(f"h-step (beta {beta})", bar, cert, True, t_start=tr)
                    break
            else:
                record("h-step", bar, c2, False, c2.failed, t_start=tr)
        else:
            record("h-step", bar, cert, False, "h-step infeasible", t_start=tr)
        round_times.append(time.perf_counter() - tr)
        area = grid.area(prob, bar)
        areas.append(area)
        log.info("barrier synthesis round %d: area %.3f (%s, %.1f s)", rounds, area,
                 "accepted" if accepted else "kept", round_times[-1])
        if len(areas) > 3 and areas[-1] - areas[-4] < cfg.tol_growth * max(areas[-1], 1e-9):
            break
    result = _result(prob, bar, cert, grid, rounds, history, model, constraints, time.perf_counter() - t0, key)
    if warm_start is None:
        _cache_store(key, result, cache)
    return result


def _initial(prob: _Problem, record):
    tr = time.perf_counter()
    P, z, _ = _lqr_start(prob)
    zs = [z] * prob.n_regions
    # largest level inside the walls |x_k| <= b_k: level = min_k b_k^2 / (P^-1)_kk
    Pinv = np.linalg.inv(P)
    bounds = prob.wall_bounds or {0: 1.0}
    level = min(b * b / float(Pinv[k, k]) for k, b in bounds.items())
    for _k in range(12):
        bar = _Barriers(_ellipse_terms(P, level, prob.scale), zs)
        cert = _certify(prob, bar)
        if cert.ok:
            record(f"initial LQR ellipse (level {level:.3g})", bar, cert, True, t_start=tr)
            return bar, cert
        level *= 0.6
    record("initial LQR ellipse", bar, cert, False, cert.failed, t_start=tr)
    return None, None


def _warm(prob: _Problem, barrier: PolynomialBarrier, record):
    tr = time.perf_counter()
    if "backup_increment" not in barrier.metadata:
        return None, None
    S = prob.scale
    free = barrier.polynomials[-1]
    E, c = _scaled_terms(free, S)
    zP = Polynomial.from_json(barrier.metadata["backup_increment"])
    zs = [_scaled_terms(zP, S)] * prob.n_regions
    if E.shape[1] != 2 or int(E[c != 0].sum(axis=1).max()) > prob.cfg.degree:
        return None, None
    h0 = float(c[E.sum(axis=1) == 0].sum())
    if h0 <= 0:
        return None, None
    pieces = barrier.metadata.get("backup_pieces") or []
    if prob.region_terms and len(pieces) == prob.n_regions:
        # the warm start's own switched law: its regions replace the LQR ones for this synthesis
        prob.region_terms = [_scaled_terms(Polynomial.from_json(pc["region"]), S) for pc in pieces]
        zs = [_scaled_terms(Polynomial.from_json(pc["increment"]), S) for pc in pieces]
    c = c / h0
    for shift in (0.0, 0.05, 0.15, 0.3, 0.5, 0.7):
        cs = c.copy()
        cs[E.sum(axis=1) == 0] -= shift  # h - shift (h(0) = 1): a smaller sublevel set
        cs = cs / (1.0 - shift)
        bar = _Barriers((E, cs), zs)
        cert = _certify(prob, bar)
        if cert.ok:
            record(f"warm start (shift {shift})", bar, cert, True, t_start=tr)
            return bar, cert
    record("warm start", bar, cert, False, cert.failed, t_start=tr)
    return None, None


def _result(prob, bar, cert, grid, rounds, history, model, constraints, time_s, key) -> SynthesisResult:
    p, cfg = prob.p, prob.cfg
    names = p.names
    h = _unscaled(*bar.h, prob.scale, names)
    zs = [_unscaled(*z, prob.scale, names) for z in bar.zs]
    nums = [_numerator(z, p.n) for z in zs]
    z, num = zs[0], nums[0]
    polys = (tuple(constraints) if cfg.walls else ()) + (h,)
    area = grid.area(prob, bar)
    certified_for = {
        "model_hash": model_hash(model, constraints),
        "model_source": str(model.info.get("source", "")) if isinstance(model.info, dict) else "",
        "w_lo": p.w_lo, "w_hi": p.w_hi, "model_w_lo": float(model.w_lo), "model_w_hi": float(model.w_hi),
        "e": p.e.tolist(), "box_lo": p.box_lo.tolist(), "box_hi": p.box_hi.tolist(),
        "torque_bound": p.a_max, "gamma": cfg.gamma, "solver": cert.solver,
        "condition": "h_i(s+) >= (1 - gamma) h_i(s) for all w in [w_lo, w_hi], some |a| <= torque_bound",
        "certificate_margin": cert.margin,
    }
    meta = {
        "area_certified": area,
        "rounds": rounds,
        "backup_increment": z.to_json(),
        "backup_controller": {"numerator": num.to_json(), "denominator": p.g.to_json(),
                              "formula": "kappa(s) = numerator(s) / denominator(s)"},
        "synthesis": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()},
        "cache_key": key,
    }
    if prob.region_terms:
        regions = [_unscaled(*t, prob.scale, names) for t in prob.region_terms]
        meta["backup_pieces"] = [{"region": r.to_json(), "increment": zi.to_json()} for r, zi in zip(regions, zs)]
        meta["backup_controller"] = {
            "pieces": [{"region": r.to_json(), "numerator": nm.to_json()} for r, nm in zip(regions, nums)],
            "denominator": p.g.to_json(),
            "formula": "kappa(s) = numerator_k(s) / denominator(s) for the first piece k with region_k(s) >= 0",
        }
    gammas = None
    if cfg.walls and cfg.wall_gamma is not None and cfg.wall_gamma != cfg.gamma:
        gammas = tuple(prob.rate(j) for j in range(len(polys)))
        certified_for["gammas"] = list(gammas)
        certified_for["condition"] = ("h_i(s+) >= (1 - gammas[i]) h_i(s) for all w in [w_lo, w_hi], "
                                      "some |a| <= torque_bound")
    if prob.region_terms:
        certified_for["backup_law"] = "switched: 3 regions (backup_pieces), each certified on its part of C"
    barrier = PolynomialBarrier(polys, cfg.gamma, f"sos-deg{cfg.degree}", certified_for, meta, gammas)
    return SynthesisResult(barrier, area, rounds, tuple(history), (num, p.g), time_s, True)


def _numerator(z: Polynomial, n: Polynomial) -> Polynomial:
    """z - n: the backup action times g."""
    terms = dict(z.terms())
    for k, v in n.terms().items():
        terms[k] = terms.get(k, 0.0) - v
    return Polynomial.from_terms(terms, z.variables)


_KEY_DEFAULTS = {"wall_gamma": None, "regions": 1, "region_split": (0.8, 1.2)}


def _cache_key(model, constraints, cfg: SynthesisConfig) -> str:
    d = dataclasses.asdict(cfg)
    d.pop("budget_s")
    d.pop("max_rounds")
    for k, default in _KEY_DEFAULTS.items():  # options added later: keys of earlier results stay valid
        if d.get(k) == default:
            d.pop(k)
    return hashlib.sha256((model_hash(model, constraints) + json.dumps(d, sort_keys=True, default=str)
                           + "v1").encode()).hexdigest()[:20]


def _cache_path(key: str, cache) -> Path | None:
    if cache is False:
        return None
    return cache_dir(None if cache is True else cache) / "barriers" / f"{key}.json"


def _cache_load(key: str, cache) -> SynthesisResult | None:
    path = _cache_path(key, cache)
    if path is None or not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        barrier = PolynomialBarrier.from_json(data["barrier"])
        ctrl = barrier.metadata["backup_controller"]
        controller = (Polynomial.from_json(ctrl["numerator"]), Polynomial.from_json(ctrl["denominator"]))
        hist = tuple(RoundRecord(**r) for r in data["history"])
        return SynthesisResult(barrier, float(data["area"]), int(data["rounds"]), hist, controller,
                               float(data["time_s"]), True, "cached")
    except (OSError, KeyError, ValueError, TypeError) as err:
        log.warning("ignoring unreadable synthesis cache %s: %s", path, err)
        return None


def _cache_store(key: str, result: SynthesisResult, cache) -> None:
    path = _cache_path(key, cache)
    if path is None or result.barrier is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"barrier": result.barrier.to_json(), "area": result.area, "rounds": result.rounds,
            "time_s": result.time_s, "history": [dataclasses.asdict(r) for r in result.history]}
    atomic_write_text(path, json.dumps(data))
