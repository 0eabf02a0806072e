"""Dense-sampling checker of the robust CBF condition where no exact oracle applies (several inputs or directions).

At a known state with one-step model `s+ = c + B a + E w`, `w` in the box `[w_lo, w_hi]` (k directions),
each barrier polynomial gives `q_i(a, w) = h_i(c + B a + E w) - (1 - gamma_i) h_i(s)`. The *sampled* worst
margin

    m_S(a) = min_i min_{w in S} q_i(a, w)

over a finite set `S` of the box (its vertices, its centre and a seeded uniform sample) is an upper bound
of the true worst-case margin `min_i min_{w in box} q_i(a, w)`; it is exact when every `q_i` is affine in
`w` (a barrier of degree 1) and S holds every vertex, since an affine function is least at a vertex. A
certified action must have `m_S(a) >= 0` (up to the certificate's tolerance): the tests use this as the
check of the SOS filter's certificates where the scalar oracle (`sosrl.barriers.oracle`) stops being exact.
"""

from __future__ import annotations

import numpy as np

from sosrl.systems.base import AffineStep

#: vertices used when the box has more than this many (a seeded subset beyond)
MAX_VERTICES = 1024
#: uniform interior samples of the box by default
N_INTERIOR = 256


def unit_box_samples(
    k: int, n_interior: int = N_INTERIOR, seed: int = 0, max_vertices: int = MAX_VERTICES
) -> np.ndarray:
    """Points of `[-1, 1]^k` (N, k): the centre, the vertices (all of them up to `max_vertices`, else a
    seeded subset) and `n_interior` seeded uniform samples."""
    rng = np.random.default_rng(seed)
    if 2**k <= max_vertices:
        bits = (np.arange(2**k)[:, None] >> np.arange(k)[None, :]) & 1
    else:
        bits = rng.integers(0, 2, size=(max_vertices, k))
    return np.vstack([np.zeros((1, k)), 2.0 * bits - 1.0, rng.uniform(-1.0, 1.0, size=(n_interior, k))])


def sampled_margins(
    h_values, h_now: np.ndarray, rates: np.ndarray, step: AffineStep, actions: np.ndarray, unit_samples: np.ndarray
) -> np.ndarray:
    """`m_S(a)` for actions (N, m) given `h_values(S) -> (P, len(S))`, the barrier values now (P,), the rates (P,).

    `unit_samples` (M, k) are points of [-1, 1]^k mapped to the box `w = w_mid + w_rad u`.
    """
    A = np.atleast_2d(np.asarray(actions, float))
    lo, hi = step.lo, step.hi
    W = 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.asarray(unit_samples, float)  # (M, k)
    base = step.c[None, :] + A @ np.asarray(step.B, float).T  # (N, n)
    S = base[:, None, :] + (W @ step.E.T)[None, :, :]  # (N, M, n)
    V = h_values(S.reshape(-1, S.shape[-1]))  # (P, N * M)
    V = V.reshape(len(h_now), len(A), len(W)) - ((1.0 - rates) * h_now)[:, None, None]
    return V.min(axis=(0, 2))


def sampled_worst_margin(
    barrier, state, step: AffineStep, actions, gamma: float | None = None, n_interior: int = N_INTERIOR, seed: int = 0
) -> np.ndarray:
    """The sampled worst margin `m_S(a)` (module docstring) of a `PolynomialBarrier` at each action (N, m) -> (N,).

    Dense sampling of the w box, plus its vertices (exact for affine-in-w conditions); an upper bound of
    the true worst-case margin otherwise. `gamma` overrides the barrier's decay rates.
    """
    state = np.asarray(state, float).reshape(-1)
    rates = barrier.rates if gamma is None else np.full(len(barrier.polynomials), float(gamma))
    h_now = np.array([float(p(state)) for p in barrier.polynomials])
    A = np.asarray(actions, float).reshape(-1, np.asarray(step.B).shape[1])

    def h_values(S):
        return np.stack([np.atleast_1d(p(S)) for p in barrier.polynomials])

    return sampled_margins(h_values, h_now, rates, step, A, unit_box_samples(step.k, n_interior, seed))
