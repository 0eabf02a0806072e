"""The backup law between certificates: the LQR start, the refit to the middle of the safe actions, blends.

`lqr_start` linearises the model at the origin (`A + E dN/ds`, `E Gd(0)`), solves the discrete LQR
(`SynthesisConfig.lqr_for`) and returns its Riccati matrix (the initial ellipse's shape) with the linear law
in the problem's form. `refit_laws` (docs/method.md, 'Barrier synthesis') fits each region's law by weighted least squares to the
middle of the robustly safe actions (increments, for the increment form) at sample states of C, found by
scanning the action box against a grid of the uncertainty box; a refit is accepted only through the
certificate (the driver's blend line search).
"""

from __future__ import annotations

import itertools

import numpy as np

from sosrl.barriers.synthesis.problem import Barriers, Problem, barrier_values
from sosrl.barriers.synthesis.volume import VolumeGrid
from sosrl.control import dlqr
from sosrl.polynomial import Polynomial, monomial_exponents, monomial_values, quadratic_form

#: uncertainty samples per direction in the refit (one direction: 5 including the ends; more: 3 each)
REFIT_W_1D = 5
REFIT_W_ND = 3


def _safe_mask(prob: Problem, bar: Barriers, X: np.ndarray, succ) -> np.ndarray:
    """ok[i, a]: every barrier's condition holds at successor states succ (N, n_a, n) (original units)."""
    barriers = bar.all(prob)
    hs_now = np.stack([t.evaluate(X) for t in barriers], axis=1)
    Yx = (succ / prob.scale).reshape(-1, prob.n)
    ok = np.ones(succ.shape[:2], bool)
    for j, t in enumerate(barriers):
        hv = t.evaluate(Yx).reshape(succ.shape[:2])
        ok &= hv >= (1.0 - prob.rate(j)) * hs_now[:, j : j + 1]
    return ok


def _region_rows(prob: Problem, bar: Barriers, grid: VolumeGrid, per_region: int):
    """Per region of the law, up to `per_region` seeded grid states of C in it: (rows, their union, regions)."""
    inside = barrier_values(prob, bar, grid.X) >= 0
    masks = [t.evaluate(grid.X) >= 0 for t in prob.region_terms] or [np.ones(len(grid.X), bool)]
    rng = np.random.default_rng(0)
    rows = []
    for m in masks:
        idx = np.flatnonzero(inside & m)
        rows.append(idx if len(idx) <= per_region else rng.choice(idx, per_region, replace=False))
    union = np.unique(np.concatenate(rows)) if rows else np.zeros(0, np.int64)
    return rows, union, len(masks)


def refit_laws(prob: Problem, bar: Barriers, grid: VolumeGrid, n_t: int = 121, per_region: int = 2500) -> list:
    """Least-squares fit of each region's law to the middle of the safe actions (increments) at states of C:
    one entry per region of the backup law, None where too few states have a safe one."""
    rows, union, n_masks = _region_rows(prob, bar, grid, per_region)
    if len(union) < 20:
        return [None] * n_masks
    S = grid.S[union]
    if prob.law == "action":
        return _refit_actions(prob, bar, S, n_t, rows, union)
    p = prob.p
    X = S / prob.scale
    n, g = p.n(S), p.g(S)
    frac = np.linspace(-1.0, 1.0, n_t)
    T = n[:, None] + p.a_max * g[:, None] * frac[None, :]  # (N, n_t) admissible
    ok = np.ones(T.shape, bool)
    base = S @ p.A.T + p.b
    for w in np.linspace(p.w_lo, p.w_hi, REFIT_W_1D):
        ok &= _safe_mask(prob, bar, X, base[:, None, :] + p.e[None, None, :] * (T + w)[:, :, None])
    mid, width = _middle(ok, T)
    return _fit_region_laws(prob, rows, union, ok.any(axis=1), X, mid, width, 0.05 * p.a_max * float(np.max(g)))


def _middle(ok: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ok (N, n_t), the middle and the width of its feasible values (first to last feasible sample);
    values (N, n_t), or (n_t,) shared by the rows."""
    n_t = ok.shape[1]
    first = np.argmax(ok, axis=1)
    last = n_t - 1 - np.argmax(ok[:, ::-1], axis=1)
    V, r = np.broadcast_to(values, ok.shape), np.arange(len(ok))
    return 0.5 * (V[r, first] + V[r, last]), V[r, last] - V[r, first]


def _fit_region_laws(prob: Problem, rows, union, has, X, mid, width, width_floor: float) -> list:
    """Per region, the weighted least-squares polynomial law through the middle of the feasible values
    (weights 1 / (width + width_floor): narrow feasible ranges count most); None with fewer than 20 states."""
    Ez = monomial_exponents(prob.n, prob.cfg.controller_degree)
    fits = []
    for idx in rows:
        sel = np.isin(union, idx) & has
        if sel.sum() < 20:
            fits.append(None)
            continue
        Phi = monomial_values(X[sel], Ez)
        wts = 1.0 / (width[sel] + width_floor)
        coef, *_ = np.linalg.lstsq(Phi * wts[:, None], mid[sel] * wts, rcond=None)
        fits.append(Polynomial(Ez, coef))
    return fits


def uncertainty_samples(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """A grid of the uncertainty box including its vertices: (W, k)."""
    axes = [np.linspace(lo[d], hi[d], REFIT_W_1D if len(lo) == 1 else REFIT_W_ND) for d in range(len(lo))]
    return np.array(list(itertools.product(*axes)))


def _refit_actions(prob: Problem, bar: Barriers, S: np.ndarray, n_t: int, rows, union) -> list:
    """The action form's refit at the states S of C: the middle of the actions safe for every sampled w."""
    p = prob.p
    X = S / prob.scale
    acts = np.linspace(-p.a_max, p.a_max, n_t)
    Nv = np.stack([q(S) for q in p.N], axis=1)  # (N, k)
    Gv = np.stack([q(S) for q in p.Gd], axis=1)
    base = S @ p.A.T + p.b + Nv @ p.E.T
    push = Gv @ p.E.T  # successor change per unit action
    ok = np.ones((len(S), n_t), bool)
    for w in uncertainty_samples(p.lo, p.hi):
        succ = (base + p.E @ w)[:, None, :] + acts[None, :, None] * push[:, None, :]
        ok &= _safe_mask(prob, bar, X, succ)
    mid, width = _middle(ok, acts)
    return _fit_region_laws(prob, rows, union, ok.any(axis=1), X, mid, width, 0.05 * p.a_max)


def blend(a: Polynomial, b: Polynomial, alpha: float) -> Polynomial:
    """`(1 - alpha) a + alpha b` in graded order (polynomials on possibly different exponent sets)."""
    return (a * (1.0 - alpha) + b * alpha).sorted()


def _gradient(poly, n: int, h: float = 1e-5) -> np.ndarray:
    """Central differences of a polynomial at the origin."""
    out = []
    for i in range(n):
        up, down = np.zeros((1, n)), np.zeros((1, n))
        up[0, i], down[0, i] = h, -h
        out.append((poly(up)[0] - poly(down)[0]) / (2 * h))
    return np.array(out)


def _action_linearisation(prob: Problem):
    """`(A, B, drift)` of the action form's model at the origin: `s+ ~ drift + A s + B a`."""
    p, n = prob.p, prob.n
    dN = np.stack([_gradient(q, n) for q in p.N])  # (k, n)
    N0 = np.array([q(np.zeros((1, n)))[0] for q in p.N])
    G0 = np.array([q(np.zeros((1, n)))[0] for q in p.Gd])
    return p.A + p.E @ dN, (p.E @ G0).reshape(n, 1), p.b + p.E @ N0


def _action_lqr(prob: Problem, Q: np.ndarray, R: np.ndarray):
    """(P, kappa in x) of the action form's LQR with weights Q, R."""
    n, S = prob.n, prob.scale
    A, B, drift = _action_linearisation(prob)
    K, P = dlqr(A, B, Q, R)
    K = K[0]
    a_ff = -float(B[:, 0] @ drift) / float(B[:, 0] @ B[:, 0])
    Ez = np.vstack([np.zeros((1, n), dtype=np.int64), np.eye(n, dtype=np.int64)])  # 1, x_0, ..., x_{n-1}
    return P, Polynomial(Ez, np.concatenate([[a_ff], -K * S]))


def lqr_start(prob: Problem):
    """LQR of the linearisation: the ellipse matrix P (in s), the linear law in the problem's form (in x),
    and the linear action kappa(x) (the switched law's regions are built from it)."""
    p, n = prob.p, prob.n
    S = prob.scale
    Ez = np.vstack([np.zeros((1, n), dtype=np.int64), np.eye(n, dtype=np.int64)])  # 1, x_0, ..., x_{n-1}
    if prob.law == "action":
        P, kappa = _action_lqr(prob, *prob.cfg.lqr_for(n, S, p.a_max))
        return P, kappa, kappa
    n0 = p.n(np.zeros((1, n)))[0]
    grad = _gradient(p.n, n)
    g0 = float(p.g(np.zeros((1, n)))[0])
    A = p.A + np.outer(p.e, grad)
    B = (p.e * g0).reshape(n, 1)
    Q, R = prob.cfg.lqr_for(n, S, p.a_max)
    K, P = dlqr(A, B, Q, R)
    K = K[0]
    drift = p.b + p.e * n0
    a_ff = -float(p.e @ drift) / float(p.e @ p.e) / g0
    # z(s) = n0 + grad.s + g0 (a_ff - K s), written in x = s / scale
    cz = np.array([n0 + g0 * a_ff] + [(grad[i] - g0 * K[i]) * S[i] for i in range(n)])
    kappa = Polynomial(Ez.copy(), np.array([a_ff] + [-K[i] * S[i] for i in range(n)]))
    return P, Polynomial(Ez, cz), kappa


def ellipse_terms(P: np.ndarray, level: float, S: np.ndarray) -> Polynomial:
    """`1 - s^T P s / level` in x = s / scale."""
    return quadratic_form((S[:, None] * P * S[None, :]) / level)


#: the vertex form's initial set: LQR weights tried (the configured one first, then seeded random ones),
#: sampled states per check, ellipse levels tried per weight (fractions of the largest admissible level)
SCREEN_WEIGHTS = 64
SCREEN_STATES = 8000
SCREEN_LEVELS = (1.0, 0.6, 0.36, 0.2, 0.12, 0.07, 0.04, 0.025, 0.015, 0.01)


def _screen_margin(prob: Problem, h, law, X: np.ndarray) -> float:
    """The worst sampled margin of every barrier's vertex condition at scaled states X of C under the law."""
    terms = list(prob.fixed) + [h]
    now = np.stack([t.evaluate(X) for t in terms], axis=1)
    worst = np.inf
    dirs = list(range(prob.k))
    for sides in prob.vertices(dirs):
        y = prob.vertex_successor(law, sides)
        Y = np.stack([yi.evaluate(X) for yi in y], axis=1)
        for j, t in enumerate(terms):
            worst = min(worst, float(np.min(t.evaluate(Y) - (1.0 - prob.rate(j)) * now[:, j])))
    return worst


def screened_ellipses(prob: Problem, n_weights: int = SCREEN_WEIGHTS, seed: int = 0) -> list:
    """Vertex form: LQR ellipses `(volume, P, law, level)` whose sampled vertex conditions hold, largest first.

    Weights: the configured `lqr_weights` (or their default) first, then `n_weights - 1` with each state weight
    and the action weight scaled by seeded log-uniform factors in [0.01, 100]. For each, the largest level
    inside the walls with `|kappa| <= a_max` on the ellipse, shrunk through `SCREEN_LEVELS` until the worst
    margin over `SCREEN_STATES` sampled states of C (half on the ellipse's boundary, half uniform inside, within
    the walls) and every vertex is positive. A screen, not a certificate: the driver certifies the candidates in this order.
    """
    p, n, S = prob.p, prob.n, prob.scale
    Q0, R0 = prob.cfg.lqr_for(n, S, p.a_max)
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((SCREEN_STATES, n))
    # half on the ellipse's boundary (where the conditions bind), half uniform inside
    radii = np.where(
        np.arange(SCREEN_STATES)[:, None] % 2 == 0, 1.0, rng.uniform(0.0, 1.0, (SCREEN_STATES, 1)) ** (1.0 / n)
    )
    out = []
    for k in range(n_weights):
        Q = Q0 if k == 0 else Q0 * np.diag(10.0 ** rng.uniform(-2, 2, n))
        R = R0 if k == 0 else R0 * 10.0 ** rng.uniform(-2, 2)
        try:
            P, law = _action_lqr(prob, Q, R)
        except (np.linalg.LinAlgError, ValueError):
            continue
        Pinv = np.linalg.inv(P)
        Ks = law.coefficients[1:] / S  # kappa = a_ff + Ks . s
        bounds = prob.wall_bounds or {0: 1.0}
        top = min(min(b * b / float(Pinv[i, i]) for i, b in bounds.items()), p.a_max**2 / float(Ks @ Pinv @ Ks))
        L = np.linalg.cholesky(Pinv)
        for f in SCREEN_LEVELS:
            level = top * f
            U = dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * radii
            Xs = (U @ L.T) * np.sqrt(level)  # states with s^T P s <= level
            Xs = Xs[np.all(np.abs(Xs) <= prob.bound_x * S, axis=1)] / S
            h = ellipse_terms(P, level, S)
            if len(Xs) and _screen_margin(prob, h, law, Xs) > 0:
                vol = level ** (n / 2) / np.sqrt(np.linalg.det(P))
                out.append((float(vol), P, law, level))
                break
    out.sort(key=lambda c: -c[0])
    return out
