"""The learned one-step model every filter queries: nominal system + GP of `d`, as an interval model.

At a known state `s`, `s+ = c(s) + B(s) a + e w`, where the GP's polynomial mean is folded into `c`
and `B` exactly (`d = m_s(s) + a g_a(s) + r(s, a)`), and `w` ranges over the residual interval
`[min_a r - k_delta sigma, max_a r + k_delta sigma]` taken over a grid of the action box (plus the
proposed action): `W(s)` of DESIGN.md 3. Before any data, `W = [-prior_bound, prior_bound]` around the
nominal model (an explicit prior, never an untrained GP).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from math import erf, sqrt

import numpy as np

from sosrl.models.gp import GpResidualModel
from sosrl.models.polynomial_model import PolynomialModel
from sosrl.polynomial import Polynomial, monomial_values
from sosrl.systems.base import AffineStep, ControlAffineSystem

log = logging.getLogger(__name__)


def k_delta_probability(k_delta: float) -> float:
    """P(|w - m| <= k sigma) for a Gaussian: the two-sided confidence of the interval."""
    return erf(k_delta / sqrt(2.0))


@dataclass
class TransitionStore:
    """Correctly aligned transitions `(s_k, a_k, s_{k+1}, d_k)`: `a_k` is the action applied at step k."""

    state_dim: int
    action_dim: int
    capacity: int = 100_000

    def __post_init__(self) -> None:
        self.s = np.zeros((0, self.state_dim))
        self.a = np.zeros((0, self.action_dim))
        self.d = np.zeros(0)

    def __len__(self) -> int:
        return len(self.d)

    def extend(self, s, a, d) -> None:
        self.s = np.vstack([self.s, np.atleast_2d(s)])[-self.capacity:]
        self.a = np.vstack([self.a, np.atleast_2d(a)])[-self.capacity:]
        self.d = np.concatenate([self.d, np.asarray(d, float).reshape(-1)])[-self.capacity:]

    def state_dict(self) -> dict:
        return {"s": self.s.copy(), "a": self.a.copy(), "d": self.d.copy()}

    def load_state_dict(self, st: dict) -> None:
        self.s, self.a, self.d = st["s"].copy(), st["a"].copy(), st["d"].copy()


class LearnedModel:
    """Nominal model + GP residual, the uncertainty model shared by the QP and SOS filters."""

    def __init__(self, system: ControlAffineSystem, k_delta: float = 2.0, prior_bound: float = 1.0,
                 action_grid: int = 5, min_points: int = 20, min_halfwidth: float = 0.01,
                 gp: GpResidualModel | None = None, learn: bool = True):
        if not (np.isfinite(k_delta) and k_delta > 0):
            raise ValueError(f"model.k_delta must be > 0, got {k_delta!r}")
        if not (np.isfinite(prior_bound) and prior_bound >= 0):
            raise ValueError(f"model.prior_bound must be >= 0, got {prior_bound!r}")
        if action_grid < 2:
            raise ValueError(f"model.action_grid must be >= 2, got {action_grid}")
        self.system = system
        self.k_delta = float(k_delta)
        self.prior_bound = float(prior_bound)
        if not (np.isfinite(min_halfwidth) and min_halfwidth >= 0):
            raise ValueError(f"model.min_halfwidth must be >= 0, got {min_halfwidth!r}")
        self.min_points = int(min_points)
        self.min_halfwidth = float(min_halfwidth)
        self.learn = learn
        scale = np.concatenate([np.asarray(system.state_scale, float), np.asarray(system.action_high, float)])
        self.gp = gp or GpResidualModel(system.state_dim, system.action_dim, input_scale=scale)
        self.data = TransitionStore(system.state_dim, system.action_dim)
        lo, hi = system.action_low, system.action_high
        self._action_grid = np.linspace(lo, hi, action_grid)  # (G, m)
        self.e = system.disturbance_direction
        self.n_refits = 0

    @property
    def confidence(self) -> float:
        return k_delta_probability(self.k_delta)

    @property
    def has_data(self) -> bool:
        return self.learn and self.gp.is_fitted

    def add_episode(self, states, actions, next_states) -> None:
        """Store one episode's transitions (s_k, a_k applied, s_{k+1})."""
        states, actions, next_states = np.atleast_2d(states), np.atleast_2d(actions), np.atleast_2d(next_states)
        d = [self.system.disturbance_target(s, a, s1) for s, a, s1 in zip(states, actions, next_states)]
        self.data.extend(states, actions, d)

    def refit(self) -> bool:
        """Refit the GP on all stored transitions; returns whether a fitted GP is in use."""
        if not self.learn or len(self.data) < self.min_points:
            return False
        self.gp.fit(self.data.s, self.data.a, self.data.d)
        self.n_refits += 1
        return True

    def step_model(self, state: np.ndarray, a_nom: np.ndarray | None = None) -> AffineStep:
        """`s+ = c + B a + e w`, `w in [w_lo, w_hi]`, at the known state (exact nominal values)."""
        c, B = self.system.nominal_affine(state)
        if not self.has_data:
            return AffineStep(c, B, self.e, -self.prior_bound, self.prior_bound)
        s = np.asarray(state, float).reshape(1, -1)
        ws, wa = self.gp.mean_split()
        fs = monomial_values(s, self.gp.state_exponents)[0]
        fa = monomial_values(s, self.gp.action_exponents)[0]
        c = c + self.e * float(fs @ ws)
        B = B + np.outer(self.e, wa @ fa)
        grid = self._action_grid if a_nom is None else np.vstack([self._action_grid, np.atleast_2d(a_nom)])
        # the residual GP alone: the polynomial mean is already folded into c and B above
        pred = self.gp.residual_predict(np.repeat(s, len(grid), axis=0), grid)
        r = pred.mean
        lo = min(float(np.min(r - self.k_delta * pred.std)), -self.min_halfwidth)
        hi = max(float(np.max(r + self.k_delta * pred.std)), self.min_halfwidth)
        return AffineStep(c, B, self.e, lo, hi)

    def state_dict(self) -> dict:
        return {"data": self.data.state_dict(), "gp": self.gp, "n_refits": self.n_refits}

    def load_state_dict(self, st: dict) -> None:
        self.data.load_state_dict(st["data"])
        self.gp = st["gp"]
        self.n_refits = st["n_refits"]


def reference_model(system, n_episodes: int = 5, seed: int = 0, noise_std: float = 3.0,
                    gains=None) -> tuple[LearnedModel, dict]:
    """A LearnedModel whose GP is fitted on a seeded rollout of the true plant under a noisy linear law.

    Returns (model, data) with data = {"states", "actions", "next_states"} (arrays, one row per step).
    The law `a = -gains . s + N(0, noise_std^2)` (clipped to the action box; `gains` default: the system's
    `rollout_gains`) keeps the plant near its equilibrium while exciting the action, so the GP sees the
    model mismatch in both s and a.
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(system.rollout_gains if gains is None else gains, float)
    S, A, S1 = [], [], []
    steps = system.episode_steps
    for _ in range(n_episodes):
        s = system.sample_start(rng)
        for _ in range(steps):
            a = np.clip(np.array([-K @ s + noise_std * rng.standard_normal()]), system.action_low, system.action_high)
            s1 = system.true_step(s, a)
            S.append(s), A.append(a), S1.append(s1)
            s = s1
    model = LearnedModel(system)
    model.add_episode(np.array(S), np.array(A), np.array(S1))
    model.refit()
    return model, {"states": np.array(S), "actions": np.array(A), "next_states": np.array(S1)}


def polynomial_model(model: LearnedModel, box_lo, box_hi, cheb_degree: int = 7, n_grid: int = 41):
    """The learned model as a :class:`PolynomialModel` valid on the box [box_lo, box_hi].

    `F = F_nom + e m_s(s)`, `G = G_nom + e g_a(s)` (GP polynomial mean), and `[w_lo, w_hi]` = the
    Chebyshev remainder plus the residual GP's `mean -+ k_delta sigma` extremes over a dense grid of the
    box times the action grid (or the prior bound when no GP is fitted).
    """
    system = model.system
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    nominal = system.polynomial_nominal(cheb_degree, box_lo, box_hi)
    F, G, xi = nominal.F, nominal.G, float(nominal.remainder[0])
    e = model.e
    info = {"cheb_degree": cheb_degree, "cheb_remainder_along_e": xi, "k_delta": model.k_delta,
            "confidence": model.confidence}
    if not model.has_data:
        return PolynomialModel(F, G, e, -model.prior_bound - xi, model.prior_bound + xi, box_lo, box_hi,
                               system.action_low, system.action_high, {**info, "source": "prior"},
                               tuple(system.constraints))
    gp = model.gp
    ws, wa = gp.mean_split()
    ms = Polynomial(gp.state_exponents, ws, system.state_names)
    F = tuple(_add(f, ms, e[i]) for i, f in enumerate(F))
    G = tuple(tuple(_add(g, Polynomial(gp.action_exponents, wa[j], system.state_names), e[i])
                    for j, g in enumerate(row)) for i, row in enumerate(G))
    axes = [np.linspace(l, h, n_grid) for l, h in zip(box_lo, box_hi)]
    S = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
    lo, hi = np.inf, -np.inf
    for a in model._action_grid:
        pred = gp.predict(S, np.repeat(a[None], len(S), axis=0))
        r = pred.mean - gp.features(S, np.repeat(a[None], len(S), axis=0)) @ gp.weights
        lo = min(lo, float(np.min(r - model.k_delta * pred.std)))
        hi = max(hi, float(np.max(r + model.k_delta * pred.std)))
    lo, hi = min(lo, -model.min_halfwidth), max(hi, model.min_halfwidth)
    return PolynomialModel(F, G, e, lo - xi, hi + xi, box_lo, box_hi, system.action_low, system.action_high,
                           {**info, "source": "gp", "gp_points": len(model.data)}, tuple(system.constraints))


def _add(p, q, scale):
    """p + scale * q (same variables)."""
    terms = p.terms()
    for k, v in q.terms().items():
        terms[k] = terms.get(k, 0.0) + scale * v
    return Polynomial.from_terms(terms, p.variables)
