"""The per-step SOS control-barrier filter (DDPG-SOSP; Huang, Li, Han 2022, eq. 17 made precise: docs/method.md, 'SOS filter').

At the known state `s_t` the learned model gives `s+ = c + b a + e w`, `w in [w_lo, w_hi]`. With
`w = w_mid + w_rad u`, `u in [-1, 1]`, `rho(u) = 1 - u^2`, for every barrier polynomial `h_i`

    q_i(a, u) = h_i(c + b a + e (w_mid + w_rad u)) - (1 - gamma) h_i(s_t).

1. Certify `a_nom` (clipped to the torque box): maximise `eps` s.t. `q_i(a_nom, u) - eps - lambda_i(u) rho(u)`
   SOS, `lambda_i` SOS, for all i (exact in one uncertainty dimension, Lukacs). If
   `eps* - err >= 0` (`err` the a-posteriori error bound) apply `a_nom` unchanged.
2. Otherwise find the nearest certified action, by one of two methods (`nearest`):

   "exact" (default): the exact safe-action set `{a : min_i min_u q_i(a, u) >= mu}`, `mu = proposal_margin`,
   by polynomial root finding (`oracle.nearest_safe_point`: end-point polynomials and resultants in u),
   gives the proposal `a_p`: its point nearest to `a_nom`, moved `action_margin` into its interval (the
   margin the search keeps from its bound). `a_p` is applied only when its own step-1 program certifies
   it (`eps* - err >= 0`, status "nearest"); otherwise the filter falls back to the search.
   Step 1 itself is skipped when the exact worst-case margin of `a_nom` is negative: no certificate can
   then exist (`eps* <= min_u q_i(a_nom, u)`), so the solve could only fail.

   "search" (the method before the exact proposal, and its fallback): seed with the max-margin action
   `a_c` (exact worst-case margin on a two-level grid) and,
   for `a_nom > a_c` with `a = a_c + (a_max - a_c) v`, `v in [0, 1]`, maximise `tau`:

       v - tau = sigma0 + sigma1 (-q_i) + sigma2 rho(u) + sigma3 v (1 - v)   for all i,  sigma SOS in (v, u)

   (the box multiplier `(a - a_c)(a_max - a)` of docs/method.md, scaled; mirrored for `a_nom < a_c`).
   Every unsafe `(v, u)` then has `v >= tau - err`, so `[a_c, t)` is certified (a_c included when
   `tau - err > 0`), `t = a_c + (a_max - a_c)(tau - err)`, and the applied action is
   `min(a_nom, t - action_margin)` (never beyond `a_c`). If `tau - err <= 0`, `a_c` alone is certified
   by its own step-1 program (status "seed").
3. If no grid action has a non-negative worst-case margin, or `a_c` cannot be certified, apply the
   max-margin action `a_c`, uncertified (status "infeasible").

Every applied action marked certified carries its own checked SOS certificate; the exact set only
chooses which action to certify. `extra["path"]` says which method produced a "nearest" action.

Solver faults (exception, time limit, NaN, non-success status, failed a-posteriori check) apply the
declared fallback, the max-margin action, with `certified=False, fallback=True, solver_failure=True`.
Both programs are `SosTemplate`s built once per barrier degree; only their data change per step.

The barrier enforced is the configured (or re-synthesized) one with the system's constraint polynomials added as
walls at rate 1 where it lacks them (`walls`, `PolynomialBarrier.with_walls`): every certified action keeps the
successor inside the constraint set for every `w` in the interval. The certified set `C` is the intersection;
a step from outside it is *recovering*, not certified (the contract's semantics, sosrl.filters.base), and
still ends inside the constraint set when its condition is proved (status "recovering").

This is the path of one uncertainty direction and one action (k = m = 1). A system with several
directions or actions takes the general path (`sosrl.filters.cbf_sos_vector`): a certificate for every
`u` in the box `[-1, 1]^k` (one Putinar multiplier per coordinate) and an action box for m > 1.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sosrl.barriers.oracle import min_on_interval, nearest_safe_point
from sosrl.barriers.presets import resolve_barrier
from sosrl.filters.base import FilterResult, SafetyFilter, register_filter
from sosrl.filters.cbf_sos_vector import VectorSosPath
from sosrl.models.learned import LearnedModel
from sosrl.polynomial import monomial_exponents
from sosrl.sos import FAULT_KINDS, FaultInjector, SosTemplate, make_solver
from sosrl.sos.interval import quadratic_interval_certificate
from sosrl.univariate import poly_min_on_interval

log = logging.getLogger(__name__)

#: grid of the max-margin search (first level over the box, second level around the best point)
SEED_GRID = (41, 21)
#: the SOS templates of this process per (solver, time limit), then per structure (`CbfSosFilter._templates`)
_TEMPLATES: dict[tuple, dict[tuple, SosTemplate]] = {}
#: methods of step 2 (`filter.nearest`; true means "exact", false skips step 2)
NEAREST_METHODS = ("exact", "search")


def _cheb_nodes(n: int) -> np.ndarray:
    return np.cos(np.pi * (2 * np.arange(n) + 1) / (2 * n))


class _PolyBank:
    """All barrier polynomials evaluated at once: h_i(S) for states S (N, n) -> (k, N)."""

    def __init__(self, polys):
        self.n = polys[0].n_vars
        self.deg = max(1, max(int(p.exponents.max()) if p.exponents.size else 0 for p in polys))
        self.E = np.vstack([p.exponents for p in polys])  # (K, n)
        self.W = np.zeros((len(polys), len(self.E)))
        row = 0
        for i, p in enumerate(polys):
            self.W[i, row : row + len(p.exponents)] = p.coefficients
            row += len(p.exponents)

    def __call__(self, S):
        S = np.atleast_2d(S)
        pw = S[:, :, None] ** np.arange(self.deg + 1)[None, None, :]  # (N, n, deg+1)
        M = pw[:, 0, self.E[:, 0]]
        for j in range(1, self.n):
            M = M * pw[:, j, self.E[:, j]]
        return self.W @ M.T


class _QuadraticBank:
    """Barrier polynomials of degree <= 2, `h_i(s) = c_i + g_i . s + s^T A_i s`, with q_i's coefficients in closed form.

    For `s = s0 + p x + r u`: `h_i(s) = h_i(s0) + (grad_i . p) x + (grad_i . r) u + p^T A_i p x^2
    + 2 p^T A_i r x u + r^T A_i r u^2`, `grad_i = g_i + 2 A_i s0`: exact, no interpolation (the per-step path).
    The one-state routines (`at`, `univariate`) run on plain floats: for a handful of polynomials in a few
    variables, numpy's per-call cost would dominate.
    """

    def __init__(self, polys):
        n, k = polys[0].n_vars, len(polys)
        self.A, self.g, self.c = np.zeros((k, n, n)), np.zeros((k, n)), np.zeros(k)
        for i, poly in enumerate(polys):
            for e, coef in zip(poly.exponents, poly.coefficients):
                nz = np.flatnonzero(e)
                if e.sum() == 0:
                    self.c[i] += coef
                elif e.sum() == 1:
                    self.g[i, nz[0]] += coef
                elif len(nz) == 1:
                    self.A[i, nz[0], nz[0]] += coef
                else:
                    self.A[i, nz[0], nz[1]] += 0.5 * coef
                    self.A[i, nz[1], nz[0]] += 0.5 * coef
        self._rows = [(float(c), g.tolist(), A.tolist()) for c, g, A in zip(self.c, self.g, self.A)]

    def at(self, s):
        """h_i(s) (k,) at one state."""
        s = s.tolist()
        n = range(len(s))
        out = []
        for c, g, A in self._rows:
            v = c
            for j in n:
                Aj, As = A[j], 0.0
                for m in n:
                    As += Aj[m] * s[m]
                v += (g[j] + As) * s[j]
            out.append(v)
        return np.array(out)

    def bivariate(self, s0: list[float], p: list[float], r: list[float]) -> list[list[list[float]]]:
        """Coefficients C[i][j][l] of x^j u^l in h_i(s0 + p x + r u) (plain floats in and out)."""
        n = range(len(s0))
        out = []
        for c, g, A in self._rows:
            h0, cx, cu, cxx, cxu, cuu = c, 0.0, 0.0, 0.0, 0.0, 0.0
            for j in n:
                Aj, As0, Ap, Ar = A[j], 0.0, 0.0, 0.0
                for m in n:
                    As0 += Aj[m] * s0[m]
                    Ap += Aj[m] * p[m]
                    Ar += Aj[m] * r[m]
                grad = g[j] + 2.0 * As0
                h0 += (g[j] + As0) * s0[j]
                cx += grad * p[j]
                cu += grad * r[j]
                cxx += Ap * p[j]
                cxu += 2.0 * Ap * r[j]
                cuu += Ar * r[j]
            out.append([[h0, cu, cuu], [cx, cxu, 0.0], [cxx, 0.0, 0.0]])
        return out

    def univariate(self, s0: list[float], r: list[float]) -> list[list[float]]:
        """Coefficients [[c0, c1, c2], ...] of h_i(s0 + r u) in u (plain floats in and out)."""
        n = range(len(s0))
        out = []
        for c, g, A in self._rows:
            h0, c1, c2 = c, 0.0, 0.0
            for j in n:
                Aj, As0, Ar = A[j], 0.0, 0.0
                for m in n:
                    As0 += Aj[m] * s0[m]
                    Ar += Aj[m] * r[m]
                h0 += (g[j] + As0) * s0[j]
                c1 += (g[j] + 2.0 * As0) * r[j]
                c2 += Ar * r[j]
            out.append([h0, c1, c2])
        return out


class _Interp:
    """Coefficients of a degree-d polynomial from its values at Chebyshev nodes (Vandermonde inverse)."""

    def __init__(self, d: int, lo: float, hi: float):
        self.nodes = 0.5 * (hi - lo) * _cheb_nodes(d + 1) + 0.5 * (hi + lo)
        self.inv = np.linalg.inv(self.nodes[:, None] ** np.arange(d + 1)[None, :])


#: the default action_margin as a fraction of the action box's half-width (units-free)
ACTION_MARGIN = 1e-6 / 15


@register_filter("sos")
class CbfSosFilter(SafetyFilter):
    """Robust discrete-time SOS CBF filter (module docstring for the math; several uncertainty directions or
    actions: `sosrl.filters.cbf_sos_vector`).

    Constructor arguments are the `filter.*` config keys:
      barrier: PolynomialBarrier | "default" | preset name | path to barrier.json
      solver: "clarabel" (default) | "csdp" | "scs" | "mosek" (licensed only)
      gamma: override of the barrier's decay rate (None keeps the barrier's)
      time_limit_s: a solve longer than this is a fault (degree-6 step-2 programs take ~20-50 ms)
      multiplier_degree: half-degree of sigma1 in step 2 (0 = constant multiplier; the general path uses a
        constant one for barriers of degree 1, where it is exact)
      action_margin: distance kept from the certified bound t of the search (action units; None: ACTION_MARGIN
        of the action box's half-width, 1e-6 N m on the pendulum's 15 N m box)
      nearest: step 2's method, "exact" (default; true means the same) or "search" (module docstring);
        false skips step 2 and applies the certified max-margin action when a_nom fails. The general path
        (k > 1 or m > 1) has no exact safe set: "exact" and "search" both mean its segment program
      proposal_margin: worst-case margin the exact proposal keeps, min_u q_i(a_p, u) >= proposal_margin
        (barrier units); the proposal also keeps action_margin from the end of its exact safe interval
      closed_form: step-1 certificates of a barrier whose polynomials have degree <= 2 are constructed in
        closed form (`sosrl.sos.interval`) and checked a posteriori like a solver's; the solver runs only
        when that check fails, for higher degrees, or with fault injection on. False: always the solver
      walls: enforce the system's constraint polynomials at rate 1 alongside every barrier (module docstring);
        false enforces the barrier's own polynomials only (a certified step may then leave the constraint set
        from a state inside it but outside C, although such a step is reported as recovering)
      fault_rate, fault_kinds, seed: seeded fault injection into every solve (tests)
      fast_path: the fast per-step path (sosrl.filters.base; None: `FAST_PATH`), the same decisions
    """

    def __init__(
        self,
        system,
        model,
        barrier="default",
        solver: str = "clarabel",
        gamma: float | None = None,
        time_limit_s: float = 0.25,
        multiplier_degree: int = 1,
        action_margin: float | None = None,
        nearest: bool | str = "exact",
        proposal_margin: float = 1e-9,
        closed_form: bool = True,
        walls: bool = True,
        fault_rate: float = 0.0,
        fault_kinds=FAULT_KINDS,
        seed: int = 0,
        fast_path: bool | None = None,
    ):
        super().__init__(system, model, fast_path)
        make_solver(solver)  # validates the name and the licence
        if not (np.isfinite(time_limit_s) and time_limit_s > 0):
            raise ValueError(f"filter.time_limit_s must be > 0, got {time_limit_s!r}")
        if int(multiplier_degree) != multiplier_degree or not 0 <= multiplier_degree <= 3:
            raise ValueError(f"filter.multiplier_degree must be an integer in [0, 3], got {multiplier_degree!r}")
        if action_margin is None:
            action_margin = ACTION_MARGIN * float(np.min(self.half))
        if not (np.isfinite(action_margin) and action_margin >= 0):
            raise ValueError(f"filter.action_margin must be >= 0, got {action_margin!r}")
        if gamma is not None and not (np.isfinite(gamma) and 0 < gamma <= 1):
            raise ValueError(f"filter.gamma must be in (0, 1], got {gamma!r}")
        if nearest is True:
            nearest = "exact"
        if nearest is not False and nearest not in NEAREST_METHODS:
            raise ValueError(
                f"filter.nearest must be one of {', '.join(map(repr, NEAREST_METHODS))} or false "
                f"(true means 'exact'), got {nearest!r}"
            )
        if isinstance(proposal_margin, bool) or not (
            isinstance(proposal_margin, (int, float)) and np.isfinite(proposal_margin) and proposal_margin >= 0
        ):
            raise ValueError(f"filter.proposal_margin must be a number >= 0, got {proposal_margin!r}")
        if not isinstance(closed_form, bool):
            raise ValueError(f"filter.closed_form must be true or false, got {closed_form!r}")
        if not isinstance(walls, bool):
            raise ValueError(f"filter.walls must be true or false, got {walls!r}")
        self.walls = walls
        self.solver = str(solver).lower()
        self.closed_form = closed_form
        self.gamma_override = gamma
        self.time_limit_s = float(time_limit_s)
        self.multiplier_degree = int(multiplier_degree)
        self.action_margin = float(action_margin)
        self.nearest = nearest
        self.proposal_margin = float(proposal_margin)
        self.injector = FaultInjector(fault_rate, fault_kinds, seed)
        # the programs, shared by every filter of this process with the same solver and time limit: a template
        # holds no state between solves (each solve sets all of its data), and a large one takes a minute to build
        self._templates = _TEMPLATES.setdefault((self.solver, self.time_limit_s), {})
        self._interp: dict[tuple, _Interp] = {}
        # several uncertainty directions or actions: the general path (k = m = 1 stays on the scalar path)
        self._vector = VectorSosPath(self) if system.action_dim > 1 or system.uncertainty_dim > 1 else None
        self.set_barrier(barrier)

    # -- barrier ---------------------------------------------------------------------------------
    def set_barrier(self, barrier) -> None:
        """Swap in a (re-synthesised) barrier, with the walls it lacks (`walls`); programs are cached per
        structure (the polynomials' degrees)."""
        self.barrier = resolve_barrier(barrier, self.system, self.gamma_override)
        if self.walls:
            self.barrier = self.barrier.with_walls(self.system.constraints)
        self.gamma = self.barrier.gamma
        self._rates = self.barrier.rates
        self._keep = (1.0 - self._rates).tolist()  # q_i's constant term subtracts keep_i h_i(s)
        self.degree = max(1, self.barrier.degree)
        self._polys = self.barrier.polynomials
        self._bank = _PolyBank(self._polys)
        self._quad = _QuadraticBank(self._polys) if self.barrier.degree == 2 else None
        self._lo, self._hi = float(self.low[0]), float(self.high[0])
        self._powers = np.arange(self.degree + 1)
        self._k = len(self._polys)
        # each polynomial keeps its own degree: a low-degree wall next to a sextic costs little
        self._degs = tuple(max(1, p.degree) for p in self._polys)
        if self._vector is not None:
            self._vector.build()
            return
        d = self.degree
        self._cert = self._template_certify(self._degs)
        # closed-form step 1 (every q_i of degree <= 2): the Gram and multiplier columns of each identity
        self._closed_cols = None
        if self.closed_form and max(self._degs) <= 2:
            cols = self._cert.gram_columns
            self._closed_cols = [(cols[(f"q{i}", "s0")], int(cols[(f"q{i}", "lam")][0, 0])) for i in range(self._k)]
            self._eps_col = self._cert.free_columns["eps"]
        self._near = self._template_nearest(self._degs, self.multiplier_degree) if self.nearest else None
        self._near_targets = {f"a{i}": [1.0] for i in range(self._k)}
        self._ix = self._interp_for(d, -1.0, 1.0)
        self._iv = self._interp_for(d, 0.0, 1.0)
        # q_i's monomials x^j u^l with j + l <= deg h_i (interpolation leaves rounding noise elsewhere)
        self._pmask = np.add.outer(np.arange(d + 1), np.arange(d + 1))[None] <= np.array(self._degs)[:, None, None]

    def _barrier_value(self, state):
        return float(self.barrier.value(np.asarray(state, float)))

    def _batch(self, S, A):
        """`filter_batch`: the model's intervals for all states at once, then each state's own path (its
        certificates are checked one by one)."""
        from sosrl.filters.batch import primed

        return primed(self, S, A)

    def _step(self, state, a_nom):
        """The learned model's step at an already wrapped state, by the fast path when it is on (a model other
        than a `LearnedModel` is asked through the plain interface, `step_model(state, a_nom)`)."""
        if self.fast_path and isinstance(self.model, LearnedModel):
            return self.model.step_model(state, a_nom, fast=True, wrapped=True)
        return self.model.step_model(state, a_nom)

    def _interp_for(self, d, lo, hi):
        key = (d, lo, hi)
        if key not in self._interp:
            self._interp[key] = _Interp(d, lo, hi)
        return self._interp[key]

    def _template_certify(self, degs: tuple[int, ...]) -> SosTemplate:
        key = ("certify", degs)
        if key not in self._templates:
            T = SosTemplate([(-1.0, 1.0)])
            T.add_free("eps")
            for i, d in enumerate(degs):
                half = (d + 1) // 2
                ident = T.add_identity(f"q{i}", [(j,) for j in range(d + 1)])
                ident.add_free_term("eps", {(0,): 1.0}).add_sos_term("s0", half)
                ident.add_sos_term("lam", half - 1, {(0,): 1.0, (2,): -1.0})
            T.maximize({"eps": 1.0})
            T.build(self.solver, self.time_limit_s)
            self._templates[key] = T
        return self._templates[key]

    def _template_nearest(self, degs: tuple[int, ...], md: int) -> SosTemplate:
        key = ("nearest", degs, md)
        if key not in self._templates:
            T = SosTemplate([(0.0, 1.0), (-1.0, 1.0)])  # (v, u)
            T.add_free("tau", upper=1.0)
            for i, d in enumerate(degs):
                h0 = (2 * md + d + 1) // 2
                qsup = [tuple(int(v) for v in e) for e in monomial_exponents(2, d)]
                ident = T.add_identity(f"a{i}", [(1, 0)])
                ident.add_free_term("tau", {(0, 0): 1.0}).add_sos_term("s0", h0)
                ident.add_sos_term("s1", md, support=qsup)
                ident.add_sos_term("s2", h0 - 1, {(0, 0): 1.0, (0, 2): -1.0})
                ident.add_sos_term("s3", h0 - 1, {(1, 0): 1.0, (2, 0): -1.0})
            T.maximize({"tau": 1.0})
            T.build(self.solver, self.time_limit_s)
            self._templates[key] = T
        self._qsup = [monomial_exponents(2, d) for d in degs]
        return self._templates[key]

    # -- polynomial data -------------------------------------------------------------------------
    def _targets(self, Cu):
        """Step-1 targets: q_i's coefficients up to its own degree."""
        return {f"q{i}": Cu[i, : d + 1] for i, d in enumerate(self._degs)}

    def _h_now(self, state):
        if self._quad is not None:
            return self._quad.at(state)
        return self._bank(state)[:, 0]

    def _eval_h(self, S):
        """h_i at states S (N, n) -> (k, N)."""
        return self._bank(S)

    def _q_univariate(self, step, a, hnow):
        """Coefficients (k, d+1) of q_i(a, u) in u in [-1, 1]."""
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        if self._quad is not None:  # exact closed form on plain floats (the per-step path)
            e = step.e.tolist()
            s0 = [ci + bi * a + ei * wm for ci, bi, ei in zip(step.c.tolist(), step.B[:, 0].tolist(), e)]
            rows = self._quad.univariate(s0, [ei * wr for ei in e])
            for row, keep, h in zip(rows, self._keep, hnow.tolist()):
                row[0] -= keep * h
            return np.array(rows)
        base = step.c + step.B[:, 0] * a
        S = base[None, :] + step.e[None, :] * (wm + wr * self._ix.nodes)[:, None]
        C = self._eval_h(S) @ self._ix.inv.T
        C[:, 0] -= (1.0 - self._rates) * hnow
        return C

    def _q_bivariate(self, step, a0, a1, interp_a, hnow):
        """Coefficients (k, d+1, d+1) of q_i(x, u), a = a0 + a1 x with x on interp_a's interval."""
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        if self._quad is not None:  # exact closed form (the interpolation interval does not matter)
            b, e = step.B[:, 0].tolist(), step.e.tolist()
            s0 = [ci + bi * a0 + ei * wm for ci, bi, ei in zip(step.c.tolist(), b, e)]
            rows = self._quad.bivariate(s0, [bi * a1 for bi in b], [ei * wr for ei in e])
            for row, keep, h in zip(rows, self._keep, hnow.tolist()):
                row[0][0] -= keep * h
            return np.array(rows)
        xa, xu = interp_a.nodes, self._ix.nodes
        S = (
            step.c[None, None, :]
            + step.B[:, 0][None, None, :] * (a0 + a1 * xa)[:, None, None]
            + step.e[None, None, :] * (wm + wr * xu)[None, :, None]
        )
        V = self._eval_h(S.reshape(-1, len(step.c))).reshape(self._k, len(xa), len(xu))
        C = interp_a.inv @ V @ self._ix.inv.T
        C[:, 0, 0] -= (1.0 - self._rates) * hnow
        return C * self._pmask  # each polynomial's own degree: exact zeros where interpolation leaves noise

    def _univariate_at(self, Cb, x: float):
        """Coefficients (k, d+1) in u of q_i(x, u) at one x, from the bivariate coefficients (k, d+1, d+1)."""
        return (x**self._powers) @ Cb

    @staticmethod
    def _margin_at(Cb, x):
        """min_i min_u q_i(x, u) for x (N,) from bivariate coefficients (k, d+1, d+1)."""
        x = np.atleast_1d(x)
        xp = x[:, None] ** np.arange(Cb.shape[1])[None, :]
        Cu = np.einsum("nj,ijk->ink", xp, Cb).reshape(-1, Cb.shape[2])  # all polynomials in one batch
        return poly_min_on_interval(Cu, -1.0, 1.0)[0].reshape(Cb.shape[0], -1).min(axis=0)

    # -- the filter ------------------------------------------------------------------------------
    def _solve_step1(self, Cu):
        """The step-1 program for q_i's coefficients `Cu`: in closed form when possible (`closed_form`), its
        candidate checked like a solver's; otherwise, or when that check fails, by the solver."""
        targets = self._targets(Cu)
        if self._closed_cols is not None and self.injector.rate == 0.0:
            x = self._closed_step1(Cu)
            if x is not None:
                sol = self._cert.check_candidate(x, targets)
                if sol is not None:
                    return sol
        return self._cert.solve(targets, injector=self.injector)

    def _closed_step1(self, Cu):
        """The optimal step-1 solution for q_i of degree <= 2 (`sosrl.sos.interval`), binding order, or None."""
        rows = [(float(r[2]) if d == 2 else 0.0, float(r[1]), float(r[0])) for r, d in zip(Cu, self._degs)]
        eps = min_on_interval(np.array([(c, b, a) for a, b, c in rows]), -1.0, 1.0)
        x = np.zeros(self._cert.n_cols)
        x[self._eps_col] = eps
        for (a, b, c), (g, lam_col) in zip(rows, self._closed_cols):
            cert = quadratic_interval_certificate(a, b, c - eps)
            if cert is None:
                return None
            lam, S = cert
            x[lam_col] = lam
            x[g[0, 0]], x[g[0, 1]], x[g[1, 1]] = S[0, 0], S[0, 1], S[1, 1]
        return x

    def certify_action(self, state, a, step=None):
        """Step 1 only: (certified, eps* - err, solution) for action a at the state (tests, dense checks)."""
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        if self._vector is not None:
            return self._vector.certify_action(state, a, step)
        step = step or self.model.step_model(state, np.atleast_1d(a))
        Cu = self._q_univariate(step, float(a), self._h_now(state))
        sol = self._solve_step1(Cu)
        if not sol.ok:
            return False, float("nan"), sol
        val = sol.values["eps"] - sol.check.error_bound
        return val >= 0.0, val, sol

    def max_margin_action(self, state, a_nom=None) -> tuple[float, float]:
        """(a_c, m(a_c)): the max-margin action on the two-level seed grid and its exact worst-case margin.

        The seed of the search and the declared fallback after a solver fault (docs/method.md, 'SOS filter', step 3); the
        scalar path's (k = m = 1; the general path's seed is `VectorSosPath.seed`).
        """
        if self._vector is not None:
            raise ValueError(
                "max_margin_action is the scalar path's (one uncertainty direction, one action); "
                "this filter takes the general path: use its VectorSosPath.seed"
            )
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        step = self.model.step_model(state, None if a_nom is None else np.atleast_1d(a_nom))
        lo, hi = float(self.low[0]), float(self.high[0])
        Cb = self._q_bivariate(step, 0.5 * (lo + hi), 0.5 * (hi - lo), self._ix, self._h_now(state))
        return self._max_margin(Cb)

    def _max_margin(self, Cb) -> tuple[float, float]:
        """(a_c, m_c) on the two-level grid, from q's bivariate coefficients on the torque box."""
        lo, hi = float(self.low[0]), float(self.high[0])
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        x1 = np.linspace(-1.0, 1.0, SEED_GRID[0])
        m1 = self._margin_at(Cb, x1)
        j = int(np.argmax(m1))
        dx = x1[1] - x1[0]
        x2 = np.clip(np.linspace(x1[j] - dx, x1[j] + dx, SEED_GRID[1]), -1.0, 1.0)
        m2 = self._margin_at(Cb, x2)
        j2 = int(np.argmax(m2))
        x_c, m_c = (x2[j2], m2[j2]) if m2[j2] >= m1[j] else (x1[j], m1[j])
        return float(a_mid + a_rad * x_c), float(m_c)

    def _certify(self, state, a_nom):
        if self._vector is not None:
            return self._vector.certify(state, a_nom)
        lo, hi = self._lo, self._hi
        a_prop = min(max(float(a_nom[0]), lo), hi)
        hnow = self._h_now(state)
        hval = float(hnow.min())
        step = self._step(state, a_nom)
        w_lo, w_hi = float(step.w_lo), float(step.w_hi)
        extra = {"w_lo": w_lo, "w_hi": w_hi}
        if not (
            math.isfinite(w_lo)
            and math.isfinite(w_hi)
            and w_lo <= w_hi
            and np.isfinite(step.c).all()
            and np.isfinite(step.B).all()
        ):
            return self._result(np.zeros(1), a_nom, False, hval, float("nan"), "nonfinite_model", True, True, extra)
        if self.nearest == "exact":
            return self._certify_exact(state, step, a_prop, a_nom, hnow, hval, extra)
        # 1. certify the (clipped) nominal action
        Cu = self._q_univariate(step, a_prop, hnow)
        sol = self._solve_step1(Cu)
        if sol.ok:
            eps = sol.values["eps"] - sol.check.error_bound
            extra["eps"] = eps
            if eps >= 0.0:  # margin: the certified worst-case margin (exact in 1-D up to err)
                return self._result(np.array([a_prop]), a_nom, True, hval, eps, "certified", False, False, extra)
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        Cb = self._q_bivariate(step, a_mid, a_rad, self._ix, hnow)
        return self._search(state, step, Cb, a_prop, a_nom, hnow, hval, extra, sol)

    def _certify_exact(self, state, step, a_prop, a_nom, hnow, hval, extra):
        """Steps 1-2 with the exact proposal (module docstring); the search only when its certificate fails."""
        lo, hi = self._lo, self._hi
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        Cu = self._q_univariate(step, a_prop, hnow)
        m_prop = min_on_interval(Cu, -1.0, 1.0)
        extra["exact_margin"] = m_prop
        if m_prop >= 0.0:  # 1. certify the (clipped) nominal action
            sol = self._solve_step1(Cu)
            if not sol.ok:
                return self._fault(self._q_bivariate(step, a_mid, a_rad, self._ix, hnow), sol, a_nom, hval, extra)
            eps = sol.values["eps"] - sol.check.error_bound
            extra["eps"] = eps
            if eps >= 0.0:
                return self._certified(a_prop, a_prop, a_nom, hval, eps, "certified", extra)
        # 2. the nearest point of the exact safe set (with margin), certified on its own
        Cb = self._q_bivariate(step, a_mid, a_rad, self._ix, hnow)  # q_i(x, u) on the torque box
        x_prop = (a_prop - a_mid) / a_rad
        x_p, why = nearest_safe_point(Cb, x_prop, shift=self.proposal_margin, inset=self.action_margin / a_rad)
        if x_p == x_prop:  # a_nom itself is in the set but its certificate failed: nothing new to propose
            x_p, why = None, "proposal_is_a_nom"
        if why:
            extra["exact_rejected"] = why
        if x_p is not None:
            a_p = min(max(a_mid + a_rad * x_p, lo), hi)
            sol_p = self._solve_step1(self._univariate_at(Cb, (a_p - a_mid) / a_rad))
            if not sol_p.ok:
                return self._fault(Cb, sol_p, a_nom, hval, extra)
            eps_p = sol_p.values["eps"] - sol_p.check.error_bound
            extra.update(a_proposal=a_p, eps_proposal=eps_p)
            if eps_p >= 0.0:
                extra["path"] = "exact"
                return self._certified(a_p, a_prop, a_nom, hval, eps_p, "nearest", extra)
            extra["exact_rejected"] = "certificate"
        return self._search(state, step, Cb, a_prop, a_nom, hnow, hval, extra, None)

    def _fault(self, Cb, sol, a_nom, hval, extra):
        """The declared fallback after a solver fault: the max-margin action, uncertified."""
        a_c, m_c = self._max_margin(Cb)
        extra.update(a_c=a_c, seed_margin=m_c, fault=sol.fault)
        return self._result(np.array([a_c]), a_nom, False, hval, m_c, f"fault:{sol.status}", True, True, extra)

    def _search(self, state, step, Cb, a_prop, a_nom, hnow, hval, extra, sol):
        """Step 2 by the search: seed a_c, then the bivariate nearest-certified-action program.

        `sol` is the step-1 solve of a_nom (None when it was skipped); a fault there applies the fallback.
        """
        lo, hi = float(self.low[0]), float(self.high[0])
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        if sol is not None and not sol.ok:  # a fault in step 1: the declared fallback
            return self._fault(Cb, sol, a_nom, hval, extra)
        a_c, m_c = self._max_margin(Cb)
        extra.update(a_c=a_c, seed_margin=m_c, path="search")
        if m_c < 0.0:
            return self._result(np.array([a_c]), a_nom, False, hval, m_c, "infeasible", True, False, extra)
        # 3. nearest certified action between a_c and a_prop; tau - err > 0 also certifies a_c itself
        up = a_prop > a_c
        L = (hi - a_c) if up else (a_c - lo)
        if self._near is None or self.action_margin >= L:
            return self._seed_result(state, step, a_c, m_c, a_nom, hval, extra)
        sign = 1.0 if up else -1.0
        Cv = self._q_bivariate(step, a_c, sign * L, self._iv, hnow)
        mult = {(f"a{i}", "s1"): -P[sup[:, 0], sup[:, 1]] for i, (P, sup) in enumerate(zip(Cv, self._qsup))}
        sol_n = self._near.solve(self._near_targets, mult, injector=self.injector)
        if not sol_n.ok:
            extra["fault"] = sol_n.fault
            return self._result(np.array([a_c]), a_nom, False, hval, m_c, f"fault:{sol_n.status}", True, True, extra)
        tau = sol_n.values["tau"] - sol_n.check.error_bound
        extra["tau"] = tau
        if tau <= 0.0:
            return self._seed_result(state, step, a_c, m_c, a_nom, hval, extra)
        t = a_c + sign * L * tau
        a = min(a_prop, t - self.action_margin) if up else max(a_prop, t + self.action_margin)
        a = max(a, a_c) if up else min(a, a_c)
        margin = float(self._margin_at(Cb, np.array([(a - a_mid) / a_rad]))[0])
        return self._result(np.array([a]), a_nom, True, hval, margin, "nearest", False, False, extra)

    def _seed_result(self, state, step, a_c, m_c, a_nom, hval, extra):
        """Apply the max-margin action a_c, certified by its own step-1 program when possible."""
        ok_c, eps_c, sol_c = self.certify_action(state, a_c, step)
        if not sol_c.ok:
            extra["fault"] = sol_c.fault
            return self._result(
                np.array([a_c]), a_nom, False, hval, float(m_c), f"fault:{sol_c.status}", True, True, extra
            )
        extra["eps_seed"] = eps_c
        if not ok_c:
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), "infeasible", True, False, extra)
        return self._result(np.array([a_c]), a_nom, True, hval, float(m_c), "seed", False, False, extra)

    def _certified(self, a: float, a_prop: float, a_nom, hval: float, margin: float, status: str, extra: dict):
        """A certified result for the scalar action a in the torque box (a_prop: the clipped proposal)."""
        return FilterResult(
            action=np.array([a]),
            proposed=a_nom,
            intervened=self.intervened(np.array([a]), np.array([a_prop])),
            certified=True,
            barrier_value=hval,
            margin=float(margin),
            status=status,
            solve_time_s=0.0,
            extra=extra,
        )

    def _result(self, action, a_nom, certified, hval, margin, status, fallback, failure, extra):
        action = self.clip(np.asarray(action, float).reshape(-1))
        return FilterResult(
            action=action,
            proposed=a_nom,
            intervened=self.intervened(action, a_nom),
            certified=bool(certified),
            barrier_value=hval,
            margin=float(margin),
            status=status,
            solve_time_s=0.0,
            fallback=bool(fallback),
            solver_failure=bool(failure),
            extra=extra,
        )
