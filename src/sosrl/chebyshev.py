"""Chebyshev interpolant of a smooth scalar function on an explicit interval, with its remainder bound.

`p_k(x) = sum_j c_j T_j((2x - lo - hi) / (hi - lo))` interpolates `f` at the Chebyshev points of the
first kind on `[lo, hi]`; the remainder `xi = max |f - p_k|` over the box is measured by dense
evaluation times a safety factor (reported, not hidden). SOS programs need the power basis in `x`:
`power_coefficients` converts once, with the domain kept explicit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial import chebyshev as C
from numpy.polynomial import polynomial as P


@dataclass(frozen=True)
class ChebyshevModel:
    """Interpolant of `func` on `[lo, hi]` of a given degree (or the least degree meeting `tol`)."""

    func: Callable[[np.ndarray], np.ndarray]
    lo: float = -3.0
    hi: float = 3.0
    degree: int | None = 7
    tol: float | None = None
    max_degree: int = 40
    n_check: int = 20001
    safety_factor: float = 1.1
    coefficients: np.ndarray = field(init=False)
    remainder_bound: float = field(init=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"Chebyshev box must satisfy lo < hi, got [{self.lo}, {self.hi}]")
        if self.degree is None and self.tol is None:
            raise ValueError("give a degree or a tolerance")
        if self.degree is not None and self.degree < 0:
            raise ValueError(f"degree must be >= 0, got {self.degree}")
        if self.tol is not None and self.tol <= 0:
            raise ValueError(f"tol must be > 0, got {self.tol}")
        degrees = [self.degree] if self.degree is not None else range(self.max_degree + 1)
        for k in degrees:
            coef = self._interpolate(k)
            xi = self._remainder(coef)
            if self.tol is None or xi <= self.tol:
                break
        else:
            raise ValueError(f"no degree <= {self.max_degree} meets tol={self.tol} (best remainder {xi:.3g})")
        object.__setattr__(self, "coefficients", coef)
        object.__setattr__(self, "remainder_bound", xi)
        if self.degree is None:
            object.__setattr__(self, "degree", len(coef) - 1)

    def _to_unit(self, x):
        return (2.0 * np.asarray(x, float) - self.lo - self.hi) / (self.hi - self.lo)

    def _interpolate(self, k: int) -> np.ndarray:
        nodes = C.chebpts1(k + 1)
        x = 0.5 * (self.hi - self.lo) * nodes + 0.5 * (self.hi + self.lo)
        return C.chebfit(nodes, self.func(x), k)

    def _remainder(self, coef) -> float:
        x = np.linspace(self.lo, self.hi, self.n_check)
        return float(self.safety_factor * np.max(np.abs(self.func(x) - C.chebval(self._to_unit(x), coef))))

    def __call__(self, x):
        return C.chebval(self._to_unit(x), self.coefficients)

    @property
    def power_coefficients(self) -> np.ndarray:
        """Coefficients `a_j` of `p_k(x) = sum_j a_j x^j` in the original variable x (increasing degree)."""
        unit = C.cheb2poly(self.coefficients)  # power basis in u = alpha x + beta
        alpha = 2.0 / (self.hi - self.lo)
        beta = -(self.hi + self.lo) / (self.hi - self.lo)
        out = np.zeros(1)
        lin = np.array([beta, alpha])
        power = np.ones(1)
        for a in unit:
            out = P.polyadd(out, a * power)
            power = P.polymul(power, lin)
        return out
