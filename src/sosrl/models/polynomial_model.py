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
    e: np.ndarray                        # (n,) direction of the uncertainty, or (n, k) directions
    w_lo: float                          # scalar, or (k,) for k directions
    w_hi: float
    box_lo: np.ndarray                   # (n,) where the bounds hold
    box_hi: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    info: dict = field(default_factory=dict)
    #: the system's constraint polynomials p_i(s) >= 0 (the walls of a synthesized barrier)
    constraints: tuple[Polynomial, ...] = ()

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
                               self.action_low, self.action_high, {**self.info, **info}, self.constraints)


def nominal_model(system, bound: float = 0.0, degree: int | None = None, box_lo=None, box_hi=None) -> PolynomialModel:
    """The system's nominal polynomial model with a uniform bound `|w| <= bound` plus its approximation remainder.

    Box: `system.model_box` unless given. For a system whose nominal model is the true plant's
    (`system.with_true_nominal()`), `bound=0` gives the true plant up to the approximation remainder.
    """
    nominal = system.polynomial_nominal(degree, box_lo, box_hi)
    w = float(bound or 0.0) + float(nominal.remainder[0])
    return PolynomialModel(nominal.F, nominal.G, system.disturbance_direction, -w, w, nominal.box_lo, nominal.box_hi,
                           system.action_low, system.action_high,
                           {"source": system.name, "bound": float(bound or 0.0), **nominal.info},
                           tuple(system.constraints))
