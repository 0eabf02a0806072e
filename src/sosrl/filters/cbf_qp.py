"""The QP control-barrier filter of Cheng et al. 2019 (AAAI), DESIGN.md 4.1, solved exactly.

Linear barriers `h_i(s) = 1 - H_i s` (default: the system's `default_qp_halfplanes()`; the pendulum's
`H = [+-1, +-0.05]` is Cheng et al.'s |theta| + 0.05 |thetadot| <= 1), the
discrete-time condition `h_i(s+) >= (1 - gamma_b) h_i(s)` with `s+ = c + B a + e w_mid` (nominal plus
GP mean) and the robust margin `|H_i e| w_rad` (`w_rad = k_delta sigma`, half the model's interval):

    min_a,t  ||a - a_nom||^2 + K t   s.t.  alpha_i a <= beta_i + t,  t >= 0,  a in [a_min, a_max]

with `alpha_i = H_i B`, `beta_i = 1 - H_i(c + e w_mid) - |H_i e| w_rad - (1 - gamma_b) h_i(s)`. For a scalar
action the objective is a convex piecewise quadratic in `a`; its minimiser is one of the stationary
points of the pieces or the breakpoints, so the QP is solved exactly by evaluating those candidates.
`t > 0` is reported as slack and the step is uncertified.
"""
from __future__ import annotations

import numpy as np

from sosrl.filters.base import FilterResult, SafetyFilter, register_filter

#: slack below this counts as zero (the constraints hold to numerical precision)
SLACK_TOL = 1e-9
#: the a-posteriori check: the returned action must meet every constraint to within slack + this
CHECK_TOL = 1e-7
#: the faults a closed-form solve can have: it raises, returns NaN, or fails the a-posteriori check
QP_FAULT_KINDS = ("raise", "nan", "check")
#: actions tried by the fallback (the max-margin action on a grid of the torque box)
FALLBACK_GRID = 301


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
    """Cheng et al.'s robust QP CBF filter for one action dimension."""

    def __init__(self, system, model, gamma_b: float = 0.5, H=None, slack_penalty: float = 1e6,
                 fault_rate: float = 0.0, fault_kinds=("raise", "nan", "check"), fault_seed: int = 0):
        super().__init__(system, model)
        self.injector = None
        if fault_rate:
            from sosrl.sos.solvers import FaultInjector  # seeded fault injection, shared with the SOS filter
            bad = [k for k in fault_kinds if k not in QP_FAULT_KINDS]
            if bad:
                raise ValueError(f"filter.fault_kinds for the QP filter must be among {QP_FAULT_KINDS}, got {bad}")
            self.injector = FaultInjector(fault_rate, tuple(fault_kinds), fault_seed)
        if system.action_dim != 1:
            raise ValueError("the QP filter's exact solver handles one action dimension")
        if not (0 < gamma_b <= 1):
            raise ValueError(f"filter.gamma_b must be in (0, 1], got {gamma_b}")
        if not (np.isfinite(slack_penalty) and slack_penalty > 0):
            raise ValueError(f"filter.slack_penalty must be > 0, got {slack_penalty}")
        self.H = system.default_qp_halfplanes() if H is None else np.asarray(H, float)
        if self.H.ndim != 2 or self.H.shape[1] != system.state_dim:
            raise ValueError(f"filter.H must be (k, {system.state_dim}), got {self.H.shape}")
        self.gamma_b = float(gamma_b)
        self.penalty = float(slack_penalty)

    def barrier_value(self, state):
        return float(np.min(1.0 - self.H @ state))

    def constraints_at(self, state, a_nom=None):
        """(alpha (k,), beta (k,)): the CBF conditions as alpha_i a <= beta_i at this state."""
        st = self.model.step_model(state, a_nom)
        w_mid, w_rad = 0.5 * (st.w_lo + st.w_hi), 0.5 * (st.w_hi - st.w_lo)
        h_now = 1.0 - self.H @ state
        alpha = (self.H @ st.B).reshape(-1)
        beta = 1.0 - self.H @ (st.c + st.e * w_mid) - np.abs(self.H @ st.e) * w_rad - (1 - self.gamma_b) * h_now
        return alpha, beta

    def _certify(self, state, a_nom):
        alpha, beta = self.constraints_at(state, a_nom)
        if not (np.all(np.isfinite(alpha)) and np.all(np.isfinite(beta))):
            a = self.clip(np.zeros_like(a_nom))
            return FilterResult(action=a, proposed=a_nom, intervened=True, certified=False,
                                barrier_value=self.barrier_value(state), margin=float("nan"),
                                status="nonfinite_data", solve_time_s=0.0, fallback=True, solver_failure=True)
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
        return FilterResult(action=action, proposed=a_nom, intervened=self.intervened(action, a_nom),
                            certified=certified, barrier_value=self.barrier_value(state), margin=margin,
                            status="optimal" if certified else "slack", solve_time_s=0.0, slack=slack)

    def _fallback(self, state, a_nom, alpha, beta, status):
        """Declared fallback after a solver fault: the max-margin action on a grid of the torque box."""
        grid = np.linspace(self.low[0], self.high[0], FALLBACK_GRID)
        margins = np.min(beta[None, :] - alpha[None, :] * grid[:, None], axis=1)
        k = int(np.argmax(margins))
        action = np.array([grid[k]])
        return FilterResult(action=action, proposed=a_nom, intervened=self.intervened(action, a_nom),
                            certified=False, barrier_value=self.barrier_value(state), margin=float(margins[k]),
                            status=status, solve_time_s=0.0, fallback=True, solver_failure=True,
                            slack=max(0.0, -float(margins[k])))
