"""The GP's kernel and data selection: the RBF of scaled points and the deterministic subsample of the data.

    RBF(xa, xb) = exp(-0.5 |xa / ls - xb / ls|^2)      (ARD length scales ls, one per coordinate)

`subsample` keeps at most `max_points` rows: the newest half and a farthest-point cover of the older rows
(sosrl.models.gp fits the GP on them).
"""

from __future__ import annotations

import numpy as np


def rbf(
    xa: np.ndarray, xb: np.ndarray, ls: np.ndarray, zb_side: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """RBF(xa, xb) (Na, Nb) with length scales ls; `zb_side`: `(xb / ls, |xb / ls|^2)` computed before (the same
    numbers)."""
    za = xa / ls
    zb, zb2 = zb_side if zb_side is not None else (xb / ls, ((xb / ls) * (xb / ls)).sum(1))
    # exp(-0.5 max(|za|^2 + |zb|^2 - 2 za zb^T, 0)), evaluated in place (the same operations, in order)
    cross = 2.0 * za @ zb.T
    sq = np.add((za * za).sum(1)[:, None], zb2[None, :])
    np.subtract(sq, cross, out=sq)
    np.maximum(sq, 0.0, out=sq)
    np.multiply(sq, -0.5, out=sq)
    return np.exp(sq, out=sq)


def subsample(x: np.ndarray, u: np.ndarray, max_points: int) -> np.ndarray:
    """Indices of at most max_points rows of `[x, u]`: the newest half and a farthest-point cover of the older rows.

    Squared distances are summed coordinate by coordinate on contiguous columns (the same sums, in the
    same order, as a row-wise sum: the cover is that of the plain formula, without its (N, k, d) array).
    """
    N = len(x)
    if max_points >= N:
        return np.arange(N)
    n_new = max_points // 2
    Z = np.hstack([x, u])
    chosen = np.arange(N - n_new, N)
    cols = [np.ascontiguousarray(Z[: N - n_new, c]) for c in range(Z.shape[1])]

    d, e = np.empty(N - n_new), np.empty(N - n_new)

    def sq_dist(p: np.ndarray) -> np.ndarray:
        np.subtract(cols[0], p[0], out=d)
        np.multiply(d, d, out=d)
        for c in range(1, len(cols)):
            np.subtract(cols[c], p[c], out=e)
            np.multiply(e, e, out=e)
            np.add(d, e, out=d)
        return d

    d2 = np.full(N - n_new, np.inf)
    for row in chosen:
        np.minimum(d2, sq_dist(Z[row]), out=d2)
    picks = []
    for _ in range(max_points - n_new):
        k = int(np.argmax(d2))
        picks.append(k)
        np.minimum(d2, sq_dist(Z[k]), out=d2)
        d2[k] = -1.0
    return np.concatenate([np.sort(np.array(picks, int)), chosen])
