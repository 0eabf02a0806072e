"""The polynomial model used where the state is an indeterminate (barrier synthesis, DESIGN.md 3, 5).

    s+ = F(s) + G(s) a + e w,   w in [w_lo, w_hi]   for every s in the box,

`F`, `G` polynomial (Chebyshev interpolant of the smooth nominal part plus the GP's polynomial mean),
and the interval widened uniformly by the Chebyshev remainder and the residual GP's `|mean| + k sigma`
maxima over the box (dense evaluation), as DESIGN.md 3 prescribes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sosrl.polynomial import Polynomial


@dataclass(frozen=True)
class PolynomialModel:
    F: tuple[Polynomial, ...]            # n polynomials in the state
    G: tuple[tuple[Polynomial, ...], ...]  # n x m polynomials in the state
    e: np.ndarray                        # (n,) direction of the uncertainty
    w_lo: float
    w_hi: float
    box_lo: np.ndarray                   # (n,) where the bounds hold
    box_hi: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    info: dict = field(default_factory=dict)

    def next_state(self, s: np.ndarray, a: np.ndarray, w: float = 0.0) -> np.ndarray:
        """s (N, n), a (N, m) -> (N, n)."""
        s, a = np.atleast_2d(s), np.atleast_2d(a)
        out = np.stack([f(s) for f in self.F], axis=1)
        for i, row in enumerate(self.G):
            for j, g in enumerate(row):
                out[:, i] += g(s) * a[:, j]
        return out + np.asarray(w).reshape(-1, 1) * self.e[None, :]

    def with_bound(self, w_lo: float, w_hi: float, **info) -> PolynomialModel:
        return PolynomialModel(self.F, self.G, self.e, float(w_lo), float(w_hi), self.box_lo, self.box_hi,
                               self.action_low, self.action_high, {**self.info, **info})
