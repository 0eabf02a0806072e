"""The learned model's intervals at many states at once, for `SafetyFilter.filter_batch` (sosrl.filters.base).

`batch_intervals(model, S)` gives, for every (wrapped) state of S, exactly what `model.interval(s, fast=True)`
gives for it alone: the GP's large product with `Ky^-1` runs over all states at once
(`GpResidualModel.affine_predict_fast`), every small product per state as the one-state call makes it, so the
answers are the per-state answers (tests/filters/test_filter_batch.py compares them bit for bit). `prime_interval`
hands one of them to the model as the interval of its state, so the filter's own per-state code finds it
instead of computing it again.
"""

from __future__ import annotations

import numpy as np

from sosrl.filters.base import BatchResult
from sosrl.grids import box_vertices
from sosrl.models.gp import AffinePrediction
from sosrl.models.learned import LearnedModel, ResidualInterval


def batch_intervals(model: LearnedModel, S: np.ndarray) -> list:
    """`model.interval(s, fast=True, wrapped=True)` for every row s of S (N, n), wrapped states."""
    if not model.has_data:  # the prior: per state, as one state computes it
        return [model.interval(s, fast=True, wrapped=True) for s in S]
    lo, hi = model.system.action_low, model.system.action_high
    if model.k == 1:
        ap = model.gp.affine_predict_fast(S)
        half = np.maximum(model.k_delta * _box_std_rows(ap.Q, lo, hi), model.min_halfwidth)
        src = model.source
        return [ResidualInterval(float(ap.m0[i]), ap.m1[i], float(half[i]) + model.margin, src) for i in range(len(S))]
    return _several(model, S)


def _several(model: LearnedModel, S: np.ndarray) -> list:
    """k > 1: `LearnedModel.interval_arrays` per state (its prior and the GP inputs as one state computes
    them), each direction's GP over all states at once."""
    N, k = len(S), model.k
    parts = [model.prior_box(S[i : i + 1]) for i in range(N)]
    m0 = np.concatenate([p[0] for p in parts])
    m1 = np.concatenate([p[1] for p in parts])
    half = np.concatenate([p[2] for p in parts])
    prior = np.ones(half.shape, bool)
    lo, hi = model.system.action_low, model.system.action_high
    inputs = model.inputs if model.inputs is not None else []
    for j, (gp, inp) in enumerate(zip(model.gps, inputs)):
        if not (model.learn and gp.is_fitted):
            continue
        feats = [inp.features(S[i : i + 1]) for i in range(N)]
        Z = np.concatenate([f[0] for f in feats])
        use = ~np.concatenate([f[1] for f in feats])
        ap = gp.affine_predict_fast(Z)
        if j in model.action_free:
            std = _rows(ap, lambda a: a.std(np.zeros(model.system.action_dim)))
            m1[use, j, :] = 0.0
        else:
            std = _box_std_rows(ap.Q, lo, hi)
            m1[use, j, :] = ap.m1[use]
        m0[use, j] = ap.m0[use]
        half[use, j] = np.maximum(model.k_delta * std[use], model.min_halfwidths[j])
        prior[use, j] = False
    half = half + model.margins[None, :]
    srcs = model.direction_sources
    fallback = "bound" if model.prior_bound is not None else "prior"
    return [
        tuple(
            ResidualInterval(
                float(m0[i, j]), np.asarray(m1[i, j], float), float(half[i, j]), fallback if prior[i, j] else srcs[j]
            )
            for j in range(k)
        )
        for i in range(N)
    ]


def _box_std_rows(Q: np.ndarray, low, high) -> np.ndarray:
    """`AffinePrediction.box_std` state by state (N,): its contraction per state, as for one state (`_rows`),
    the rest over all states."""
    V = box_vertices(low, high)
    V = np.concatenate([np.ones((len(V), 1)), V], axis=1)
    var = np.concatenate([np.einsum("vi,nij,vj->nv", V, Q[i : i + 1], V) for i in range(len(Q))])
    return np.sqrt(np.maximum(var.max(axis=1), 0.0))


def _rows(ap: AffinePrediction, fn) -> np.ndarray:
    """fn (a std of `AffinePrediction`) state by state: its contraction over the variance's quadratic form is
    not the same sum for one state and for many, so each state gets its one-state call."""
    return np.array([fn(AffinePrediction(*(x[i : i + 1] for x in ap.__dict__.values())))[0] for i in range(len(ap.m0))])


def prime_interval(model: LearnedModel, s: np.ndarray, interval) -> None:
    """Make `interval` the model's remembered interval at the wrapped state s (n,): `LearnedModel.interval` keeps
    the last state's answer under `(state bytes, model version)`, and returns it for that state."""
    model.remember_interval(s, interval)


def primed(flt, S: np.ndarray, A: np.ndarray) -> BatchResult:
    """`certify` state by state, the model's intervals computed for all states first (exactly the same)."""
    if not (flt.fast_path and isinstance(flt.model, LearnedModel)):
        return BatchResult.of([flt.certify(s, a) for s, a in zip(S, A)], len(flt.low))
    out = []
    for s, a, iv in zip(S, A, batch_intervals(flt.model, S)):
        prime_interval(flt.model, s, iv)
        out.append(flt.certify(s, a))
    return BatchResult.of(out, len(flt.low))
