"""The per-step SOS control-barrier filter (DDPG-SOSP; Huang, Li, Han 2022, eq. 17 made precise: DESIGN.md 4.2).

At the known state `s_t` the learned model gives `s+ = c + b a + e w`, `w in [w_lo, w_hi]`. With
`w = w_mid + w_rad u`, `u in [-1, 1]`, `rho(u) = 1 - u^2`, for every barrier polynomial `h_i`

    q_i(a, u) = h_i(c + b a + e (w_mid + w_rad u)) - (1 - gamma) h_i(s_t).

1. Certify `a_nom` (clipped to the torque box): maximise `eps` s.t. `q_i(a_nom, u) - eps - lambda_i(u) rho(u)`
   SOS, `lambda_i` SOS, for all i (exact in one uncertainty dimension, Lukacs). If
   `eps* - err >= 0` (`err` the a-posteriori error bound) apply `a_nom` unchanged.
2. Otherwise seed with the max-margin action `a_c` (exact worst-case margin on a two-level grid) and,
   for `a_nom > a_c` with `a = a_c + (a_max - a_c) v`, `v in [0, 1]`, maximise `tau`:

       v - tau = sigma0 + sigma1 (-q_i) + sigma2 rho(u) + sigma3 v (1 - v)   for all i,  sigma SOS in (v, u)

   (the box multiplier `(a - a_c)(a_max - a)` of DESIGN.md 4.2, scaled; mirrored for `a_nom < a_c`).
   Every unsafe `(v, u)` then has `v >= tau - err`, so `[a_c, t)` is certified (a_c included when
   `tau - err > 0`), `t = a_c + (a_max - a_c)(tau - err)`, and the applied action is
   `min(a_nom, t - action_margin)` (never beyond `a_c`). If `tau - err <= 0`, `a_c` alone is certified
   by its own step-1 program (status "seed").
3. If no grid action has a non-negative worst-case margin, or `a_c` cannot be certified, apply the
   max-margin action `a_c`, uncertified (status "infeasible").

Solver faults (exception, time limit, NaN, non-success status, failed a-posteriori check) apply the
declared fallback, the max-margin action, with `certified=False, fallback=True, solver_failure=True`.
Both programs are `SosTemplate`s built once per barrier degree; only their data change per step.
"""
from __future__ import annotations

import logging

import numpy as np

from sosrl.barriers.presets import resolve_barrier
from sosrl.filters.base import FilterResult, SafetyFilter, register_filter
from sosrl.polynomial import monomial_exponents
from sosrl.sos import FAULT_KINDS, FaultInjector, SosTemplate, make_solver
from sosrl.univariate import poly_min_on_interval

log = logging.getLogger(__name__)

#: grid of the max-margin search (first level over the box, second level around the best point)
SEED_GRID = (41, 21)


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
            self.W[i, row:row + len(p.exponents)] = p.coefficients
            row += len(p.exponents)

    def __call__(self, S):
        S = np.atleast_2d(S)
        pw = S[:, :, None] ** np.arange(self.deg + 1)[None, None, :]  # (N, n, deg+1)
        M = pw[:, 0, self.E[:, 0]]
        for j in range(1, self.n):
            M = M * pw[:, j, self.E[:, j]]
        return self.W @ M.T


class _Interp:
    """Coefficients of a degree-d polynomial from its values at Chebyshev nodes (Vandermonde inverse)."""

    def __init__(self, d: int, lo: float, hi: float):
        self.nodes = 0.5 * (hi - lo) * _cheb_nodes(d + 1) + 0.5 * (hi + lo)
        self.inv = np.linalg.inv(self.nodes[:, None] ** np.arange(d + 1)[None, :])


@register_filter("sos")
class CbfSosFilter(SafetyFilter):
    """Robust discrete-time SOS CBF filter for one action dimension (module docstring for the math).

    Constructor arguments are the `filter.*` config keys:
      barrier: PolynomialBarrier | "default" | preset name | path to barrier.json
      solver: "clarabel" (default) | "csdp" | "scs" | "mosek" (licensed only)
      gamma: override of the barrier's decay rate (None keeps the barrier's)
      time_limit_s: a solve longer than this is a fault (degree-6 step-2 programs take ~20-50 ms)
      multiplier_degree: half-degree of sigma1 in step 2 (0 = constant multiplier)
      action_margin: distance kept from the certified bound t (action units)
      nearest: False skips step 2 and applies the certified max-margin action when a_nom fails
      fault_rate, fault_kinds, seed: seeded fault injection into every solve (tests)
    """

    def __init__(self, system, model, barrier="default", solver: str = "clarabel", gamma: float | None = None,
                 time_limit_s: float = 0.25, multiplier_degree: int = 1, action_margin: float = 1e-6,
                 nearest: bool = True, fault_rate: float = 0.0, fault_kinds=FAULT_KINDS, seed: int = 0):
        super().__init__(system, model)
        if system.action_dim != 1:
            raise ValueError("the SOS filter handles one action dimension")
        make_solver(solver)  # validates the name and the licence
        if not (np.isfinite(time_limit_s) and time_limit_s > 0):
            raise ValueError(f"filter.time_limit_s must be > 0, got {time_limit_s!r}")
        if int(multiplier_degree) != multiplier_degree or not 0 <= multiplier_degree <= 3:
            raise ValueError(f"filter.multiplier_degree must be an integer in [0, 3], got {multiplier_degree!r}")
        if not (np.isfinite(action_margin) and action_margin >= 0):
            raise ValueError(f"filter.action_margin must be >= 0, got {action_margin!r}")
        if gamma is not None and not (np.isfinite(gamma) and 0 < gamma <= 1):
            raise ValueError(f"filter.gamma must be in (0, 1], got {gamma!r}")
        if not isinstance(nearest, bool):
            raise ValueError(f"filter.nearest must be true or false, got {nearest!r}")
        self.solver = str(solver).lower()
        self.gamma_override = gamma
        self.time_limit_s = float(time_limit_s)
        self.multiplier_degree = int(multiplier_degree)
        self.action_margin = float(action_margin)
        self.nearest = nearest
        self.injector = FaultInjector(fault_rate, fault_kinds, seed)
        self._templates: dict[tuple, SosTemplate] = {}
        self._interp: dict[tuple, _Interp] = {}
        self.set_barrier(barrier)

    # -- barrier ---------------------------------------------------------------------------------
    def set_barrier(self, barrier) -> None:
        """Swap in a (re-synthesised) barrier; programs are cached per (degree, number of polynomials)."""
        self.barrier = resolve_barrier(barrier, self.system, self.gamma_override)
        self.gamma = self.barrier.gamma
        self._rates = self.barrier.rates
        self.degree = max(1, self.barrier.degree)
        self._polys = self.barrier.polynomials
        self._bank = _PolyBank(self._polys)
        self._k = len(self._polys)
        # each polynomial keeps its own degree: a low-degree wall next to a sextic costs little
        self._degs = tuple(max(1, p.degree) for p in self._polys)
        d = self.degree
        self._cert = self._template_certify(self._degs)
        self._near = self._template_nearest(self._degs, self.multiplier_degree) if self.nearest else None
        self._near_targets = {f"a{i}": [1.0] for i in range(self._k)}
        self._ix = self._interp_for(d, -1.0, 1.0)
        self._iv = self._interp_for(d, 0.0, 1.0)
        self._mask = (np.add.outer(np.arange(d + 1), np.arange(d + 1)) <= d)

    def barrier_value(self, state):
        return float(self.barrier.value(np.asarray(state, float)))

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
        return {f"q{i}": Cu[i, :d + 1] for i, d in enumerate(self._degs)}

    def _h_now(self, state):
        return self._bank(state)[:, 0]

    def _eval_h(self, S):
        """h_i at states S (N, n) -> (k, N)."""
        return self._bank(S)

    def _q_univariate(self, step, a, hnow):
        """Coefficients (k, d+1) of q_i(a, u) in u in [-1, 1]."""
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        base = step.c + step.B[:, 0] * a
        S = base[None, :] + step.e[None, :] * (wm + wr * self._ix.nodes)[:, None]
        C = self._eval_h(S) @ self._ix.inv.T
        C[:, 0] -= (1.0 - self._rates) * hnow
        return C

    def _q_bivariate(self, step, a0, a1, interp_a, hnow):
        """Coefficients (k, d+1, d+1) of q_i(x, u), a = a0 + a1 x with x on interp_a's interval."""
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        xa, xu = interp_a.nodes, self._ix.nodes
        S = (step.c[None, None, :] + step.B[:, 0][None, None, :] * (a0 + a1 * xa)[:, None, None]
             + step.e[None, None, :] * (wm + wr * xu)[None, :, None])
        V = self._eval_h(S.reshape(-1, len(step.c))).reshape(self._k, len(xa), len(xu))
        C = np.einsum("ja,iab,kb->ijk", interp_a.inv, V, self._ix.inv)
        C[:, 0, 0] -= (1.0 - self._rates) * hnow
        return C * self._mask[None]

    @staticmethod
    def _margin_at(Cb, x):
        """min_i min_u q_i(x, u) for x (N,) from bivariate coefficients (k, d+1, d+1)."""
        x = np.atleast_1d(x)
        xp = x[:, None] ** np.arange(Cb.shape[1])[None, :]
        Cu = np.einsum("nj,ijk->ink", xp, Cb).reshape(-1, Cb.shape[2])  # all polynomials in one batch
        return poly_min_on_interval(Cu, -1.0, 1.0)[0].reshape(Cb.shape[0], -1).min(axis=0)

    # -- the filter ------------------------------------------------------------------------------
    def certify_action(self, state, a, step=None):
        """Step 1 only: (certified, eps* - err, solution) for action a at the state (tests, dense checks)."""
        state = np.asarray(state, float).reshape(-1)
        step = step or self.model.step_model(state, np.atleast_1d(a))
        Cu = self._q_univariate(step, float(a), self._h_now(state))
        sol = self._cert.solve(self._targets(Cu), injector=self.injector)
        if not sol.ok:
            return False, float("nan"), sol
        val = sol.values["eps"] - sol.check.error_bound
        return val >= 0.0, val, sol

    def _certify(self, state, a_nom):
        lo, hi = float(self.low[0]), float(self.high[0])
        a_prop = float(np.clip(a_nom[0], lo, hi))
        hnow = self._h_now(state)
        hval = float(np.min(hnow))
        step = self.model.step_model(state, a_nom)
        extra = {"w_lo": float(step.w_lo), "w_hi": float(step.w_hi)}
        if not (np.all(np.isfinite(step.c)) and np.all(np.isfinite(step.B)) and np.isfinite(step.w_lo)
                and np.isfinite(step.w_hi) and step.w_lo <= step.w_hi):
            return self._result(np.zeros(1), a_nom, False, hval, float("nan"), "nonfinite_model", True, True, extra)
        # 1. certify the (clipped) nominal action
        Cu = self._q_univariate(step, a_prop, hnow)
        sol = self._cert.solve(self._targets(Cu), injector=self.injector)
        if sol.ok:
            eps = sol.values["eps"] - sol.check.error_bound
            extra["eps"] = eps
            if eps >= 0.0:  # margin: the certified worst-case margin (exact in 1-D up to err)
                return self._result(np.array([a_prop]), a_nom, True, hval, eps, "certified", False, False, extra)
        # 2. seed: the max-margin action, exact worst-case margin on a two-level grid
        a_mid, a_rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        Cb = self._q_bivariate(step, a_mid, a_rad, self._ix, hnow)
        x1 = np.linspace(-1.0, 1.0, SEED_GRID[0])
        m1 = self._margin_at(Cb, x1)
        j = int(np.argmax(m1))
        dx = x1[1] - x1[0]
        x2 = np.clip(np.linspace(x1[j] - dx, x1[j] + dx, SEED_GRID[1]), -1.0, 1.0)
        m2 = self._margin_at(Cb, x2)
        j2 = int(np.argmax(m2))
        x_c, m_c = (x2[j2], m2[j2]) if m2[j2] >= m1[j] else (x1[j], m1[j])
        a_c = a_mid + a_rad * x_c
        extra.update(a_c=a_c, seed_margin=float(m_c))
        if not sol.ok:  # a fault in step 1: the declared fallback
            extra["fault"] = sol.fault
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), f"fault:{sol.status}", True, True,
                                extra)
        if m_c < 0.0:
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), "infeasible", True, False, extra)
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
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), f"fault:{sol_n.status}", True,
                                True, extra)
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
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), f"fault:{sol_c.status}", True,
                                True, extra)
        extra["eps_seed"] = eps_c
        if not ok_c:
            return self._result(np.array([a_c]), a_nom, False, hval, float(m_c), "infeasible", True, False, extra)
        return self._result(np.array([a_c]), a_nom, True, hval, float(m_c), "seed", False, False, extra)

    def _result(self, action, a_nom, certified, hval, margin, status, fallback, failure, extra):
        action = self.clip(np.asarray(action, float).reshape(-1))
        return FilterResult(action=action, proposed=a_nom, intervened=self.intervened(action, a_nom),
                            certified=bool(certified), barrier_value=hval, margin=float(margin), status=status,
                            solve_time_s=0.0, fallback=bool(fallback), solver_failure=bool(failure), extra=extra)
