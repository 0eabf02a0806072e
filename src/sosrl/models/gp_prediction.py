"""The GP's posterior as values: `Prediction` (mean, std at points) and `AffinePrediction` (affine in the action).

`AffinePrediction` holds the posterior at N states as an affine mean `m0 + m1 a` and a variance `[1, a] Q [1, a]^T`
that is a convex quadratic in the action (sosrl.models.gp), so the largest std over an action box is attained at a
vertex of the box (`box_std`, `vertex_std` with the rows of `vertex_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.grids import box_vertices


@dataclass(frozen=True)
class Prediction:
    """Posterior of `d` at N points: mean (N,), std (N,)."""

    mean: np.ndarray
    std: np.ndarray

    def interval(self, k_delta: float) -> tuple[np.ndarray, np.ndarray]:
        return self.mean - k_delta * self.std, self.mean + k_delta * self.std


@dataclass(frozen=True)
class AffinePrediction:
    """The posterior at N states as functions of the action: `mean(a) = m0 + m1 a`, `var(a) = [1, a] Q [1, a]^T`.

    m0 (N,), m1 (N, m): the full posterior mean (basis and GP). r0 (N,), r1 (N, m): the part of it that is
    not the polynomial mean `h^T beta_bar` (the GP's own mean). Q (N, m+1, m+1): the predictive variance
    (noise included) as a quadratic form in `[1, a]`, positive semidefinite.
    """

    m0: np.ndarray
    m1: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    Q: np.ndarray

    def std(self, a: np.ndarray) -> np.ndarray:
        """Predictive std at action a (m,) or (N, m) -> (N,)."""
        a = np.broadcast_to(np.atleast_2d(np.asarray(a, float)), (len(self.m0), self.Q.shape[1] - 1))
        v = np.concatenate([np.ones((len(a), 1)), a], axis=1)
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", v, self.Q, v), 0.0))

    def box_std(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """max over the action box [low, high] of the std (N,): at a vertex, the variance being convex in a."""
        return self.vertex_std(vertex_rows(low, high))

    def vertex_std(self, V: np.ndarray) -> np.ndarray:
        """`box_std` from the rows `[1, vertex]` (2^m, m+1) of the box's vertices (`vertex_rows`)."""
        var = np.einsum("vi,nij,vj->nv", V, self.Q, V)
        return np.sqrt(np.maximum(var.max(axis=1), 0.0))


def vertex_rows(low, high) -> np.ndarray:
    """The rows `[1, vertex]` (2^m, m+1) of the vertices of the action box [low, high], as `box_std` builds them."""
    V = box_vertices(low, high)
    return np.concatenate([np.ones((len(V), 1)), V], axis=1)
