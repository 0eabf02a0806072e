"""The QP control-barrier filter of Cheng et al. 2019 (AAAI), docs/method.md, 'QP filter'.

Linear barriers `h_i(s) = b_i - H_i s` (default: the system's `default_qp_halfplanes()` and
`default_qp_offsets()`, `b = 1` unless the system says otherwise; the pendulum's `H = [+-1, +-0.05]`,
`b = 1` is Cheng et al.'s |theta| + 0.05 |thetadot| <= 1), the discrete-time condition
`h_i(s+) >= (1 - gamma_b) h_i(s)` with `s+ = c + B a + E w_mid` (nominal plus GP mean) and the robust
margin `sum_j |H_i E_j| w_rad_j` (`w_rad = k_delta sigma`, half the model's interval along direction j). The
conditions are linear in the action, `alpha_i a <= beta_i` with `alpha_i = H_i B` and
`beta_i = b_i - H_i(c + E w_mid) - sum_j |H_i E_j| w_rad_j - (1 - gamma_b) h_i(s)`.

`infeasible="max-margin"` (the default) solves the CBF-QP with hard constraints, in the action box's own
coordinates `(a - centre) / half` so that it reads the same in any units:

    min_a  ||(a - a_nom) / half||^2   s.t.  alpha_i a <= beta_i,  a in [a_min, a_max]

and, when no action of the box meets every condition, applies the max-margin action of the box,
`argmax_a min_i (beta_i - alpha_i a)` (the step is reported as slack, uncertified; `slack` is the violation left).
For a scalar action both are exact in closed form: the feasible set is an interval (the proposal is clipped to
it), and the max-margin action is a breakpoint of a convex piecewise-linear function. For several actions the
max-margin linear program and the QP are Drake `MathematicalProgram`s (Clarabel), built once and updated per
step; the QP's constraints are tightened by `QP_TIGHTEN` so the interior-point solution meets the untightened
ones, and every returned action is checked against them a posteriori.

`infeasible="slack"` is Cheng et al.'s own form, one slack with the weight `slack_penalty` (K) in the same
box coordinates: `min ||(a - a_nom) / half||^2 + K t  s.t.  alpha_i a <= beta_i + t, t >= 0`. It trades a
violated condition against the correction, so under infeasibility it applies a compromise rather than the
max-margin action. `t > 0` is reported as slack and the step is uncertified, in either form.

`certify_k_delta` (None: the model's `k_delta`) separates the interval the action is chosen with from the one
the certificate claims: Cheng et al. choose with `k_delta` 1.5, an interval the calibration benchmark finds too
narrow on some systems; with `certify_k_delta` 2 the action is still Cheng et al.'s, but the step is certified
only when that action also meets every condition with the interval at `certify_k_delta` (status "weak"
otherwise: the action is applied, uncertified).

A step from outside the polytope `P = {h_i >= 0 for every i}` is *recovering*, not certified (the contract's
semantics, sosrl.filters.base): there `h_i(s+) >= (1 - gamma_b) h_i(s)` allows `h_i(s+) < 0`. The QP enforces
no walls (its conditions stay Cheng et al.'s linear ones), so a certified step ends in `P` for `d` in the
model's interval, and inside the constraint set exactly when `P` lies inside it (the pendulum's diamond does).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.solvers import ClarabelSolver, CommonSolverOption, MathematicalProgram, SolverOptions

from sosrl.filters.base import SafetyFilter, register_filter
from sosrl.grids import box_grid
from sosrl.models.learned import LearnedModel

#: slack below this counts as zero (the constraints hold to numerical precision)
SLACK_TOL = 1e-9
#: the a-posteriori check: the returned action must meet every constraint to within slack + this
CHECK_TOL = 1e-7
#: the faults a closed-form solve can have: it raises, returns NaN, or fails the a-posteriori check
QP_FAULT_KINDS = ("raise", "nan", "check")
#: actions tried by the fallback (the max-margin action on a grid of the action box: about this many points)
FALLBACK_GRID = 301
#: several actions: the QP's constraints are tightened by this in the solve (interior-point feasibility)
QP_TIGHTEN = 1e-8
#: what the QP filter does when no action of the box meets every condition (the class docstring)
QP_INFEASIBLE = ("max-margin", "slack")


def fallback_actions(low, high, n_points: int = FALLBACK_GRID) -> np.ndarray:
    """About n_points actions (N, m) on a tensor grid of the box [low, high] (m = 1: exactly n_points)."""
    m = len(np.atleast_1d(low))
    return box_grid(low, high, n_points if m == 1 else max(3, round(n_points ** (1.0 / m))))


class SlackQp:
    """`min ||a - a_nom||^2 + K t  s.t.  alpha a - t <= beta, t >= 0, low <= a <= high` for m actions, built once.

    Drake `MathematicalProgram` solved with Clarabel; `solve` updates the cost's linear term and the
    constraint matrix and bounds. Returns `(a, t, ok, status)`; a solver exception propagates to the caller.
    """

    def __init__(self, n_constraints: int, low, high, penalty: float):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        m = len(self.low)
        self.m, self.penalty = m, float(penalty)
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(m + 1, "a_t")
        self._Q = np.diag(np.r_[np.full(m, 2.0), 0.0])
        self._cost = prog.AddQuadraticCost(self._Q, np.r_[np.zeros(m), self.penalty], x, is_convex=True)
        self._A = np.zeros((n_constraints, m + 1))
        self._A[:, m] = -1.0
        self._lin = prog.AddLinearConstraint(self._A, np.full(n_constraints, -np.inf), np.zeros(n_constraints), x)
        prog.AddBoundingBoxConstraint(np.r_[self.low, 0.0], np.r_[self.high, np.inf], x)
        self.prog, self.x = prog, x
        self.solver = ClarabelSolver()
        self.options = SolverOptions()
        self.options.SetOption(CommonSolverOption.kMaxThreads, 1)

    def solve(self, alpha: np.ndarray, beta: np.ndarray, a_nom: np.ndarray):
        self._cost.evaluator().UpdateCoefficients(self._Q, np.r_[-2.0 * a_nom, self.penalty])
        self._A[:, : self.m] = alpha
        self._lin.evaluator().UpdateCoefficients(self._A, np.full(len(beta), -np.inf), beta - QP_TIGHTEN)
        res = self.solver.Solve(self.prog, None, self.options)
        x = np.asarray(res.GetSolution(self.x), float)
        return x[: self.m], float(x[self.m]), bool(res.is_success()), res.get_solution_result().name


class MaxMarginLp:
    """`max_{a, t} t  s.t.  alpha a + t <= beta, low <= a <= high` for m actions, built once (Clarabel).

    `solve(alpha, beta)` returns `(a, t, ok, status)`: the max-margin action of the box and its margin t.
    """

    def __init__(self, n_constraints: int, low, high):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        m = len(self.low)
        self.m = m
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(m + 1, "a_t")
        prog.AddLinearCost(np.r_[np.zeros(m), -1.0], 0.0, x)
        self._A = np.zeros((n_constraints, m + 1))
        self._A[:, m] = 1.0
        self._lin = prog.AddLinearConstraint(self._A, np.full(n_constraints, -np.inf), np.zeros(n_constraints), x)
        prog.AddBoundingBoxConstraint(np.r_[self.low, -np.inf], np.r_[self.high, np.inf], x)
        self.prog, self.x = prog, x
        self.solver = ClarabelSolver()
        self.options = SolverOptions()
        self.options.SetOption(CommonSolverOption.kMaxThreads, 1)

    def solve(self, alpha: np.ndarray, beta: np.ndarray):
        self._A[:, : self.m] = alpha
        self._lin.evaluator().UpdateCoefficients(self._A, np.full(len(beta), -np.inf), beta)
        res = self.solver.Solve(self.prog, None, self.options)
        x = np.asarray(res.GetSolution(self.x), float)
        return x[: self.m], float(x[self.m]), bool(res.is_success()), res.get_solution_result().name


class HardQp:
    """`min ||(a - a_nom) / half||^2  s.t.  alpha a <= beta, low <= a <= high` for m actions, built once (Clarabel).

    `solve(alpha, beta, a_nom)` returns `(a, ok, status)`; the constraints are tightened by `QP_TIGHTEN`.
    """

    def __init__(self, n_constraints: int, low, high, half):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.m = len(self.low)
        self._w = 1.0 / np.asarray(half, float) ** 2
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(self.m, "a")
        self._Q = np.diag(2.0 * self._w)
        self._cost = prog.AddQuadraticCost(self._Q, np.zeros(self.m), x, is_convex=True)
        self._lin = prog.AddLinearConstraint(
            np.zeros((n_constraints, self.m)), np.full(n_constraints, -np.inf), np.zeros(n_constraints), x
        )
        prog.AddBoundingBoxConstraint(self.low, self.high, x)
        self.prog, self.x = prog, x
        self.solver = ClarabelSolver()
        self.options = SolverOptions()
        self.options.SetOption(CommonSolverOption.kMaxThreads, 1)

    def solve(self, alpha: np.ndarray, beta: np.ndarray, a_nom: np.ndarray):
        self._cost.evaluator().UpdateCoefficients(self._Q, -2.0 * self._w * a_nom)
        self._lin.evaluator().UpdateCoefficients(alpha, np.full(len(beta), -np.inf), beta - QP_TIGHTEN)
        res = self.solver.Solve(self.prog, None, self.options)
        return np.asarray(res.GetSolution(self.x), float), bool(res.is_success()), res.get_solution_result().name


def solve_scalar_cbf_qp(alpha, beta, a_nom, lo, hi):
    """The scalar CBF-QP with hard constraints: `(a, slack)`.

    The conditions `alpha_i a <= beta_i` on [lo, hi] form an interval; when it is not empty the minimiser of
    `(a - a_nom)^2` is the proposal clipped to it (slack 0). Otherwise the max-margin action: the minimiser of the
    convex piecewise-linear `max_i (alpha_i a - beta_i)` on [lo, hi], at an end or where two conditions cross
    (slack: its value there, > 0).
    """
    alpha, beta = np.asarray(alpha, float), np.asarray(beta, float)
    up, down, flat = alpha > 0, alpha < 0, alpha == 0
    upper = min(hi, float(np.min(beta[up] / alpha[up]))) if up.any() else hi
    lower = max(lo, float(np.max(beta[down] / alpha[down]))) if down.any() else lo
    if lower <= upper and not np.any(beta[flat] < 0):
        return float(min(max(a_nom, lower), upper)), 0.0
    cands = [lo, hi]
    ai, bi = alpha[:, None], beta[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = (bi - bi.T) / (ai - ai.T)  # where two conditions' violations are equal
    cands += list(cross[np.isfinite(cross)])
    a = np.clip(np.array(cands, float), lo, hi)
    viol = np.max(alpha[None, :] * a[:, None] - beta[None, :], axis=1)
    k = int(np.argmin(viol))
    return float(a[k]), max(float(viol[k]), 0.0)


def solve_scalar_slack_qp(alpha, beta, a_nom, lo, hi, penalty):
    """Exact minimiser of (a - a_nom)^2 + K max(0, max_i(alpha_i a - beta_i)) on [lo, hi].

    Returns (a, slack). Convex, piecewise quadratic: candidates are the clipped stationary points of
    each piece (a_nom and a_nom - K alpha_i / 2), the breakpoints of the max, and the box ends.
    """
    alpha, beta = np.asarray(alpha, float), np.asarray(beta, float)
    cands = [a_nom, lo, hi]
    cands += list(a_nom - 0.5 * penalty * alpha)
    nz = np.abs(alpha) > 1e-15
    cands += list(beta[nz] / alpha[nz])  # where a constraint becomes active (max(.,0) breakpoint)
    ai, bi = alpha[:, None], beta[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = (bi - bi.T) / (ai - ai.T)  # pairwise intersections of the lines
    cands += list(cross[np.isfinite(cross)])
    a = np.clip(np.array(cands, float), lo, hi)
    viol = np.maximum(0.0, np.max(alpha[None, :] * a[:, None] - beta[None, :], axis=1))
    cost = (a - a_nom) ** 2 + penalty * viol
    k = int(np.argmin(cost))
    return float(a[k]), float(viol[k])


@register_filter("qp")
class CbfQpFilter(SafetyFilter):
    """Cheng et al.'s robust QP CBF filter (module docstring for the math).

    Constructor arguments are the `filter.*` config keys:
      gamma_b: decay rate of the discrete-time condition
      H: the half-planes (k, n) of `h_i(s) = b_i - H_i s` (None: the system's `default_qp_halfplanes()`)
      offsets: `b` (k,) (None: the system's `default_qp_offsets()` when H is None, else ones)
      infeasible: "max-margin" (hard constraints; the max-margin action of the box when none holds) or "slack"
        (Cheng et al.'s slack QP, weight `slack_penalty`); both in the action box's units-free coordinates
      slack_penalty: K, the weight of the one slack of the "slack" form (per unit of a condition's violation,
        against a correction measured in box half-widths)
      certify_k_delta: the interval width (posterior stds) a certified step must hold for (None: the model's
        `k_delta`); the action is still chosen with the model's interval, and a step whose action fails the
        wider conditions is applied uncertified, status "weak" (ddpg-qp: 2, the action chosen at 1.5)
      fault_rate, fault_kinds, fault_seed: seeded fault injection into every solve (tests)
      fast_path: as for every filter (sosrl.filters.base, 'The fast path')
    """

    def __init__(
        self,
        system,
        model,
        gamma_b: float = 0.5,
        H=None,
        slack_penalty: float = 1e6,
        fault_rate: float = 0.0,
        fault_kinds=("raise", "nan", "check"),
        fault_seed: int = 0,
        offsets=None,
        infeasible: str = "max-margin",
        certify_k_delta: float | None = None,
        fast_path: bool | None = None,
    ):
        super().__init__(system, model, fast_path)
        if certify_k_delta is not None and not (np.isfinite(certify_k_delta) and certify_k_delta > 0):
            raise ValueError(f"filter.certify_k_delta must be > 0 (or null), got {certify_k_delta!r}")
        self.certify_k_delta = None if certify_k_delta is None else float(certify_k_delta)
        if infeasible not in QP_INFEASIBLE:
            raise ValueError(f"filter.infeasible must be one of {', '.join(QP_INFEASIBLE)}, got {infeasible!r}")
        self.infeasible = infeasible
        self.injector = None
        if fault_rate:
            from sosrl.sos.solvers import FaultInjector  # seeded fault injection, shared with the SOS filter

            bad = [k for k in fault_kinds if k not in QP_FAULT_KINDS]
            if bad:
                raise ValueError(f"filter.fault_kinds for the QP filter must be among {QP_FAULT_KINDS}, got {bad}")
            self.injector = FaultInjector(fault_rate, tuple(fault_kinds), fault_seed)
        if not (0 < gamma_b <= 1):
            raise ValueError(f"filter.gamma_b must be in (0, 1], got {gamma_b}")
        if not (np.isfinite(slack_penalty) and slack_penalty > 0):
            raise ValueError(f"filter.slack_penalty must be > 0, got {slack_penalty}")
        self.H = system.default_qp_halfplanes() if H is None else np.asarray(H, float)
        if self.H.ndim != 2 or self.H.shape[1] != system.state_dim:
            raise ValueError(f"filter.H must be (k, {system.state_dim}), got {self.H.shape}")
        if offsets is None:
            offsets = system.default_qp_offsets() if H is None else np.ones(len(self.H))
        self.b = np.asarray(offsets, float).reshape(-1)
        if self.b.shape != (len(self.H),) or not np.all(np.isfinite(self.b)):
            raise ValueError(
                f"filter.offsets must be {len(self.H)} finite numbers (one per row of filter.H), got {offsets!r}"
            )
        self.gamma_b = float(gamma_b)
        self.penalty = float(slack_penalty)
        self.m = system.action_dim
        self._qp: SlackQp | HardQp | None = None
        self._lp: MaxMarginLp | None = None
        if self.m > 1 and infeasible == "slack":
            self._qp = SlackQp(len(self.H), -np.ones(self.m), np.ones(self.m), self.penalty)
        elif self.m > 1:
            self._qp = HardQp(len(self.H), self.low, self.high, self.half)
            self._lp = MaxMarginLp(len(self.H), self.low, self.high)

    @property
    def certificate_k_delta(self) -> float:
        kd = float(self.model.k_delta)
        return kd if self.certify_k_delta is None else max(kd, self.certify_k_delta)

    def _barrier_value(self, state):
        return float(np.min(self.b - self.H @ state))

    def constraints_at(self, state, a_nom=None, k_delta: float | None = None, wrapped: bool = False):
        """(alpha (k, m) or (k,) for one action, beta (k,)): the CBF conditions as alpha_i a <= beta_i at the
        (wrapped) state, with the model's interval at `k_delta` posterior stds (default the model's). `wrapped`:
        the state is already wrapped (`wrap_state`), as inside `certify`."""
        if wrapped:
            return self._constraints(state, a_nom, k_delta)
        return self._constraints(self.system.wrap_state(np.asarray(state, float).reshape(-1)), a_nom, k_delta)

    def _constraints(self, state, a_nom, k_delta: float | None = None):
        """`constraints_at` at an already wrapped state (the fast path skips wrapping it again)."""
        if self.fast_path and isinstance(self.model, LearnedModel):
            st = self.model.step_model(state, a_nom, k_delta=k_delta, fast=True, wrapped=True)
        else:
            st = self.model.step_model(state, a_nom, k_delta=k_delta)
        h_now = self.b - self.H @ state
        if np.ndim(st.e) == 1:  # one uncertainty direction
            w_mid, w_rad = 0.5 * (st.w_lo + st.w_hi), 0.5 * (st.w_hi - st.w_lo)
            robust = np.abs(self.H @ st.e) * w_rad
            nxt = st.c + st.e * w_mid
        else:  # k directions: sum_j |H_i E_j| w_rad_j
            w_mid, w_rad = 0.5 * (st.lo + st.hi), 0.5 * (st.hi - st.lo)
            robust = np.abs(self.H @ st.E) @ w_rad
            nxt = st.c + st.E @ w_mid
        alpha = self.H @ st.B
        if self.m == 1:
            alpha = alpha.reshape(-1)
        beta = self.b - self.H @ nxt - robust - (1 - self.gamma_b) * h_now
        return alpha, beta

    def _batch(self, S, A):
        """`filter_batch`: the scalar closed form over all states at once where it applies (sosrl.filters.qp_batch)."""
        from sosrl.filters.qp_batch import qp_batch

        return qp_batch(self, S, A)

    def _certify(self, state, a_nom):
        res = self._decide(state, a_nom)
        kc = self.certificate_k_delta
        if not res.certified or kc == float(self.model.k_delta):
            return res
        # the certificate's own interval: the chosen action must meet every condition with W at certify_k_delta
        alpha, beta = self._constraints(state, a_nom, k_delta=kc)
        a = res.action if self.m > 1 else float(res.action[0])
        margin = float(np.min(beta - alpha @ a)) if self.m > 1 else float(np.min(beta - alpha * a))
        if margin >= -CHECK_TOL:
            return res
        return dataclasses.replace(res, certified=False, status="weak", extra={**res.extra, "certify_margin": margin})

    def _decide(self, state, a_nom):
        """Cheng et al.'s decision with the model's interval (the module docstring)."""
        alpha, beta = self._constraints(state, a_nom)
        if self.fast_path and self.m == 1 and self.infeasible == "max-margin" and self.injector is None:
            from sosrl.filters.qp_batch import scalar_decision

            res = scalar_decision(self, state, a_nom, alpha, beta)  # the common case on plain floats
            if res is not None:
                return res
        if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(beta))):
            a = self.clip(np.zeros_like(a_nom))
            hval = self._barrier_value(state)
            return self.make_result(
                a, a_nom, hval, float("nan"), "nonfinite_data", intervened=True, fallback=True, solver_failure=True
            )
        if self.m > 1:
            return self._certify_qp(state, a_nom, alpha, beta)
        inject = self.injector.draw() if self.injector is not None else None
        lo, hi = float(self.low[0]), float(self.high[0])
        try:
            if inject == "raise":
                raise RuntimeError("injected solver exception")
            if self.infeasible == "slack":  # in box coordinates u = (a - c) / h: alpha a = (alpha h) u + alpha c
                c, h = float(self.centre[0]), float(self.half[0])
                u, slack = solve_scalar_slack_qp(
                    alpha * h, beta - alpha * c, (float(a_nom[0]) - c) / h, -1.0, 1.0, self.penalty
                )
                a = min(max(c + h * u, lo), hi)
            else:
                a, slack = solve_scalar_cbf_qp(alpha, beta, float(a_nom[0]), lo, hi)
            if inject == "nan":
                a = float("nan")
        except Exception as err:
            return self._fallback(state, a_nom, alpha, beta, f"exception:{type(err).__name__}")
        if not np.isfinite(a):
            return self._fallback(state, a_nom, alpha, beta, "nonfinite_solution")
        # a-posteriori check of the returned action against the constraints themselves
        viol = float(np.max(alpha * a - beta))
        if inject == "check" or viol > slack + CHECK_TOL or not (lo - 1e-12 <= a <= hi + 1e-12):
            return self._fallback(state, a_nom, alpha, beta, "check_failed")
        slack = slack if slack > SLACK_TOL else 0.0
        margin = float(np.min(beta - alpha * a))
        return self._solved(state, a_nom, np.array([a]), margin, slack <= SLACK_TOL, slack)

    def _certify_qp(self, state, a_nom, alpha, beta):
        """Several actions: the slack QP solved by Clarabel, checked a posteriori."""
        inject = self.injector.draw() if self.injector is not None else None
        a_box = self.clip(np.asarray(a_nom, float))
        if inject is None and np.max(alpha @ a_box - beta) <= 0.0:
            # the (box-clipped) proposal meets every constraint: it is the QP's minimiser, returned exactly
            hval = self._barrier_value(state)
            return self.make_result(a_box, a_nom, hval, float(np.min(beta - alpha @ a_box)), "optimal", certified=True)
        try:
            if inject == "raise":
                raise RuntimeError("injected solver exception")
            a, t, ok, status = self._solve_several(alpha, beta, np.asarray(a_nom, float))
            if inject == "nan":
                a = np.full(self.m, np.nan)
        except Exception as err:  # any solver exception is a declared fault
            return self._fallback(state, a_nom, alpha, beta, f"exception:{type(err).__name__}")
        if not ok:
            return self._fallback(state, a_nom, alpha, beta, f"status:{status}")
        if not (np.all(np.isfinite(a)) and np.isfinite(t)):
            return self._fallback(state, a_nom, alpha, beta, "nonfinite_solution")
        inside = bool(np.all(a >= self.low - 1e-7) and np.all(a <= self.high + 1e-7))
        a = self.clip(a)
        viol = float(np.max(alpha @ a - beta))
        # a-posteriori check: the action meets every constraint up to the slack the solver reported
        if inject == "check" or not inside or viol > max(t, 0.0) + CHECK_TOL:
            return self._fallback(state, a_nom, alpha, beta, "check_failed")
        slack = viol if viol > SLACK_TOL else 0.0
        return self._solved(state, a_nom, a, float(np.min(beta - alpha @ a)), slack == 0.0, slack)

    def _solved(self, state, a_nom, action, margin: float, certified: bool, slack: float):
        """The result of a solve that passed its a-posteriori check: certified, or "slack" with the violation left."""
        status = "optimal" if certified else "slack"
        return self.make_result(
            action, a_nom, self._barrier_value(state), margin, status, certified=certified, slack=slack
        )

    def _solve_several(self, alpha, beta, a_nom):
        """Several actions: `(a, t, ok, status)`, t the slack (0 when every condition holds)."""
        if self.infeasible == "slack":  # box coordinates u = (a - c) / h
            A = alpha * self.half[None, :]
            u, t, ok, status = self._qp.solve(A, beta - alpha @ self.centre, (a_nom - self.centre) / self.half)
            return self.centre + self.half * u, t, ok, status
        a_mm, margin, ok, status = self._lp.solve(alpha, beta)
        if not ok:
            return a_mm, 0.0, ok, status
        if margin < QP_TIGHTEN:  # no action meets every condition (with the QP's tightening): the max-margin one
            return a_mm, max(-margin, 0.0), True, status
        a, ok, status = self._qp.solve(alpha, beta, a_nom)
        return a, 0.0, ok, status

    def _fallback(self, state, a_nom, alpha, beta, status):
        """Declared fallback after a solver fault: the max-margin action on a grid of the action box."""
        grid = fallback_actions(self.low, self.high)
        A = np.asarray(alpha, float).reshape(len(beta), -1)
        margins = np.min(beta[None, :] - grid @ A.T, axis=1)
        k = int(np.argmax(margins))
        action = grid[k].copy()
        return self.make_result(
            action,
            a_nom,
            self._barrier_value(state),
            float(margins[k]),
            status,
            fallback=True,
            solver_failure=True,
            slack=max(0.0, -float(margins[k])),
        )
