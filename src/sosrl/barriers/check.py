"""Independent dense check of a synthesized barrier: every state of C has a robustly safe action.

On a grid of `C = {h_i >= 0 for all i}`, at each state `s` the model's one-step form `s+ = c + B a + e w`
(`c = F(s)`, `B = G(s)`, `w in [w_lo, w_hi]`) is handed to the exact scalar oracle
:func:`sosrl.barriers.oracle.exact_safe_actions`, which returns the actions in `[a_low, a_high]` with
`h_i(s+) >= (1 - gamma) h_i(s)` for every `w` and every `i`. The fraction of grid states with a
non-empty set must be 1. The backup controller stored with the barrier is checked the same way.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.polynomial import Polynomial, coordinate_bounds
from sosrl.systems.base import AffineStep

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CheckResult:
    """Fractions over the grid states of C (both must be 1 for a valid certificate)."""

    n_states: int
    fraction_feasible: float         # states with some action in [a_low, a_high] that is robustly safe
    fraction_backup: float           # states where the stored backup action is robustly safe
    worst_states: np.ndarray         # up to 10 failing states (N, n)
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


def dense_check(barrier: PolynomialBarrier, model, n: tuple[int, ...] = (81, 161), constraints=None,
                a_low: float | None = None, a_high: float | None = None) -> CheckResult:
    """Check the barrier on a grid of `n[k]` nodes per state coordinate over the model's box (states in C only).

    The box is the model's, narrowed to where the constraints bound a coordinate (`c - a x_k^2 >= 0`).
    `constraints`: polynomials that must be >= 0 on C (default the model's constraint polynomials).
    """
    from sosrl.barriers.oracle import exact_safe_actions

    if constraints is None:
        constraints = list(model.constraints)
    lo, hi = np.asarray(model.box_lo, float).copy(), np.asarray(model.box_hi, float).copy()
    for k, b in coordinate_bounds(constraints, lo, hi).items():
        lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
    if len(n) != len(lo):
        raise ValueError(f"dense check grid needs {len(lo)} node counts, got {tuple(n)}")
    axes = [np.linspace(lo[k], hi[k], n[k]) for k in range(len(lo))]
    S = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))
    S = S[barrier.value(S) >= 0]
    a_low = float(model.action_low[0]) if a_low is None else a_low
    a_high = float(model.action_high[0]) if a_high is None else a_high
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
