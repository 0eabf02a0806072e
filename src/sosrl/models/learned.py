"""The learned one-step model every filter queries: nominal system + one GP per uncertainty direction, as a box model.

At a known state `s`, `s+ = c(s) + B(s) a + E w`, `E` (n, k) the system's uncertainty directions. Each
direction j has its own GP of `d_j` (the system's `disturbance_target`); its polynomial mean is folded into
`c` and `B` exactly (`d_j = m_j(s) + a g_j(s) + r_j(s, a)`), and `w_j` ranges over the residual interval
`[min_a r_j - k_delta sigma_j, max_a r_j + k_delta sigma_j]` taken over a grid of the action box (a tensor
grid for several actions, plus the proposed action): the interval box `W(s)` of DESIGN.md 3. Before any data, every `w_j` lies in
`[-prior_bound, prior_bound]` around the nominal model (an explicit prior, never an untrained GP). With
one direction (k = 1) `e` is the (n,) vector and the bounds are floats, exactly as before vector uncertainty.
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
    """Correctly aligned transitions `(s_k, a_k, s_{k+1}, d_k)`: `a_k` is the action applied at step k.

    `d` is (N,) for one uncertainty direction (`k = 1`), else (N, k).
    """

    state_dim: int
    action_dim: int
    capacity: int = 100_000
    k: int = 1

    def __post_init__(self) -> None:
        self.s = np.zeros((0, self.state_dim))
        self.a = np.zeros((0, self.action_dim))
        self.d = np.zeros(0) if self.k == 1 else np.zeros((0, self.k))

    def __len__(self) -> int:
        return len(self.d)

    def extend(self, s, a, d) -> None:
        self.s = np.vstack([self.s, np.atleast_2d(s)])[-self.capacity:]
        self.a = np.vstack([self.a, np.atleast_2d(a)])[-self.capacity:]
        if self.k == 1:
            self.d = np.concatenate([self.d, np.asarray(d, float).reshape(-1)])[-self.capacity:]
        else:
            self.d = np.vstack([self.d, np.asarray(d, float).reshape(-1, self.k)])[-self.capacity:]

    def direction(self, j: int) -> np.ndarray:
        """The targets (N,) of uncertainty direction j."""
        return self.d if self.k == 1 else self.d[:, j]

    def state_dict(self) -> dict:
        return {"s": self.s.copy(), "a": self.a.copy(), "d": self.d.copy()}

    def load_state_dict(self, st: dict) -> None:
        self.s, self.a, self.d = st["s"].copy(), st["a"].copy(), st["d"].copy()


class LearnedModel:
    """Nominal model + one GP residual per uncertainty direction, the uncertainty model of the QP and SOS filters.

    `gp`: the GP of a one-direction system (or of direction 0), `gps`: one per direction (k); missing ones are
    built with the defaults. `self.e` is the (n,) direction for k = 1, else `E` (n, k).
    """

    def __init__(self, system: ControlAffineSystem, k_delta: float = 2.0, prior_bound: float = 1.0,
                 action_grid: int = 5, min_points: int = 20, min_halfwidth: float = 0.01,
                 gp: GpResidualModel | None = None, learn: bool = True,
                 gps: list[GpResidualModel] | None = None):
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
        self.E = np.asarray(system.uncertainty_directions, float)
        self.k = int(self.E.shape[1])
        if gps is not None and gp is not None:
            raise ValueError("give the learned model either gp or gps, not both")
        if gps is None:
            gps = [gp] if gp is not None else []
        gps = list(gps)
        if len(gps) > self.k:
            raise ValueError(f"{len(gps)} GP models for {self.k} uncertainty directions of {system.name!r}")
        scale = np.concatenate([np.asarray(system.state_scale, float), np.asarray(system.action_high, float)])
        while len(gps) < self.k:
            gps.append(GpResidualModel(system.state_dim, system.action_dim, input_scale=scale, seed=len(gps)))
        self.gps = gps
        self.data = TransitionStore(system.state_dim, system.action_dim, k=self.k)
        lo, hi = system.action_low, system.action_high
        if system.action_dim == 1:
            self._action_grid = np.linspace(lo, hi, action_grid)  # (G, 1)
        else:  # a tensor grid of the action box (G^m, m)
            axes = [np.linspace(a, b, action_grid) for a, b in zip(lo, hi)]
            self._action_grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, system.action_dim)
        self.e = system.disturbance_direction if self.k == 1 else self.E
        # directions whose unknown term does not depend on the action: their GPs see a zero action
        self.action_free = frozenset(int(j) for j in system.action_free_directions)
        bad = sorted(j for j in self.action_free if not 0 <= j < self.k)
        if bad:
            raise ValueError(f"system {system.name!r}: action_free_directions {bad} outside 0..{self.k - 1}")
        self.n_refits = 0

    def _actions_for(self, j: int, actions: np.ndarray) -> np.ndarray:
        """The actions direction j's GP sees: zeros for an action-free direction."""
        return np.zeros_like(actions) if j in self.action_free else actions

    @property
    def gp(self) -> GpResidualModel:
        """The GP of a one-direction system."""
        if self.k != 1:
            raise ValueError(f"system {self.system.name!r} has {self.k} uncertainty directions: use model.gps")
        return self.gps[0]

    @property
    def confidence(self) -> float:
        return k_delta_probability(self.k_delta)

    @property
    def has_data(self) -> bool:
        return self.learn and all(g.is_fitted for g in self.gps)

    def add_episode(self, states, actions, next_states) -> None:
        """Store one episode's transitions (s_k, a_k applied, s_{k+1})."""
        states, actions, next_states = np.atleast_2d(states), np.atleast_2d(actions), np.atleast_2d(next_states)
        d = [self.system.disturbance_target(s, a, s1) for s, a, s1 in zip(states, actions, next_states)]
        self.data.extend(states, actions, d)

    def refit(self) -> bool:
        """Refit every direction's GP on all stored transitions; returns whether fitted GPs are in use."""
        if not self.learn or len(self.data) < self.min_points:
            return False
        for j, gp in enumerate(self.gps):
            gp.fit(self.data.s, self._actions_for(j, self.data.a), self.data.direction(j))
        self.n_refits += 1
        return True

    def step_model(self, state: np.ndarray, a_nom: np.ndarray | None = None) -> AffineStep:
        """`s+ = c + B a + E w`, `w` in the box `[w_lo, w_hi]`, at the known state (exact nominal values).

        k = 1: `e` (n,) and float bounds; k > 1: `E` (n, k) and (k,) bounds, one interval per direction.
        """
        c, B = self.system.nominal_affine(state)
        if self.k > 1:
            return self._step_model_box(state, a_nom, c, B)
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
        pred = self.gp.residual_predict(np.repeat(s, len(grid), axis=0), self._actions_for(0, grid))
        r = pred.mean
        lo = min(float(np.min(r - self.k_delta * pred.std)), -self.min_halfwidth)
        hi = max(float(np.max(r + self.k_delta * pred.std)), self.min_halfwidth)
        return AffineStep(c, B, self.e, lo, hi)

    def _step_model_box(self, state, a_nom, c, B) -> AffineStep:
        """k > 1: each direction's polynomial mean folded into c, B; its residual interval one side of the box."""
        if not self.has_data:
            return AffineStep(c, B, self.E, np.full(self.k, -self.prior_bound), np.full(self.k, self.prior_bound))
        s = np.asarray(state, float).reshape(1, -1)
        grid = self._action_grid if a_nom is None else np.vstack([self._action_grid, np.atleast_2d(a_nom)])
        S = np.repeat(s, len(grid), axis=0)
        c, B = c.copy(), B.copy()
        lo, hi = np.empty(self.k), np.empty(self.k)
        for j, gp in enumerate(self.gps):
            ws, wa = gp.mean_split()
            c += self.E[:, j] * float(monomial_values(s, gp.state_exponents)[0] @ ws)
            B += np.outer(self.E[:, j], wa @ monomial_values(s, gp.action_exponents)[0])
            pred = gp.residual_predict(S, self._actions_for(j, grid))
            lo[j] = min(float(np.min(pred.mean - self.k_delta * pred.std)), -self.min_halfwidth)
            hi[j] = max(float(np.max(pred.mean + self.k_delta * pred.std)), self.min_halfwidth)
        return AffineStep(c, B, self.E, lo, hi)

    def state_dict(self) -> dict:
        return {"data": self.data.state_dict(), "gps": self.gps, "n_refits": self.n_refits}

    def load_state_dict(self, st: dict) -> None:
        self.data.load_state_dict(st["data"])
        self.gps = list(st["gps"]) if "gps" in st else [st["gp"]]
        self.n_refits = st["n_refits"]


def reference_model(system, n_episodes: int = 5, seed: int = 0, noise_std: float = 3.0,
                    gains=None, mean_degree: int | None = None) -> tuple[LearnedModel, dict]:
    """A LearnedModel whose GPs are fitted on a seeded rollout of the true plant under a noisy linear law.

    Returns (model, data) with data = {"states", "actions", "next_states"} (arrays, one row per step).
    The law `a = -gains . s + N(0, noise_std^2)` (clipped to the action box; `gains` default: the system's
    `rollout_gains`, (n,) for one action, (m, n) for several) keeps the plant near its equilibrium while
    exciting the action, so the GPs see the model mismatch in both s and a. `mean_degree`: the GPs'
    polynomial-mean degree (None: the GP's default).
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(system.rollout_gains if gains is None else gains, float)
    m = system.action_dim
    if K.shape not in ((system.state_dim,), (m, system.state_dim)) or (m > 1 and K.ndim == 1):
        raise ValueError(f"rollout gains of {system.name!r} must be ({m}, {system.state_dim}), got {K.shape}")
    S, A, S1 = [], [], []
    steps = system.episode_steps
    for _ in range(n_episodes):
        s = system.sample_start(rng)
        for _ in range(steps):
            if K.ndim == 1:
                a = np.array([-K @ s + noise_std * rng.standard_normal()])
            else:
                a = -K @ s + noise_std * rng.standard_normal(m)
            a = np.clip(a, system.action_low, system.action_high)
            s1 = system.true_step(s, a)
            S.append(s), A.append(a), S1.append(s1)
            s = s1
    if mean_degree is None:
        model = LearnedModel(system)
    else:
        scale = np.concatenate([np.asarray(system.state_scale, float), np.asarray(system.action_high, float)])
        model = LearnedModel(system, gps=[GpResidualModel(system.state_dim, m, mean_degree=mean_degree,
                                                          input_scale=scale, seed=j)
                                          for j in range(system.uncertainty_dim)])
    model.add_episode(np.array(S), np.array(A), np.array(S1))
    model.refit()
    return model, {"states": np.array(S), "actions": np.array(A), "next_states": np.array(S1)}


#: most box points at which `polynomial_model` evaluates the GPs (a full grid when n_grid^n is smaller)
MAX_BOX_POINTS = 200_000


def box_points(box_lo, box_hi, n_grid: int = 41, max_points: int = MAX_BOX_POINTS, seed: int = 0) -> np.ndarray:
    """Dense points of a box (N, n): the full grid of `n_grid` nodes per axis when it has at most `max_points`
    points, else the box's corners (up to `max_points // 2` of them) and a seeded uniform sample."""
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    n = len(box_lo)
    if float(n_grid) ** n <= max_points:
        axes = [np.linspace(lo, hi, n_grid) for lo, hi in zip(box_lo, box_hi)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    rng = np.random.default_rng(seed)
    n_corners = min(2 ** n, max_points // 2)
    bits = (np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1 if n <= 20 else rng.integers(0, 2, (n_corners, n))
    bits = bits[rng.permutation(len(bits))[:n_corners]]
    corners = np.where(bits == 1, box_hi, box_lo)
    return np.vstack([corners, rng.uniform(box_lo, box_hi, size=(max_points - n_corners, n))])


def polynomial_model(model: LearnedModel, box_lo, box_hi, cheb_degree: int = 7, n_grid: int = 41):
    """The learned model as a :class:`PolynomialModel` valid on the box [box_lo, box_hi].

    `F = F_nom + sum_j E_j m_j(s)`, `G = G_nom + sum_j E_j g_j(s)` (each direction's GP polynomial mean), and
    `[w_lo_j, w_hi_j]` = direction j's approximation remainder plus its residual GP's `mean -+ k_delta sigma`
    extremes over dense points of the box (`box_points`: a grid of `n_grid` nodes per axis, sampled beyond
    `MAX_BOX_POINTS`) times the action grid (or the prior bound when no GP is fitted). One direction: `e`
    (n,) and float bounds; k directions: `e` = E (n, k) and (k,) bounds.
    """
    system = model.system
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    nominal = system.polynomial_nominal(cheb_degree, box_lo, box_hi)
    if model.k > 1:
        return _polynomial_model_box(model, nominal, box_lo, box_hi, cheb_degree, n_grid)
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
    S = box_points(box_lo, box_hi, n_grid)
    lo, hi = np.inf, -np.inf
    for a in model._action_grid:
        A = model._actions_for(0, np.repeat(a[None], len(S), axis=0))
        pred = gp.predict(S, A)
        r = pred.mean - gp.features(S, A) @ gp.weights
        lo = min(lo, float(np.min(r - model.k_delta * pred.std)))
        hi = max(hi, float(np.max(r + model.k_delta * pred.std)))
    lo, hi = min(lo, -model.min_halfwidth), max(hi, model.min_halfwidth)
    return PolynomialModel(F, G, e, lo - xi, hi + xi, box_lo, box_hi, system.action_low, system.action_high,
                           {**info, "source": "gp", "gp_points": len(model.data)}, tuple(system.constraints))


def _polynomial_model_box(model: LearnedModel, nominal, box_lo, box_hi, cheb_degree: int, n_grid: int):
    """`polynomial_model` for k > 1 directions: one mean and one interval per direction."""
    system, E, k = model.system, model.E, model.k
    F, G = nominal.F, nominal.G
    xi = np.broadcast_to(np.asarray(nominal.remainder, float), (k,)).copy()
    info = {"cheb_degree": cheb_degree, "remainder": xi.tolist(), "k_delta": model.k_delta,
            "confidence": model.confidence}
    if not model.has_data:
        w = np.full(k, model.prior_bound) + xi
        return PolynomialModel(F, G, E, -w, w, box_lo, box_hi, system.action_low, system.action_high,
                               {**info, "source": "prior"}, tuple(system.constraints))
    S = box_points(box_lo, box_hi, n_grid)
    lo, hi = np.full(k, np.inf), np.full(k, -np.inf)
    for j, gp in enumerate(model.gps):
        ws, wa = gp.mean_split()
        ms = Polynomial(gp.state_exponents, ws, system.state_names)
        F = tuple(_add(f, ms, E[i, j]) for i, f in enumerate(F))
        G = tuple(tuple(_add(g, Polynomial(gp.action_exponents, wa[jj], system.state_names), E[i, j])
                        for jj, g in enumerate(row)) for i, row in enumerate(G))
        for a in model._action_grid:
            A = model._actions_for(j, np.repeat(a[None], len(S), axis=0))
            pred = gp.predict(S, A)
            r = pred.mean - gp.features(S, A) @ gp.weights
            lo[j] = min(lo[j], float(np.min(r - model.k_delta * pred.std)))
            hi[j] = max(hi[j], float(np.max(r + model.k_delta * pred.std)))
    lo, hi = np.minimum(lo, -model.min_halfwidth), np.maximum(hi, model.min_halfwidth)
    return PolynomialModel(F, G, E, lo - xi, hi + xi, box_lo, box_hi, system.action_low, system.action_high,
                           {**info, "source": "gp", "gp_points": len(model.data)}, tuple(system.constraints))


def _add(p, q, scale):
    """p + scale * q (same variables)."""
    terms = p.terms()
    for k, v in q.terms().items():
        terms[k] = terms.get(k, 0.0) + scale * v
    return Polynomial.from_terms(terms, p.variables)
