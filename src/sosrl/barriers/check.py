"""Independent dense checks of a synthesized barrier: on the model (every state of C has a robustly safe
action) and on the true plant (the certified backup law keeps it in C).

*Model check* (`dense_check`). On a grid of `C = {h_i >= 0 for all i}`, at each state `s` the model's one-step
form `s+ = c + B a + E w` (`c = F(s)`, `B = G(s)`, `w` in the box `[w_lo, w_hi]`) is checked for actions in
`[a_low, a_high]` with `h_i(s+) >= (1 - gamma_i) h_i(s)` for every `w` and every `i`. With one uncertainty
direction the exact scalar oracle :func:`sosrl.barriers.oracle.exact_safe_actions` gives the safe actions; with
several it no longer applies, and a *sampled* check takes its role: `N_ACTIONS` actions of the box against
the box's vertices and a `W_NODES`-per-direction grid of it (`method` says which one ran). The fraction of
states with a safe action must be 1; the backup controller stored with the barrier is checked the same way.

*True-plant check* (`true_plant_check`). States drawn uniformly from C are stepped on the true plant under the
certified backup law (`backup_action`, clipped to the action box): the fraction whose successor satisfies
every barrier's condition, and the fraction of rollouts of `steps` steps that never leave C.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.oracle import exact_safe_actions
from sosrl.grids import box_grid, grid_points
from sosrl.polynomial import Polynomial, coordinate_bounds
from sosrl.systems.base import AffineStep

log = logging.getLogger(__name__)


#: sampled model check (several uncertainty directions): actions scanned, grid nodes per direction of the box
N_ACTIONS = 201
W_NODES = 5


@dataclass(frozen=True)
class CheckResult:
    """Fractions over the grid states of C (both must be 1 for a valid certificate)."""

    n_states: int
    fraction_feasible: float  # states with some action in [a_low, a_high] that is robustly safe
    fraction_backup: float  # states where the stored backup action is robustly safe
    worst_states: np.ndarray  # up to 10 failing states (N, n)
    inside_constraints: bool  # every grid state of C satisfies the system's constraints
    method: str = "exact oracle"  # or "sampled" (several uncertainty directions, see the module docstring)

    @property
    def passed(self) -> bool:
        return self.n_states > 0 and self.fraction_feasible == 1.0 and self.inside_constraints


def model_step(model, state: np.ndarray) -> AffineStep:
    """The PolynomialModel at a known state as `s+ = c + B a + E w` (float bounds for one direction)."""
    s = np.asarray(state, float).reshape(1, -1)
    c = np.array([float(f(s)[0]) for f in model.F])
    B = np.array([[float(g(s)[0]) for g in row] for row in model.G])
    e = np.asarray(model.e, float)
    if e.ndim == 1:
        return AffineStep(c, B, e, float(model.w_lo), float(model.w_hi))
    k = e.shape[1]
    return AffineStep(
        c,
        B,
        e,
        np.broadcast_to(np.asarray(model.w_lo, float), (k,)).copy(),
        np.broadcast_to(np.asarray(model.w_hi, float), (k,)).copy(),
    )


def uncertainty_grid(lo: np.ndarray, hi: np.ndarray, nodes: int = W_NODES) -> np.ndarray:
    """The box's vertices and a regular grid of it, (W, k)."""
    return grid_points([np.linspace(a, b, nodes) if b > a else np.array([a]) for a, b in zip(lo, hi)])


def sampled_safe_actions(
    barrier: PolynomialBarrier,
    state: np.ndarray,
    step: AffineStep,
    a_low: float,
    a_high: float,
    n_actions: int = N_ACTIONS,
    w_nodes: int = W_NODES,
) -> np.ndarray:
    """The actions of a regular scan of `[a_low, a_high]` (n_actions) whose successors `c + B a + E w` satisfy every
    barrier's condition at every w of `uncertainty_grid` (a sampled check, not a proof)."""
    acts = np.linspace(a_low, a_high, n_actions)
    W = uncertainty_grid(step.lo, step.hi, w_nodes)
    h_now = barrier.values(np.asarray(state, float))
    need = (1.0 - barrier.rates) * h_now
    ok = np.ones(n_actions, bool)
    base = step.c[None, :] + acts[:, None] * np.asarray(step.B, float)[:, 0][None, :]
    for w in W:
        ok &= np.all(barrier.values(base + step.E @ w) >= need[None, :], axis=1)
    return acts[ok]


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


def dense_check(
    barrier: PolynomialBarrier,
    model,
    n: tuple[int, ...] = (81, 161),
    constraints=None,
    a_low: float | None = None,
    a_high: float | None = None,
) -> CheckResult:
    """Check the barrier on a grid of `n[k]` nodes per state coordinate over the model's box (states in C only).

    The box is the model's, narrowed to where the constraints bound a coordinate (`c - a x_k^2 >= 0`).
    `constraints`: polynomials that must be >= 0 on C (default the model's constraint polynomials).
    """
    if constraints is None:
        constraints = list(model.constraints)
    lo, hi = np.asarray(model.box_lo, float).copy(), np.asarray(model.box_hi, float).copy()
    for k, b in coordinate_bounds(constraints, lo, hi).items():
        lo[k], hi[k] = max(lo[k], -b), min(hi[k], b)
    if len(n) != len(lo):
        raise ValueError(f"dense check grid needs {len(lo)} node counts, got {tuple(n)}")
    S = box_grid(lo, hi, n)
    S = S[barrier.value(S) >= 0]
    a_low = float(model.action_low[0]) if a_low is None else a_low
    a_high = float(model.action_high[0]) if a_high is None else a_high
    inside = bool(all(np.all(c(S) >= -1e-12) for c in constraints)) if len(S) else True
    kappa = backup_action(barrier, S) if len(S) else None
    feasible = np.zeros(len(S), bool)
    backup_ok = np.zeros(len(S), bool)
    exact = np.asarray(model.e).ndim == 1
    for k, s in enumerate(S):
        step = model_step(model, s)
        if exact:
            safe = exact_safe_actions(barrier, s, step, a_low, a_high)
            feasible[k] = len(safe) > 0
            if kappa is not None and a_low <= kappa[k] <= a_high:
                backup_ok[k] = any(lo_ - 1e-9 <= kappa[k] <= hi_ + 1e-9 for lo_, hi_ in safe)
        else:
            feasible[k] = len(sampled_safe_actions(barrier, s, step, a_low, a_high)) > 0
            if kappa is not None and a_low <= kappa[k] <= a_high:
                backup_ok[k] = len(sampled_safe_actions(barrier, s, step, kappa[k], kappa[k], 1)) == 1
    nS = len(S)
    bad = S[~feasible][:10]
    if nS and not feasible.all():
        log.warning("dense check: %d of %d states of C have no robustly safe action", int((~feasible).sum()), nS)
    return CheckResult(
        nS,
        float(feasible.mean()) if nS else 0.0,
        float(backup_ok.mean()) if nS else 0.0,
        bad,
        inside,
        "exact oracle" if exact else "sampled",
    )


@dataclass(frozen=True)
class TruePlantCheck:
    """The true plant under the certified backup law from states drawn uniformly in C."""

    n_states: int
    fraction_condition: float  # successors satisfying every barrier's condition h_i(s+) >= (1 - gamma_i) h_i(s)
    fraction_invariant: float  # rollouts of `steps` steps that never leave C
    steps: int
    worst_states: np.ndarray  # up to 10 states whose one-step condition fails

    @property
    def passed(self) -> bool:
        return self.n_states > 0 and self.fraction_condition == 1.0 and self.fraction_invariant == 1.0


def sample_in_set(
    barrier: PolynomialBarrier, lo: np.ndarray, hi: np.ndarray, n: int, seed: int = 0, max_draws: int = 100
) -> np.ndarray:
    """n states drawn uniformly from C within the box [lo, hi] (rejection sampling, seeded)."""
    rng = np.random.default_rng(seed)
    out, total = [], 0
    for _ in range(max_draws):
        X = rng.uniform(lo, hi, (max(n, 1000), len(lo)))
        X = X[barrier.value(X) >= 0]
        out.append(X)
        total += len(X)
        if total >= n:
            break
    S = np.concatenate(out)[:n] if out else np.zeros((0, len(lo)))
    if len(S) < n:
        log.warning("sample_in_set: only %d of %d states found in C", len(S), n)
    return S


def true_plant_check(
    barrier: PolynomialBarrier, system, n_states: int = 20000, steps: int = 250, seed: int = 0, tol: float = 1e-9
) -> TruePlantCheck:
    """The certified backup law on the true plant, densely sampled (see the module docstring).

    States: `n_states` uniform draws from C inside the system's model box. One-step condition with tolerance
    `tol`; rollouts of `steps` steps from every state (vectorised), a state counted invariant when all its
    successors stay in C (`min_i h_i >= -tol`).
    """
    if barrier.metadata.get("backup_controller") is None:
        raise ValueError("the barrier stores no backup controller: nothing to check on the true plant")
    lo, hi = (np.asarray(b, float) for b in system.model_box)
    S = sample_in_set(barrier, lo, hi, n_states, seed)
    if not len(S):
        return TruePlantCheck(0, 0.0, 0.0, steps, np.zeros((0, len(lo))))
    a_lo, a_hi = system.action_low, system.action_high

    def act(X):
        return np.clip(backup_action(barrier, X).reshape(-1, 1), a_lo, a_hi)

    h0 = barrier.values(S)
    S1 = system.true_step_batch(S, act(S))
    cond = np.all(barrier.values(S1) >= (1.0 - barrier.rates)[None, :] * h0 - tol, axis=1)
    inv = barrier.value(S1) >= -tol
    X = S1
    for _ in range(steps - 1):
        X = system.true_step_batch(X, act(X))
        inv &= barrier.value(X) >= -tol
    if not cond.all():
        log.warning(
            "true-plant check: %d of %d states of C violate the condition under the backup law",
            int((~cond).sum()),
            len(S),
        )
    return TruePlantCheck(len(S), float(cond.mean()), float(inv.mean()), steps, S[~cond][:10])
