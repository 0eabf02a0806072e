"""The polynomial model used where the state is an indeterminate (barrier synthesis; docs/method.md).

    s+ = F(s) + G(s) a + E w,   w in the box [w_lo, w_hi]   for every s in the box,

`F`, `G` polynomial (Chebyshev interpolant of the smooth nominal part plus the GPs' polynomial means),
and each direction's interval widened uniformly by its approximation remainder and its residual GP's
`|mean| + k sigma` maxima over the box (dense evaluation). One uncertainty
direction: `e` (n,) and float bounds; k directions: `e` (n, k) and (k,) bounds (`E`, `lo`, `hi` give the
(n, k) / (k,) form in either case).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sosrl.polynomial import Polynomial
from sosrl.systems.base import UncertaintyBox


@dataclass(frozen=True)
class PolynomialModel(UncertaintyBox):
    F: tuple[Polynomial, ...]  # n polynomials in the state
    G: tuple[tuple[Polynomial, ...], ...]  # n x m polynomials in the state
    e: np.ndarray  # (n,) direction of the uncertainty, or (n, k) directions
    w_lo: float | np.ndarray  # scalar, or (k,) for k directions
    w_hi: float | np.ndarray
    box_lo: np.ndarray  # (n,) where the bounds hold
    box_hi: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray
    info: dict = field(default_factory=dict)
    #: the system's constraint polynomials p_i(s) >= 0 (the walls of a synthesized barrier)
    constraints: tuple[Polynomial, ...] = ()

    def linearization(self) -> tuple[np.ndarray, np.ndarray]:
        """`(A, B)` of the model at the origin: A (n, n) the coefficients of F's degree-1 terms, B (n, m) = G(0)."""
        n = len(self.F)
        A = np.stack([f.affine_part()[1] for f in self.F])
        return A, np.array([[g(np.zeros(n)) for g in row] for row in self.G])

    def affine_parts(self, s: np.ndarray) -> tuple[np.ndarray, list[list[np.ndarray]]]:
        """`F(s)` (N, n) and the entries `G_ij(s)` (N,) at states s (N, n): what `next_state` evaluates, for
        callers that step the same states under many actions."""
        s = np.atleast_2d(s)
        return np.stack([f(s) for f in self.F], axis=1), [[g(s) for g in row] for row in self.G]

    def next_state(
        self,
        s: np.ndarray,
        a: np.ndarray,
        w: float | np.ndarray = 0.0,
        parts: tuple[np.ndarray, list[list[np.ndarray]]] | None = None,
    ) -> np.ndarray:
        """s (N, n), a (N, m), w scalar or (N,) for one direction, (k,) or (N, k) for k -> (N, n).

        `parts`: `affine_parts(s)` when already computed (the same numbers either way)."""
        s, a = np.atleast_2d(s), np.atleast_2d(a)
        f_s, g_s = self.affine_parts(s) if parts is None else parts
        out = f_s.copy()
        for i, row in enumerate(g_s):
            for j, g in enumerate(row):
                out[:, i] += g * a[:, j]
        if np.asarray(self.e).ndim == 1:
            return out + np.asarray(w).reshape(-1, 1) * self.e[None, :]
        return out + np.atleast_2d(np.broadcast_to(w, (len(s), self.k))) @ self.E.T

    def with_bound(self, w_lo, w_hi, **info) -> PolynomialModel:
        """The same model with other bounds (floats for one direction, (k,) arrays for k)."""
        if np.asarray(self.e).ndim == 1:
            w_lo, w_hi = float(w_lo), float(w_hi)
        else:
            w_lo = np.broadcast_to(np.asarray(w_lo, float), (self.k,)).copy()
            w_hi = np.broadcast_to(np.asarray(w_hi, float), (self.k,)).copy()
        return PolynomialModel(
            self.F,
            self.G,
            self.e,
            w_lo,
            w_hi,
            self.box_lo,
            self.box_hi,
            self.action_low,
            self.action_high,
            {**self.info, **info},
            self.constraints,
        )


def nominal_model(system, bound: float = 0.0, degree: int | None = None, box_lo=None, box_hi=None) -> PolynomialModel:
    """The system's nominal polynomial model with a uniform bound `|w_j| <= bound` plus its approximation remainder.

    Box: `system.model_box` unless given. For a system whose nominal model is the true plant's
    (`system.with_true_nominal()`), `bound=0` gives the true plant up to the approximation remainder.
    One uncertainty direction: float bounds along `e` (n,); k directions: (k,) bounds along `E` (n, k).
    """
    nominal = system.polynomial_nominal(degree, box_lo, box_hi)
    info = {"source": system.name, "bound": float(bound or 0.0), **nominal.info}
    if system.uncertainty_dim == 1:
        w = float(bound or 0.0) + float(nominal.remainder[0])
        e, w_lo, w_hi = system.disturbance_direction, -w, w
    else:
        k = system.uncertainty_dim
        w = float(bound or 0.0) + np.broadcast_to(np.asarray(nominal.remainder, float), (k,))
        e, w_lo, w_hi = system.uncertainty_directions, -w, w.copy()
    return PolynomialModel(
        nominal.F,
        nominal.G,
        e,
        w_lo,
        w_hi,
        nominal.box_lo,
        nominal.box_hi,
        system.action_low,
        system.action_high,
        info,
        tuple(system.constraints),
    )
