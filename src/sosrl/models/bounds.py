"""The learned model's bound over a set of states: `[lo, hi]` containing `d - mean` at every state and action,
pruned with a variance cover for many states (barrier synthesis, sosrl.barriers.manager)."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from sosrl.grids import box_vertices
from sosrl.models.learned import LearnedModel
from sosrl.polynomial import monomial_values


def residual_bound(model: LearnedModel, states: np.ndarray) -> tuple[Any, Any]:
    """`[lo, hi]` containing `d` minus the polynomial mean at every state of `states` (N, n) and every action.

    With a GP: the extremes of `r0 + r1 a -+ (k_delta std(a) + margin)` over the states and the action box's
    vertices (the mean is affine and the std convex in `a`, so the vertices give the exact extremes); before
    data: the prior's `mean0 + mean1 a -+ radius` (or `-+ prior_bound`). The half-width is at least
    `min_halfwidth`.
    """
    S = np.atleast_2d(np.asarray(states, float))
    # the between-episode work asks for the bound over the same C up to three times for one model (the
    # still-certified check, a re-certification, its a-posteriori check): the last answer is kept
    key = (
        getattr(model, "_version", None),
        tuple(g.n_fits for g in model.gps),
        model.has_data,
        tuple(model.margins.tolist()),
        model.k_delta,
        model.min_halfwidth,
        model.prior_bound,
        S.shape,
        hashlib.blake2b(np.ascontiguousarray(S).tobytes(), digest_size=16).digest(),
    )
    memo: Any = getattr(model, "_bound_memo", None)
    if memo is None or memo[0] != key or key[0] is None:
        memo = (key, box_bound(model, S) if model.k > 1 else _residual_bound(model, S))
        model._bound_memo = memo
    lo, hi = memo[1]
    return (lo.copy(), hi.copy()) if isinstance(lo, np.ndarray) else (lo, hi)


def _residual_bound(model: LearnedModel, S: np.ndarray) -> tuple[float, float]:
    """`residual_bound` for one direction, computed."""
    system = model.system
    verts = box_vertices(system.action_low, system.action_high)
    lo, hi = np.inf, -np.inf
    if model.has_data and len(S) >= BOUND_PRUNE_MIN_STATES and len(model.gp._x) >= 3 * BOUND_COVER_STRIDE:
        lo, hi = _pruned_gp_bound(model, S, verts)
    elif model.has_data:
        lo, hi = _gp_bound_at(model, S, verts)
    elif model.prior_bound is not None:
        lo, hi = -model.prior_bound - model.margin, model.prior_bound + model.margin
    else:
        pr = system.residual_prior(S)
        for a in verts:
            centre = pr.mean0 + pr.mean1 @ a
            half = np.maximum(pr.radius0 + pr.radius1 @ np.abs(a), model.min_halfwidth) + model.margin
            lo, hi = min(lo, float(np.min(centre - half))), max(hi, float(np.max(centre + half)))
    return min(lo, -model.min_halfwidth), max(hi, model.min_halfwidth)


#: from this many states on, `residual_bound` prunes with the variance cover (`_pruned_gp_bound`)
BOUND_PRUNE_MIN_STATES = 512
#: the variance cover conditions on every this many of the GP's points
BOUND_COVER_STRIDE = 4
#: states evaluated exactly per round of the pruning
BOUND_PRUNE_BATCH = 256


def _gp_bound_at(model: LearnedModel, S: np.ndarray, verts: np.ndarray, ap=None) -> tuple[float, float]:
    """The extremes of `r -+ half` over the states S and the action vertices, from the full posterior (`ap`:
    its AffinePrediction at S when already computed)."""
    lo, hi = np.inf, -np.inf
    ap = model.gp.affine_predict(S) if ap is None else ap
    for a in verts:
        r = ap.r0 + ap.r1 @ a
        half = np.maximum(model.k_delta * ap.std(a), model.min_halfwidth) + model.margin
        lo, hi = min(lo, float(np.min(r - half))), max(hi, float(np.max(r + half)))
    return lo, hi


def _pruned_gp_bound(model: LearnedModel, S: np.ndarray, verts: np.ndarray) -> tuple[float, float]:
    """`_gp_bound_at` over many states without the full posterior variance at most of them (same extremes).

    The GP conditioned on a quarter of its points (`variance_cover`) has at least the full posterior's variance
    everywhere, so with the exact mean it gives at every state an upper bound of `r + half` and a lower bound of
    `r - half`. The full posterior is evaluated at the states whose bounds could still beat the extremes found
    so far, most promising first, until no state can: the extremes are those of every state (up to rounding;
    a relative tolerance keeps states within it).
    """
    gp: Any = model.gp
    x, C = gp._cross(S)
    G = np.stack(gp._basis_parts(x))
    r0, r1 = gp.residual_mean(C)
    sub = gp.variance_cover(BOUND_COVER_STRIDE)
    cover = sub._affine_from(x, np.ascontiguousarray(C[:, :, sub.rows]), G)
    up, dn = np.full(len(S), -np.inf), np.full(len(S), np.inf)
    for a in verts:
        r = r0 + r1 @ a
        half = np.maximum(model.k_delta * cover.std(a), model.min_halfwidth) + model.margin
        np.maximum(up, r + half, out=up)
        np.minimum(dn, r - half, out=dn)
    tol = 1e-9 * (1.0 + np.abs(up) + np.abs(dn))
    up, dn = up + tol, dn - tol
    lo, hi = np.inf, -np.inf
    todo = np.ones(len(S), bool)
    while True:
        open_hi = np.flatnonzero(todo & (up > hi))
        open_lo = np.flatnonzero(todo & (dn < lo))
        if not len(open_hi) and not len(open_lo):
            return lo, hi
        pick = np.union1d(
            open_hi[np.argsort(-up[open_hi])[:BOUND_PRUNE_BATCH]], open_lo[np.argsort(dn[open_lo])[:BOUND_PRUNE_BATCH]]
        )
        l_, h_ = _gp_bound_at(model, S[pick], verts, gp._affine_from(x[pick], C[:, pick, :], G[:, pick, :]))
        lo, hi = min(lo, l_), max(hi, h_)
        todo[pick] = False


def box_bound(model: LearnedModel, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """k > 1: per direction, `[lo_j, hi_j]` containing `d_j` minus its polynomial mean (`polynomial_parts`) over
    the states S and every action (the action box's vertices: the interval's ends are affine in `a` plus the
    half-width, which holds for every action), margins included."""
    system = model.system
    m0, m1, half, _ = model.interval_arrays(S)
    p0, p1 = polynomial_parts(model, S)
    lo, hi = np.full(model.k, np.inf), np.full(model.k, -np.inf)
    for a in box_vertices(system.action_low, system.action_high):
        centre = (m0 - p0) + np.einsum("nkm,m->nk", m1 - p1, a)
        lo = np.minimum(lo, np.min(centre - half, axis=0))
        hi = np.maximum(hi, np.max(centre + half, axis=0))
    return np.minimum(lo, -model.min_halfwidths), np.maximum(hi, model.min_halfwidths)


def polynomial_parts(model: LearnedModel, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """k > 1: the polynomial mean `phi_j^T w_j` of every fitted direction's GP at states S, as (N, k) and
    (N, k, m) action coefficients (0 for a direction on its prior); `polynomial_model` folds these into F and G."""
    N, k, m = len(S), model.k, model.system.action_dim
    p0, p1 = np.zeros((N, k)), np.zeros((N, k, m))
    for j, gp in enumerate(model.gps):
        if not (model.learn and gp.is_fitted):
            continue
        Z, _ = model.inputs[j].features(S)
        ws, wa = gp.mean_split()
        p0[:, j] = monomial_values(Z, gp.state_exponents) @ ws
        if j not in model.action_free:
            p1[:, j, :] = monomial_values(Z, gp.action_exponents) @ wa.T
    return p0, p1


def lifted_exponents(exponents: np.ndarray, coordinates: np.ndarray, n: int) -> np.ndarray:
    """Exponents of monomials of the selected coordinates (P, q) as exponents of all n state coordinates."""
    out = np.zeros((len(exponents), n), int)
    out[:, coordinates] = exponents
    return out
