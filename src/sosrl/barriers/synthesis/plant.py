"""The polynomial model in the form the synthesis needs: an affine part plus k directions for the rest.

    s+ = A s + b + E (N(s) + Gd(s) a + w),   w in the box [w_lo, w_hi] (k,),   |a| <= a_max,

`A s + b` the affine part of the model's `F`, `E` (n, k) its uncertainty directions, `N` (k) the nonlinear part
of `F` and `Gd` (k) the actuation, both expressed along the directions (the model must have them in the span
of `E`: the least-squares coordinates are checked exactly). One input. With one direction this is the
pendulum's form `s+ = A s + b + e (n(s) + g(s) a + w)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sosrl.polynomial import Polynomial

#: relative tolerance of "lies along the directions"
SPAN_TOL = 1e-9


@dataclass(frozen=True)
class Plant:
    """`s+ = A s + b + E (N(s) + Gd(s) a + w)` in original coordinates (see the module docstring)."""

    A: np.ndarray
    b: np.ndarray
    E: np.ndarray  # (n, k)
    N: tuple[Polynomial, ...]  # (k,)
    Gd: tuple[Polynomial, ...]  # (k,)
    lo: np.ndarray  # (k,) the bound, widened to the minimum half-width
    hi: np.ndarray
    a_max: float
    box_lo: np.ndarray
    box_hi: np.ndarray
    names: tuple[str, ...]
    constraints: tuple[Polynomial, ...]

    @property
    def n_states(self) -> int:
        return len(self.b)

    @property
    def k(self) -> int:
        return int(self.E.shape[1])

    # the one-direction names of the pendulum's form
    @property
    def e(self) -> np.ndarray:
        return self.E[:, 0]

    @property
    def n(self) -> Polynomial:
        return self.N[0]

    @property
    def g(self) -> Polynomial:
        return self.Gd[0]

    @property
    def w_lo(self) -> float:
        return float(self.lo[0])

    @property
    def w_hi(self) -> float:
        return float(self.hi[0])

    def bound_json(self, v: np.ndarray):
        """A bound as barrier.json stores it: a number for one direction, a list for more."""
        return float(v[0]) if self.k == 1 else [float(x) for x in v]


def model_directions(model) -> np.ndarray:
    """The model's uncertainty directions as (n, k)."""
    e = np.asarray(model.e, float)
    return e[:, None] if e.ndim == 1 else e


def _affine_split(F: Sequence[Polynomial], n: int) -> tuple[np.ndarray, np.ndarray, list[Polynomial]]:
    """`(A, b, nonlinear parts)` of F: `F_i(s) = b_i + A_i s + nonlinear_i(s)` (terms of degree >= 2)."""
    A, b = np.zeros((n, n)), np.zeros(n)
    for i, f in enumerate(F):
        b[i], A[i] = f.affine_part()
    return A, b, [f.split_degree(1)[1] for f in F]


def _plant_one_direction(model, names, constraints, min_halfwidth: float) -> Plant:
    """The pendulum's form: nonlinearity and actuation along the one direction e (checked per coefficient)."""
    e = np.asarray(model.e, float).reshape(-1)
    n_states = len(model.F)
    k = int(np.argmax(np.abs(e)))
    A, b, nonlin = _affine_split(model.F, n_states)
    n = (nonlin[k] / e[k]).with_variables(names).drop_zeros()
    along = nonlin[k].terms()
    for i in range(n_states):
        for ex, c in nonlin[i].terms().items():
            if abs(c - e[i] * along.get(ex, 0.0) / e[k]) > 1e-9 * max(1.0, abs(c)):
                raise ValueError("the model's nonlinear part must enter along e for barrier synthesis")
    g = (model.G[k][0] / e[k]).with_variables(names)
    for i in range(n_states):
        diff = model.G[i][0] - g * e[i]
        if np.any(np.abs(diff.coefficients) > 1e-9):
            raise ValueError("the model's actuation must enter along e for barrier synthesis")
    lo, hi = float(np.asarray(model.w_lo).reshape(-1)[0]), float(np.asarray(model.w_hi).reshape(-1)[0])
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo), min_halfwidth)
    a_max = float(min(-np.asarray(model.action_low)[0], np.asarray(model.action_high)[0]))
    return Plant(
        A,
        b,
        e[:, None],
        (n,),
        (g,),
        np.array([mid - half]),
        np.array([mid + half]),
        a_max,
        np.asarray(model.box_lo, float),
        np.asarray(model.box_hi, float),
        tuple(names),
        tuple(constraints),
    )


def _along(E: np.ndarray, columns: dict[tuple[int, ...], np.ndarray], what: str) -> dict[tuple[int, ...], np.ndarray]:
    """Coordinates c (k,) with E c = f for every monomial's column f (n,); ValueError if one is off the span."""
    out = {}
    for ex, f in columns.items():
        c = np.linalg.lstsq(E, f, rcond=None)[0]
        if np.max(np.abs(E @ c - f)) > SPAN_TOL * max(1.0, float(np.max(np.abs(f)))):
            raise ValueError(
                f"the model's {what} must lie in the span of its uncertainty directions for barrier "
                f"synthesis (monomial {ex} is off it)"
            )
        out[ex] = c
    return out


def _plant_directions(model, names, constraints, min_halfwidth: float) -> Plant:
    E = model_directions(model)
    n_states, k = E.shape
    if np.linalg.matrix_rank(E) < k:
        raise ValueError("the model's uncertainty directions must be linearly independent")
    A, b, nonlin = _affine_split(model.F, n_states)
    cols: dict[tuple[int, ...], np.ndarray] = {}
    for i, rest in enumerate(nonlin):
        for ex, c in rest.terms().items():
            cols.setdefault(ex, np.zeros(n_states))[i] += c
    Nc = _along(E, cols, "nonlinear part")
    gcols: dict[tuple[int, ...], np.ndarray] = {}
    for i, row in enumerate(model.G):
        for ex, c in row[0].terms().items():
            gcols.setdefault(ex, np.zeros(n_states))[i] += c
    Gc = _along(E, gcols, "actuation")
    N = tuple(Polynomial.from_terms({ex: float(c[d]) for ex, c in Nc.items() if c[d] != 0.0}, names) for d in range(k))
    Gd = tuple(Polynomial.from_terms({ex: float(c[d]) for ex, c in Gc.items() if c[d] != 0.0}, names) for d in range(k))
    lo = np.broadcast_to(np.asarray(model.w_lo, float), (k,)).astype(float)
    hi = np.broadcast_to(np.asarray(model.w_hi, float), (k,)).astype(float)
    mid, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), min_halfwidth)
    a_max = float(min(-np.asarray(model.action_low)[0], np.asarray(model.action_high)[0]))
    return Plant(
        A,
        b,
        E,
        N,
        Gd,
        mid - half,
        mid + half,
        a_max,
        np.asarray(model.box_lo, float),
        np.asarray(model.box_hi, float),
        tuple(names),
        tuple(constraints),
    )


def plant_from_model(model, constraints: Sequence[Polynomial], min_halfwidth: float) -> Plant:
    """The model as a :class:`Plant` (ValueError when it is not of that form or has several inputs)."""
    names = model.F[0].variables
    if not names:
        raise ValueError("the model's polynomials carry no variable names")
    if len(model.G[0]) != 1:
        raise ValueError("barrier synthesis supports one action")
    if np.asarray(model.e).ndim == 1:
        return _plant_one_direction(model, names, constraints, min_halfwidth)
    return _plant_directions(model, names, constraints, min_halfwidth)
