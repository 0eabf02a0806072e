"""Closed-form SOS certificates of nonnegativity on [-1, 1] for polynomials of degree at most 2.

A univariate `p(u) = a u^2 + b u + c` is nonnegative on `[-1, 1]` exactly when

    p(u) = [1, u] S [1, u]^T + lam (1 - u^2),    S PSD (2 x 2),  lam >= 0

(Lukacs' theorem; for degree 2 the S-lemma). With `S = [[c - lam, b/2], [b/2, a + lam]]` the identity
holds for every `lam`, and `S` is PSD iff `a + lam >= 0`, `c - lam >= 0` and `(a + lam)(c - lam) >= b^2/4`.
The product is concave in `lam`, so its maximiser over `[max(0, -a), c]` (the midpoint `(c - a)/2`,
clipped) is a certificate whenever one exists. These are the step-1 programs of the SOS filter for a
barrier of degree 2 (maximise `eps` s.t. `q_i(u) - eps` has such a decomposition, for every i): their
optimum is `eps* = min_i min_[-1,1] q_i` (the caller's exact minimum, `barriers.oracle.min_on_interval`),
with the decompositions above for `q_i - eps*`. The numbers are a candidate solution only; the caller
checks it a posteriori like a solver's (`SosTemplate.check_candidate`).

>>> lam, S = quadratic_interval_certificate(-1.0, 0.0, 1.0)    # 1 - u^2 = 0 + 1 * (1 - u^2)
>>> float(lam), S.tolist()
(1.0, [[0.0, 0.0], [0.0, 0.0]])
"""

from __future__ import annotations

import numpy as np


def quadratic_interval_certificate(a: float, b: float, c: float) -> tuple[float, np.ndarray] | None:
    """`(lam, S)` with `a u^2 + b u + c = [1, u] S [1, u]^T + lam (1 - u^2)`, `lam >= 0`, the one whose `S` has
    the largest determinant (module docstring): `S` is PSD exactly when the polynomial is nonnegative on
    [-1, 1]. None when no `lam >= 0` leaves both diagonal entries of `S` nonnegative (then it is negative at
    0 or at both ends)."""
    lo = max(0.0, -a)
    if c < lo:
        return None
    lam = min(max(0.5 * (c - a), lo), c)
    S = np.array([[c - lam, 0.5 * b], [0.5 * b, a + lam]])
    return lam, S
