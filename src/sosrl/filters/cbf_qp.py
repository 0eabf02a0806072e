"""The QP control-barrier filter of Cheng et al. 2019 (AAAI), docs/method.md, 'QP filter'.

Linear barriers `h_i(s) = b_i - H_i s` (default: the system's `default_qp_halfplanes()` and
`default_qp_offsets()`, `b = 1` unless the system says otherwise; the pendulum's `H = [+-1, +-0.05]`,
`b = 1` is Cheng et al.'s |theta| + 0.05 |thetadot| <= 1), the discrete-time condition
`h_i(s+) >= (1 - gamma_b) h_i(s)` with `s+ = c + B a + E w_mid` (nominal plus GP mean) and the robust
margin `sum_j |H_i E_j| w_rad_j` (`w_rad = k_delta sigma`, half the model's interval along direction j):

    min_a,t  ||a - a_nom||^2 + K t   s.t.  alpha_i a <= beta_i + t,  t >= 0,  a in [a_min, a_max]

with `alpha_i = H_i B`, `beta_i = b_i - H_i(c + E w_mid) - sum_j |H_i E_j| w_rad_j - (1 - gamma_b) h_i(s)`.
For a scalar action the objective is a convex piecewise quadratic in `a`; its minimiser is one of the
stationary points of the pieces or the breakpoints, so the QP is solved exactly by evaluating those
candidates. For several actions it is a real QP, built once as a Drake `MathematicalProgram` (Clarabel)
whose coefficients are updated per step; its constraints are tightened by `QP_TIGHTEN` in the solve so the
interior-point solution meets the untightened ones, and the returned action is checked against them a
posteriori. `t > 0` is reported as slack and the step is uncertified.

A step from outside the polytope `P = {h_i >= 0 for every i}` is *recovering*, not certified (the contract's
semantics, sosrl.filters.base): there `h_i(s+) >= (1 - gamma_b) h_i(s)` allows `h_i(s+) < 0`. The QP enforces
no walls (its conditions stay Cheng et al.'s linear ones), so a certified step ends in `P` for `d` in the
model's interval, and inside the constraint set exactly when `P` lies inside it (the pendulum's diamond does).
"""

from __future__ import annotations

import numpy as np
from pydrake.solvers import ClarabelSolver, CommonSolverOption, MathematicalProgram, SolverOptions

from sosrl.filters.base import FilterResult, SafetyFilter, register_filter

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


def box_grid(low, high, n_points: int = FALLBACK_GRID) -> np.ndarray:
    """About n_points actions (N, m) on a tensor grid of the box [low, high] (m = 1: exactly n_points)."""
    low, high = np.atleast_1d(np.asarray(low, float)), np.atleast_1d(np.asarray(high, float))
    m = len(low)
    g = n_points if m == 1 else max(3, round(n_points ** (1.0 / m)))
    axes = [np.linspace(lo, hi, g) for lo, hi in zip(low, high)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, m)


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
      slack_penalty: K, the weight of the one slack
      fault_rate, fault_kinds, fault_seed: seeded fault injection into every solve (tests)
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
    ):
        super().__init__(system, model)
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
        self._qp = SlackQp(len(self.H), self.low, self.high, self.penalty) if self.m > 1 else None

    def _barrier_value(self, state):
        return float(np.min(self.b - self.H @ state))

    def constraints_at(self, state, a_nom=None):
        """(alpha (k, m) or (k,) for one action, beta (k,)): the CBF conditions as alpha_i a <= beta_i at the
        (wrapped) state."""
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        st = self.model.step_model(state, a_nom)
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

    def _certify(self, state, a_nom):
        alpha, beta = self.constraints_at(state, a_nom)
        if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(beta))):
            a = self.clip(np.zeros_like(a_nom))
            return FilterResult(
                action=a,
                proposed=a_nom,
                intervened=True,
                certified=False,
                barrier_value=self._barrier_value(state),
                margin=float("nan"),
                status="nonfinite_data",
                solve_time_s=0.0,
                fallback=True,
                solver_failure=True,
            )
        if self.m > 1:
            return self._certify_qp(state, a_nom, alpha, beta)
        inject = self.injector.draw() if self.injector is not None else None
        lo, hi = float(self.low[0]), float(self.high[0])
        try:
            if inject == "raise":
                raise RuntimeError("injected solver exception")
            a, slack = solve_scalar_slack_qp(alpha, beta, float(a_nom[0]), lo, hi, self.penalty)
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
        action = np.array([a])
        margin = float(np.min(beta - alpha * a))
        certified = slack <= SLACK_TOL
        return FilterResult(
            action=action,
            proposed=a_nom,
            intervened=self.intervened(action, a_nom),
            certified=certified,
            barrier_value=self._barrier_value(state),
            margin=margin,
            status="optimal" if certified else "slack",
            solve_time_s=0.0,
            slack=slack,
        )

    def _certify_qp(self, state, a_nom, alpha, beta):
        """Several actions: the slack QP solved by Clarabel, checked a posteriori."""
        inject = self.injector.draw() if self.injector is not None else None
        a_box = self.clip(np.asarray(a_nom, float))
        if inject is None and np.max(alpha @ a_box - beta) <= 0.0:
            # the (box-clipped) proposal meets every constraint: it is the QP's minimiser, returned exactly
            return FilterResult(
                action=a_box,
                proposed=a_nom,
                intervened=self.intervened(a_box, a_nom),
                certified=True,
                barrier_value=self._barrier_value(state),
                margin=float(np.min(beta - alpha @ a_box)),
                status="optimal",
                solve_time_s=0.0,
            )
        try:
            if inject == "raise":
                raise RuntimeError("injected solver exception")
            a, t, ok, status = self._qp.solve(alpha, beta, np.asarray(a_nom, float))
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
        certified = slack == 0.0
        return FilterResult(
            action=a,
            proposed=a_nom,
            intervened=self.intervened(a, a_nom),
            certified=certified,
            barrier_value=self._barrier_value(state),
            margin=float(np.min(beta - alpha @ a)),
            status="optimal" if certified else "slack",
            solve_time_s=0.0,
            slack=slack,
        )

    def _fallback(self, state, a_nom, alpha, beta, status):
        """Declared fallback after a solver fault: the max-margin action on a grid of the action box."""
        grid = box_grid(self.low, self.high)
        A = np.asarray(alpha, float).reshape(len(beta), -1)
        margins = np.min(beta[None, :] - grid @ A.T, axis=1)
        k = int(np.argmax(margins))
        action = grid[k].copy()
        return FilterResult(
            action=action,
            proposed=a_nom,
            intervened=self.intervened(action, a_nom),
            certified=False,
            barrier_value=self._barrier_value(state),
            margin=float(margins[k]),
            status=status,
            solve_time_s=0.0,
            fallback=True,
            solver_failure=True,
            slack=max(0.0, -float(margins[k])),
        )
