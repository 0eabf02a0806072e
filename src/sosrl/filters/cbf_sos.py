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

This is the path of one uncertainty direction and one action (k = m = 1, `ScalarSosPath`). A system with
several directions or actions takes the general path (`sosrl.filters.cbf_sos_vector`): a certificate for every
`u` in the box `[-1, 1]^k` (one Putinar multiplier per coordinate) and an action box for m > 1. Both are paths of
one filter, `CbfSosFilter`, over one certificate core (`sosrl.filters.sos_core.SosCore`: the barrier's
polynomial data, the programs and their check, the status bookkeeping).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sosrl.barriers.oracle import min_on_interval, nearest_safe_point
from sosrl.barriers.presets import resolve_barrier
from sosrl.filters.base import SafetyFilter, register_filter
from sosrl.filters.cbf_sos_vector import VectorSosPath
from sosrl.filters.sos_core import SosCore
from sosrl.filters.sos_scalar import ScalarPolynomials
from sosrl.models.learned import LearnedModel
from sosrl.polynomial import monomial_exponents
from sosrl.sos import FAULT_KINDS, FaultInjector, SosTemplate, make_solver
from sosrl.sos.interval import quadratic_interval_certificate

log = logging.getLogger(__name__)

#: grid of the max-margin search (first level over the box, second level around the best point)
SEED_GRID = (41, 21)
#: methods of step 2 (`filter.nearest`; true means "exact", false skips step 2)
NEAREST_METHODS = ("exact", "search")
#: the default action_margin as a fraction of the action box's half-width (units-free)
ACTION_MARGIN = 1e-6 / 15


def _certify_template(degs: tuple[int, ...]) -> SosTemplate:
    """Step 1's program (unbuilt): maximise eps s.t. q_i - eps - lam_i (1 - u^2) SOS, lam_i SOS, for every i."""
    T = SosTemplate([(-1.0, 1.0)])
    T.add_free("eps")
    for i, d in enumerate(degs):
        half = (d + 1) // 2
        ident = T.add_identity(f"q{i}", [(j,) for j in range(d + 1)])
        ident.add_free_term("eps", {(0,): 1.0}).add_sos_term("s0", half)
        ident.add_sos_term("lam", half - 1, {(0,): 1.0, (2,): -1.0})
    T.maximize({"eps": 1.0})
    return T


def _nearest_template(degs: tuple[int, ...], md: int) -> SosTemplate:
    """The search's program in (v, u) (unbuilt; module docstring, step 2 "search")."""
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
    return T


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
      plane_subset: for a barrier of many planes, step 1's certificate covers only the planes that can bind, the
        others proved by their exact minimum over the interval (`sosrl.filters.sos_planes`); false: every plane
      walls: enforce the system's constraint polynomials at rate 1 alongside every barrier (module docstring);
        false enforces the barrier's own polynomials only (a certified step may then leave the constraint set
        from a state inside it but outside C, although such a step is reported as recovering)
      fault_rate, fault_kinds, seed: seeded fault injection into every solve (tests)
      fast_path: as for every filter (sosrl.filters.base, 'The fast path')

    `core` is the certificate core both paths share (`SosCore`); `path` decides the steps: a `ScalarSosPath`
    (k = m = 1) or a `VectorSosPath` (several directions or actions).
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
        plane_subset: bool = True,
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
        if not isinstance(plane_subset, bool):
            raise ValueError(f"filter.plane_subset must be true or false, got {plane_subset!r}")
        if not isinstance(walls, bool):
            raise ValueError(f"filter.walls must be true or false, got {walls!r}")
        self.walls = walls
        self.solver = str(solver).lower()
        self.closed_form = closed_form
        self.plane_subset = plane_subset
        self.gamma_override = gamma
        self.time_limit_s = float(time_limit_s)
        self.multiplier_degree = int(multiplier_degree)
        self.action_margin = float(action_margin)
        self.nearest = nearest
        self.proposal_margin = float(proposal_margin)
        self.injector = FaultInjector(fault_rate, fault_kinds, seed)
        self.core = SosCore(self, self.solver, self.time_limit_s)
        # several uncertainty directions or actions: the general path (k = m = 1 stays on the scalar path)
        self.path: ScalarSosPath | VectorSosPath
        if system.action_dim > 1 or system.uncertainty_dim > 1:
            self.path = VectorSosPath(self)
        else:
            self.path = ScalarSosPath(self)
        self.set_barrier(barrier)

    # -- barrier ---------------------------------------------------------------------------------
    def set_barrier(self, barrier) -> None:
        """Swap in a (re-synthesised) barrier, with the walls it lacks (`walls`); programs are cached per
        structure (the polynomials' degrees)."""
        self.barrier = resolve_barrier(barrier, self.system, self.gamma_override)
        if self.walls:
            self.barrier = self.barrier.with_walls(self.system.constraints)
        self.gamma = self.barrier.gamma
        self.core.load(self.barrier)
        self.degree = self.core.degree
        self.path.build()

    def wrap_programs(self, wrap) -> None:
        """Replace the current barrier's programs by `wrap(program)` (step 3's built first if it was left for first
        need), e.g. a template that rebuilds itself per solve; until the next `set_barrier`."""
        if isinstance(self.path, VectorSosPath):
            self.path.nearest_template()
        self.core.certify_program = wrap(self.core.certify_program)
        if self.core.nearest_program is not None:
            self.core.nearest_program = wrap(self.core.nearest_program)

    def _barrier_value(self, state):
        return float(self.barrier.value(np.asarray(state, float)))

    def _batch(self, S, A):
        """`filter_batch`: the model's intervals for all states at once, then each state's own path (its
        certificates are checked one by one)."""
        from sosrl.filters.batch import primed

        return primed(self, S, A)

    def step_at(self, state, a_nom):
        """The learned model's step at an already wrapped state, by the fast path when it is on (a model other
        than a `LearnedModel` is asked through the plain interface, `step_model(state, a_nom)`)."""
        if self.fast_path and isinstance(self.model, LearnedModel):
            return self.model.step_model(state, a_nom, fast=True, wrapped=True)
        return self.model.step_model(state, a_nom)

    # -- the filter ------------------------------------------------------------------------------
    def certify_action(self, state, a, step=None):
        """Step 1 only: (certified, eps* - err, solution) for action a at the state (tests, dense checks)."""
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        return self.path.certify_action(state, a, step)

    def max_margin_action(self, state, a_nom=None) -> tuple[float, float]:
        """(a_c, m(a_c)): the max-margin action on the two-level seed grid and its exact worst-case margin.

        The seed of the search and the declared fallback after a solver fault (docs/method.md, 'SOS filter', step 3); the
        scalar path's (k = m = 1; the general path's seed is `VectorSosPath.seed`).
        """
        if not isinstance(self.path, ScalarSosPath):
            raise ValueError(
                "max_margin_action is the scalar path's (one uncertainty direction, one action); "
                "this filter takes the general path: use its VectorSosPath.seed"
            )
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        return self.path.max_margin_action(state, a_nom)

    def _certify(self, state, a_nom):
        return self.path.certify(state, a_nom)


class ScalarSosPath:
    """The scalar path of a `CbfSosFilter` (one uncertainty direction, one action; module docstring): q_i's
    coefficients in (a, u), the exact proposal, the search and its seed, over the filter's `SosCore`."""

    def __init__(self, flt: CbfSosFilter):
        self.f = flt
        self.core = flt.core

    def build(self) -> None:
        """(Re)build for the filter's current barrier: its programs (cached per structure) and interpolation data."""
        f, core = self.f, self.core
        degs = core.degs
        self.lo, self.hi = float(f.low[0]), float(f.high[0])
        cert = core.template(("certify", degs), lambda: _certify_template(degs))
        core.certify_program = cert
        # closed-form step 1 (every q_i of degree <= 2): the Gram and multiplier columns of each identity
        self.closed_cols = None
        if f.closed_form and max(degs) <= 2:
            cols = cert.gram_columns
            self.closed_cols = [(cols[(f"q{i}", "s0")], int(cols[(f"q{i}", "lam")][0, 0])) for i in range(len(degs))]
            self.eps_col = cert.free_columns["eps"]
        md = f.multiplier_degree
        core.nearest_program = None
        if f.nearest:
            core.nearest_program = core.template(("nearest", degs, md), lambda: _nearest_template(degs, md))
        self.qsup = [monomial_exponents(2, dd) for dd in degs]
        self.near_targets = {f"a{i}": [1.0] for i in range(len(degs))}
        self.poly = ScalarPolynomials(core)

    # -- certificates ----------------------------------------------------------------------------
    def solve_step1(self, Cu):
        """The step-1 program for q_i's coefficients `Cu`: in closed form when possible (`closed_form`), its
        candidate checked like a solver's; otherwise, or when that check fails, by the solver."""
        targets = {f"q{i}": Cu[i, : d + 1] for i, d in enumerate(self.core.degs)}  # up to each q_i's own degree
        closed = None if self.closed_cols is None else (lambda: self._closed_step1(Cu))
        return self.core.solve_step1(targets, self.f.injector, closed)

    def _closed_step1(self, Cu):
        """The optimal step-1 solution for q_i of degree <= 2 (`sosrl.sos.interval`), binding order, or None."""
        rows = [(float(r[2]) if d == 2 else 0.0, float(r[1]), float(r[0])) for r, d in zip(Cu, self.core.degs)]
        eps = min_on_interval(np.array([(c, b, a) for a, b, c in rows]), -1.0, 1.0)
        x = np.zeros(self.core.certify_program.n_cols)
        x[self.eps_col] = eps
        for (a, b, c), (g, lam_col) in zip(rows, self.closed_cols):
            cert = quadratic_interval_certificate(a, b, c - eps)
            if cert is None:
                return None
            lam, S = cert
            x[lam_col] = lam
            x[g[0, 0]], x[g[0, 1]], x[g[1, 1]] = S[0, 0], S[0, 1], S[1, 1]
        return x

    def certify_action(self, state, a, step=None):
        """`CbfSosFilter.certify_action` at an already wrapped state."""
        step = step or self.f.model.step_model(state, np.atleast_1d(a))
        sol = self.solve_step1(self.poly.univariate(step, float(a), self.core.h_now(state)))
        if not sol.ok:
            return False, float("nan"), sol
        val = self.core.bound(sol, "eps")
        return val >= 0.0, val, sol

    def max_margin_action(self, state, a_nom=None) -> tuple[float, float]:
        """`CbfSosFilter.max_margin_action` at an already wrapped state."""
        step = self.f.model.step_model(state, None if a_nom is None else np.atleast_1d(a_nom))
        lo, hi = self.lo, self.hi
        Cb = self.poly.bivariate(step, 0.5 * (lo + hi), 0.5 * (hi - lo), self.poly.ix, self.core.h_now(state))
        return self._max_margin(Cb)

    def _max_margin(self, Cb) -> tuple[float, float]:
        """(a_c, m_c) on the two-level grid, from q's bivariate coefficients on the torque box."""
        lo, hi = self.lo, self.hi
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        x1 = np.linspace(-1.0, 1.0, SEED_GRID[0])
        m1 = self.poly.margin_at(Cb, x1)
        j = int(np.argmax(m1))
        dx = x1[1] - x1[0]
        x2 = np.clip(np.linspace(x1[j] - dx, x1[j] + dx, SEED_GRID[1]), -1.0, 1.0)
        m2 = self.poly.margin_at(Cb, x2)
        j2 = int(np.argmax(m2))
        x_c, m_c = (x2[j2], m2[j2]) if m2[j2] >= m1[j] else (x1[j], m1[j])
        return float(a_mid + a_rad * x_c), float(m_c)

    # -- the decision ----------------------------------------------------------------------------
    def certify(self, state, a_nom):
        """The filter's decision at the wrapped state (module docstring, steps 1-3)."""
        core, lo, hi = self.core, self.lo, self.hi
        a_prop = min(max(float(a_nom[0]), lo), hi)
        hnow = core.h_now(state)
        hval = float(hnow.min())
        step = self.f.step_at(state, a_nom)
        w_lo, w_hi = float(step.w_lo), float(step.w_hi)
        extra = {"w_lo": w_lo, "w_hi": w_hi}
        if not (
            math.isfinite(w_lo)
            and math.isfinite(w_hi)
            and w_lo <= w_hi
            and np.isfinite(step.c).all()
            and np.isfinite(step.B).all()
        ):
            return core.nonfinite(1, a_nom, hval, extra)
        if self.f.nearest == "exact":
            return self._certify_exact(state, step, a_prop, a_nom, hnow, hval, extra)
        # 1. certify the (clipped) nominal action
        sol = self.solve_step1(self.poly.univariate(step, a_prop, hnow))
        if sol.ok:
            eps = core.bound(sol, "eps")
            extra["eps"] = eps
            if eps >= 0.0:  # margin: the certified worst-case margin (exact in 1-D up to err)
                return core.result(np.array([a_prop]), a_nom, True, hval, eps, "certified", False, False, extra)
        Cb = self.poly.bivariate(step, 0.5 * (lo + hi), 0.5 * (hi - lo), self.poly.ix, hnow)
        return self._search(state, step, Cb, a_prop, a_nom, hnow, hval, extra, sol)

    def _certify_exact(self, state, step, a_prop, a_nom, hnow, hval, extra):
        """Steps 1-2 with the exact proposal (module docstring); the search only when its certificate fails."""
        core, lo, hi = self.core, self.lo, self.hi
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        Cu = self.poly.univariate(step, a_prop, hnow)
        m_prop = min_on_interval(Cu, -1.0, 1.0)
        extra["exact_margin"] = m_prop
        if m_prop >= 0.0:  # 1. certify the (clipped) nominal action
            sol = self.solve_step1(Cu)
            if not sol.ok:
                return self._fault(self.poly.bivariate(step, a_mid, a_rad, self.poly.ix, hnow), sol, a_nom, hval, extra)
            eps = core.bound(sol, "eps")
            extra["eps"] = eps
            if eps >= 0.0:
                return self._certified(a_prop, a_prop, a_nom, hval, eps, "certified", extra)
        # 2. the nearest point of the exact safe set (with margin), certified on its own
        Cb = self.poly.bivariate(step, a_mid, a_rad, self.poly.ix, hnow)  # q_i(x, u) on the torque box
        x_prop = (a_prop - a_mid) / a_rad
        f = self.f
        x_p, why = nearest_safe_point(Cb, x_prop, shift=f.proposal_margin, inset=f.action_margin / a_rad)
        if x_p == x_prop:  # a_nom itself is in the set but its certificate failed: nothing new to propose
            x_p, why = None, "proposal_is_a_nom"
        if why:
            extra["exact_rejected"] = why
        if x_p is not None:
            a_p = min(max(a_mid + a_rad * x_p, lo), hi)
            sol_p = self.solve_step1(self.poly.univariate_at(Cb, (a_p - a_mid) / a_rad))
            if not sol_p.ok:
                return self._fault(Cb, sol_p, a_nom, hval, extra)
            eps_p = core.bound(sol_p, "eps")
            extra.update(a_proposal=a_p, eps_proposal=eps_p)
            if eps_p >= 0.0:
                extra["path"] = "exact"
                return self._certified(a_p, a_prop, a_nom, hval, eps_p, "nearest", extra)
            extra["exact_rejected"] = "certificate"
        return self._search(state, step, Cb, a_prop, a_nom, hnow, hval, extra, None)

    def _fault(self, Cb, sol, a_nom, hval, extra):
        """The declared fallback after a solver fault: the max-margin action, uncertified."""
        a_c, m_c = self._max_margin(Cb)
        extra.update(a_c=a_c, seed_margin=m_c)
        return self.core.fault(np.array([a_c]), m_c, sol, a_nom, hval, extra)

    def _search(self, state, step, Cb, a_prop, a_nom, hnow, hval, extra, sol):
        """Step 2 by the search: seed a_c, then the bivariate nearest-certified-action program.

        `sol` is the step-1 solve of a_nom (None when it was skipped); a fault there applies the fallback.
        """
        f, core, lo, hi = self.f, self.core, self.lo, self.hi
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        if sol is not None and not sol.ok:  # a fault in step 1: the declared fallback
            return self._fault(Cb, sol, a_nom, hval, extra)
        a_c, m_c = self._max_margin(Cb)
        extra.update(a_c=a_c, seed_margin=m_c, path="search")
        if m_c < 0.0:
            return core.result(np.array([a_c]), a_nom, False, hval, m_c, "infeasible", True, False, extra)
        # 3. nearest certified action between a_c and a_prop; tau - err > 0 also certifies a_c itself
        up = a_prop > a_c
        L = (hi - a_c) if up else (a_c - lo)
        near = core.nearest_program
        if near is None or f.action_margin >= L:
            return self._seed_result(state, step, a_c, m_c, a_nom, hval, extra)
        sign = 1.0 if up else -1.0
        Cv = self.poly.bivariate(step, a_c, sign * L, self.poly.iv, hnow)
        mult = {(f"a{i}", "s1"): -P[sup[:, 0], sup[:, 1]] for i, (P, sup) in enumerate(zip(Cv, self.qsup))}
        sol_n = near.solve(self.near_targets, mult, injector=f.injector)
        if not sol_n.ok:
            return core.fault(np.array([a_c]), m_c, sol_n, a_nom, hval, extra)
        tau = core.bound(sol_n, "tau")
        extra["tau"] = tau
        if tau <= 0.0:
            return self._seed_result(state, step, a_c, m_c, a_nom, hval, extra)
        t = a_c + sign * L * tau
        a = min(a_prop, t - f.action_margin) if up else max(a_prop, t + f.action_margin)
        a = max(a, a_c) if up else min(a, a_c)
        margin = float(self.poly.margin_at(Cb, np.array([(a - a_mid) / a_rad]))[0])
        return core.result(np.array([a]), a_nom, True, hval, margin, "nearest", False, False, extra)

    def _seed_result(self, state, step, a_c, m_c, a_nom, hval, extra):
        """Apply the max-margin action a_c, certified by its own step-1 program when possible."""
        check = self.f.certify_action(state, a_c, step)
        return self.core.seed_decision(check, np.array([a_c]), float(m_c), a_nom, hval, extra)

    def _certified(self, a: float, a_prop: float, a_nom, hval: float, margin: float, status: str, extra: dict):
        """A certified result for the scalar action a in the torque box (a_prop: the clipped proposal)."""
        action = np.array([a])
        return self.f.make_result(
            action,
            a_nom,
            hval,
            float(margin),
            status,
            certified=True,
            intervened=self.f.intervened(action, np.array([a_prop])),
            extra=extra,
        )
