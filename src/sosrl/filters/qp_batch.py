"""The QP filter at many states at once (`CbfQpFilter.filter_batch`, sosrl.filters.base 'Batches').

One action, the "max-margin" form, no fault injection, no second certificate interval: the model's intervals for
all states at once (`batch_intervals`), each state's conditions `alpha_i a <= beta_i` by the filter's own code,
and the scalar closed form (the proposal clipped to the feasible interval) over all states in array operations
that repeat the one-state operations (divisions, minima, maxima, clips: exact, so the answers are the one-state
answers bit for bit); a state whose feasible interval is empty gets the max-margin action by the one-state
function. A state whose data are not finite or whose action fails the a-posteriori check takes the one-state
path. Other forms: `certify` state by state with
the intervals computed first.
"""

from __future__ import annotations

import math

import numpy as np

from sosrl.filters.base import INTERVENTION_TOL, BatchResult, FilterResult
from sosrl.filters.batch import batch_intervals, prime_interval, primed
from sosrl.models.learned import LearnedModel

#: the a-posteriori check's tolerances of the one-state path (sosrl.filters.cbf_qp)
_BOX_TOL = 1e-12


def vectorized(flt) -> bool:
    """Whether `qp_batch` computes the filter's answers in array operations (module docstring)."""
    return bool(
        flt.fast_path
        and isinstance(flt.model, LearnedModel)
        and flt.m == 1
        and flt.infeasible == "max-margin"
        and flt.injector is None
        and flt.certificate_k_delta == float(flt.model.k_delta)
    )


def qp_batch(flt, S: np.ndarray, A: np.ndarray) -> BatchResult:
    """The QP filter's answers at wrapped states S (N, n) for proposals A (N, 1) (module docstring)."""
    if not vectorized(flt):
        return primed(flt, S, A)
    from sosrl.filters.cbf_qp import CHECK_TOL, SLACK_TOL, solve_scalar_cbf_qp

    N = len(S)
    ivs = batch_intervals(flt.model, S)
    alpha, beta, h_now = _conditions(flt, S, A, ivs)
    lo, hi = float(flt.low[0]), float(flt.high[0])
    a_nom = A[:, 0]
    finite = np.all(np.isfinite(alpha), axis=1) & np.all(np.isfinite(beta), axis=1)
    up, down, flat = alpha > 0, alpha < 0, alpha == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = beta / alpha
    r_up = np.min(np.where(up, ratio, np.inf), axis=1)
    r_dn = np.max(np.where(down, ratio, -np.inf), axis=1)
    # Python's min(x, y) is y when y < x, else x; max(x, y) is y when y > x, else x (as the one-state code)
    upper = np.where(up.any(axis=1), np.where(r_up < hi, r_up, hi), hi)
    lower = np.where(down.any(axis=1), np.where(r_dn > lo, r_dn, lo), lo)
    feasible = finite & (lower <= upper) & ~np.any(flat & (beta < 0), axis=1)
    x = np.where(lower > a_nom, lower, a_nom)
    act = np.where(feasible, np.where(upper < x, upper, x), 0.0)
    slack = np.zeros(len(S))
    for row in np.flatnonzero(finite & ~feasible):  # no action meets every condition: the max-margin action
        i = int(row)
        act[i], slack[i] = solve_scalar_cbf_qp(alpha[i], beta[i], float(a_nom[i]), lo, hi)
    viol = np.max(alpha * act[:, None] - beta, axis=1)
    ok = finite & ~(viol > slack + CHECK_TOL) & (act >= lo - _BOX_TOL) & (act <= hi + _BOX_TOL)
    slack = np.where(slack > SLACK_TOL, slack, 0.0)
    margins = np.min(beta - alpha * act[:, None], axis=1)
    barrier = np.min(h_now, axis=1)
    clipped = np.clip(a_nom, lo, hi)
    intervened = np.abs(act - clipped) / flt.half[0] > INTERVENTION_TOL
    decided = slack <= SLACK_TOL  # certified by the conditions; a step from outside the polytope is recovering
    recovering = ~(barrier >= 0.0)
    statuses = np.where(decided, np.where(recovering, "recovering", "optimal"), "slack").astype(object)
    actions = act[:, None].copy()
    certified = decided & ~recovering
    fallbacks, failures = np.zeros(N, bool), np.zeros(N, bool)
    for row in np.flatnonzero(~ok):  # the one-state path: the declared fallback, non-finite data
        i = int(row)
        prime_interval(flt.model, S[i], ivs[i])
        r = flt.certify(S[i], A[i])
        actions[i], certified[i], recovering[i], intervened[i] = r.action, r.certified, r.recovering, r.intervened
        margins[i], barrier[i], statuses[i] = r.margin, r.barrier_value, r.status
        slack[i], fallbacks[i], failures[i] = r.slack, r.fallback, r.solver_failure
    if N:  # the model remembers the last state's interval, as after the calls one by one
        prime_interval(flt.model, S[-1], ivs[-1])
    return BatchResult(
        actions=actions,
        certified=certified,
        recovering=recovering,
        intervened=intervened,
        margins=margins,
        barrier_values=barrier,
        statuses=[str(v) for v in statuses],
        slacks=slack,
        fallbacks=fallbacks,
        solver_failures=failures,
    )


def _conditions(flt, S: np.ndarray, A: np.ndarray, ivs: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(alpha, beta, h(s)) (N, k) of every state, as `CbfQpFilter._constraints` computes them for one: the
    matrix products per state, the elementwise rest over all states (one uncertainty direction; several: the
    filter's own code per state)."""
    N, k, H = len(S), len(flt.H), flt.H
    model = flt.model
    if model.k > 1:
        alpha, beta = np.empty((N, k)), np.empty((N, k))
        for i, (s, a, iv) in enumerate(zip(S, A, ivs)):
            prime_interval(model, s, iv)
            alpha[i], beta[i] = flt.constraints_at(s, a, wrapped=True)
        return alpha, beta, np.array([flt.b - H @ s for s in S]).reshape(N, k)
    nominal = [flt.system.nominal_affine(s) for s in S]
    e = model.e
    mean0 = np.array([iv.mean0 for iv in ivs])
    mean1 = np.array([iv.mean1 for iv in ivs]).reshape(N, -1)
    hw = np.array([iv.halfwidth for iv in ivs])
    c = np.array([cb[0] for cb in nominal]) + e[None, :] * mean0[:, None]  # the step's c + e mean0
    B = np.array([cb[1] for cb in nominal]) + e[None, :, None] * mean1[:, None, :]  # B + outer(e, mean1)
    w_lo, w_hi = -hw, hw
    w_mid, w_rad = 0.5 * (w_lo + w_hi), 0.5 * (w_hi - w_lo)
    robust = np.abs(H @ e)[None, :] * w_rad[:, None]
    nxt = c + e[None, :] * w_mid[:, None]
    alpha = np.array([(H @ B[i]).reshape(-1) for i in range(N)]).reshape(N, k)
    Hn = np.array([H @ nxt[i] for i in range(N)]).reshape(N, k)
    h_now = flt.b[None, :] - np.array([H @ s for s in S]).reshape(N, k)
    beta = flt.b[None, :] - Hn - robust - (1 - flt.gamma_b) * h_now
    prime_interval(model, S[-1], ivs[-1])
    return alpha, beta, h_now


def scalar_decision(flt, state: np.ndarray, a_nom: np.ndarray, alpha: np.ndarray, beta: np.ndarray):
    """One state's QP decision (one action, "max-margin" form) on plain floats, when the proposal clipped to the
    feasible interval is the answer: the `FilterResult` of `CbfQpFilter._decide`, bit for bit, or None where that
    path must decide (non-finite data, no feasible action, a failed a-posteriori check, or a zero among the
    ratios and margins, whose sign a numpy reduction may choose differently from Python's min and max)."""
    from sosrl.filters.cbf_qp import CHECK_TOL

    al, be = alpha.tolist(), beta.tolist()
    if not all(map(math.isfinite, al + be)) or any(y < 0 for x, y in zip(al, be) if x == 0):
        return None
    ups = [y / x for x, y in zip(al, be) if x > 0]
    dns = [y / x for x, y in zip(al, be) if x < 0]
    if 0.0 in ups or 0.0 in dns:
        return None
    lo, hi = float(flt.low[0]), float(flt.high[0])
    upper = min(hi, min(ups)) if ups else hi
    lower = max(lo, max(dns)) if dns else lo
    if not lower <= upper:
        return None
    a0 = float(a_nom[0])
    a = min(max(a0, lower), upper)
    viol = max(x * a - y for x, y in zip(al, be))
    margin = min(y - x * a for x, y in zip(al, be))
    if viol > 0.0 + CHECK_TOL or not (lo - 1e-12 <= a <= hi + 1e-12) or margin == 0.0:
        return None
    clipped = min(max(a0, lo), hi)
    return FilterResult(
        action=np.array([a]),
        proposed=a_nom,
        intervened=abs(a - clipped) / float(flt.half[0]) > INTERVENTION_TOL,
        certified=True,
        barrier_value=flt.barrier_value(state, wrapped=True),
        margin=margin,
        status="optimal",
        solve_time_s=0.0,
    )
