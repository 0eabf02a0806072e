"""Independent dense check of a synthesized barrier: every state of C has a robustly safe action.

On a grid of `C = {h_i >= 0 for all i}`, at each state `s` the model's one-step form `s+ = c + B a + e w`
(`c = F(s)`, `B = G(s)`, `w in [w_lo, w_hi]`) is handed to the exact scalar oracle
:func:`sosrl.filters.oracle.exact_safe_actions`, which returns the actions in `[a_low, a_high]` with
`h_i(s+) >= (1 - gamma) h_i(s)` for every `w` and every `i`. The fraction of grid states with a
non-empty set must be 1. The backup controller stored with the barrier is checked the same way.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.envs.base import AffineStep
from sosrl.polynomial import Polynomial

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CheckResult:
    """Fractions over the grid states of C (both must be 1 for a valid certificate)."""

    n_states: int
    fraction_feasible: float         # states with some action in [a_low, a_high] that is robustly safe
    fraction_backup: float           # states where the stored backup action is robustly safe
    worst_states: np.ndarray         # up to 10 failing states (N, 2)
    inside_constraints: bool         # every grid state of C satisfies the system's constraints

    @property
    def passed(self) -> bool:
        return self.n_states > 0 and self.fraction_feasible == 1.0 and self.inside_constraints


def model_step(model, state: np.ndarray) -> AffineStep:
    """The PolynomialModel at a known state as `s+ = c + B a + e w`."""
    s = np.asarray(state, float).reshape(1, -1)
    c = np.array([float(f(s)[0]) for f in model.F])
    B = np.array([[float(g(s)[0]) for g in row] for row in model.G])
    return AffineStep(c, B, np.asarray(model.e, float), float(model.w_lo), float(model.w_hi))


def backup_action(barrier: PolynomialBarrier, states: np.ndarray) -> np.ndarray | None:
    """kappa(s) = numerator(s) / denominator(s) from the barrier's metadata (None if not stored).

    A switched law (`pieces`) applies the first piece whose region polynomial is >= 0 at s."""
    ctrl = barrier.metadata.get("backup_controller")
    if not ctrl:
        return None
    S = np.atleast_2d(states)
    den = Polynomial.from_json(ctrl["denominator"])(S)
    if "pieces" in ctrl:
        out = np.full(len(S), np.nan)
        for piece in ctrl["pieces"]:
            todo = np.isnan(out) & (Polynomial.from_json(piece["region"])(S) >= 0)
            out[todo] = Polynomial.from_json(piece["numerator"])(S[todo]) / den[todo]
        return out
    return Polynomial.from_json(ctrl["numerator"])(S) / den


def dense_check(barrier: PolynomialBarrier, model, n: tuple[int, int] = (81, 161),
                thetadot_range: tuple[float, float] | None = None, constraints=None,
                a_low: float | None = None, a_high: float | None = None) -> CheckResult:
    """Check the barrier on an `n[0] x n[1]` grid of the bounding box of C (states in C only).

    The box is `theta in [-1, 1]` (clipped to the model's box) and `thetadot_range` (default the model's
    box). `constraints`: polynomials that must be >= 0 on C (default `1 - theta^2`).
    """
    from sosrl.filters.oracle import exact_safe_actions

    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)
    wr = thetadot_range or (lo[1], hi[1])
    th = np.linspace(max(lo[0], -1.0), min(hi[0], 1.0), n[0])
    wd = np.linspace(wr[0], wr[1], n[1])
    S = np.stack(np.meshgrid(th, wd, indexing="ij"), -1).reshape(-1, 2)
    S = S[barrier.value(S) >= 0]
    a_low = float(model.action_low[0]) if a_low is None else a_low
    a_high = float(model.action_high[0]) if a_high is None else a_high
    if constraints is None:
        constraints = [Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0}, ("theta", "thetadot"))]
    inside = bool(all(np.all(c(S) >= -1e-12) for c in constraints)) if len(S) else True
    kappa = backup_action(barrier, S) if len(S) else None
    feasible = np.zeros(len(S), bool)
    backup_ok = np.zeros(len(S), bool)
    for k, s in enumerate(S):
        step = model_step(model, s)
        safe = exact_safe_actions(barrier, s, step, a_low, a_high)
        feasible[k] = len(safe) > 0
        if kappa is not None and a_low <= kappa[k] <= a_high:
            backup_ok[k] = any(lo_ - 1e-9 <= kappa[k] <= hi_ + 1e-9 for lo_, hi_ in safe)
    nS = len(S)
    bad = S[~feasible][:10]
    if nS and not feasible.all():
        log.warning("dense check: %d of %d states of C have no robustly safe action", int((~feasible).sum()), nS)
    return CheckResult(nS, float(feasible.mean()) if nS else 0.0, float(backup_ok.mean()) if nS else 0.0,
                       bad, inside)
