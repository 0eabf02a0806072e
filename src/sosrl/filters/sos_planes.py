"""Step 1 of a barrier of many planes on the planes that can bind (docs/method.md, "Large plane sets").

For a barrier of degree 1 the step-1 targets (scaled by their largest coefficient) are `q_i(u) = q0_i + g_i . u`
on the box `|u_j| <= 1`, whose minimum over the box is exactly `m_i = q0_i - sum_j |g_ij|`; the step-1 optimum is
`eps* = min_i m_i`. Computed in floating point, `m_i` is off by at most `GAMMA (|q0_i| + sum_j |g_ij|)` (any order
of the k + 1 terms' sum). A plane whose computed minimum less that bound exceeds `eps*` by `ACTIVE_TOL` therefore
has `q_i >= eps* + ACTIVE_TOL` on the whole box, above the certified value `eps* - err` of the others: its
minimum proves it, and it needs no Gram matrices. The closed-form SOS certificate (`VectorSosPath
._closed_certificate`) is built and checked a posteriori for the other planes only, padded with copies of a
binding plane to a bucket of `bucket_size` planes, so that a few small templates serve every step.

The certified value is that of the subset's check: the same `eps*` (a binding plane is in the subset), and an
error bound summed over the subset's terms only, so it is at least the full certificate's. When the subset is
more than half of the planes, or its check fails, the caller runs the full step 1 instead. For a barrier of
thousands of planes (the cart-pole's tube polytope) this removes the per-plane Gram matrices, eigenvalues and
residual rows from every step; `filter.plane_subset: false` keeps the full certificate.
"""

from __future__ import annotations

import numpy as np

#: barriers with fewer planes use the full step-1 certificate (it is as cheap there)
SUBSET_MIN_PLANES = 512
#: a plane is proved by its minimum when that exceeds eps* by this much after its rounding bound (scaled units:
#: the targets' largest coefficient is 1)
ACTIVE_TOL = 1e-9
#: the smallest bucket of planes a subset template is built for
MIN_BUCKET = 8


def rounding_bound(k: int) -> float:
    """`GAMMA`: a bound on the relative rounding error of a sum of k + 1 doubles, `(k + 1) u / (1 - (k + 1) u)`
    with `u = 2^-53`, doubled for the absolute values and the subtraction.

    >>> rounding_bound(4) < 2e-15
    True
    """
    u = np.finfo(float).eps / 2
    n = k + 1
    return float(2.0 * n * u / (1.0 - n * u))


def bucket_size(n: int) -> int:
    """The template size for a subset of `n` planes: the next power of two, at least `MIN_BUCKET`.

    >>> [bucket_size(n) for n in (1, 8, 9, 100)]
    [8, 8, 16, 128]
    """
    return max(MIN_BUCKET, 1 << max(0, int(n) - 1).bit_length())


def active_planes(T: np.ndarray, lin_cols: np.ndarray, k: int) -> tuple[np.ndarray, int]:
    """The planes of the targets `T` (P, K) that their minimum does not prove (module docstring), and a binding
    plane's index.

    >>> T = np.array([[1.0, 0.5], [0.2, 0.1], [0.2 + 1e-12, 0.1]])  # q = q0 + g u, one variable
    >>> active_planes(T, np.array([1]), 1)
    (array([1, 2]), 1)
    """
    Q0 = T[:, 0]
    total = np.abs(np.take(T, lin_cols, axis=1)).sum(axis=1)
    mins = Q0 - total
    j = int(np.argmin(mins))
    proved = mins - rounding_bound(k) * (np.abs(Q0) + total) > mins[j] + ACTIVE_TOL
    return np.flatnonzero(~proved), j


class PlaneSubset:
    """Step 1 on the planes that can bind, for a `VectorSosPath` of a degree-1 barrier (module docstring)."""

    def __init__(self, path):
        self.path = path
        self._buckets: dict[int, tuple] = {}
        #: steps certified on a subset, and those that fell back to the full step 1
        self.counts = {"subset": 0, "full": 0}

    def _bucket(self, size: int) -> tuple:
        if size not in self._buckets:
            program = self.path._template_certify((1,) * size)
            closed, layouts = self.path.closed_data(program, size)
            self._buckets[size] = (program, closed, layouts)
        return self._buckets[size]

    def solve(self, T: np.ndarray):
        """The subset's checked closed-form solution for the scaled targets `T` (P, K), or None (the caller then
        runs the full step 1)."""
        path = self.path
        active, j = active_planes(T, path._lin_cols, path.k)
        if 2 * len(active) > len(T):
            self.counts["full"] += 1
            return None
        size = bucket_size(len(active))
        idx = np.concatenate([active, np.full(size - len(active), j, dtype=active.dtype)])
        sub = T[idx]
        program, closed, layouts = self._bucket(size)
        x = path._closed_certificate(sub, closed, layouts, program.n_cols)
        sol = program.check_candidate(x, sub)
        self.counts["subset" if sol is not None else "full"] += 1
        return sol
