"""The cart-pole's nominal model as polynomials (Chebyshev interpolants in theta) and the prior's dense evaluation
over the pole's parameter box (the equations, the remainder and the prior: sosrl.systems.cartpole)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sosrl.chebyshev import ChebyshevModel
from sosrl.polynomial import Polynomial
from sosrl.systems.base import NominalPolynomial
from sosrl.systems.cartpole_plant import step_batch

if TYPE_CHECKING:
    from sosrl.systems.cartpole import CartPoleSystem

#: the prior's sampled range per parameter set (`CartPoleSystem.residual_prior`)
_PRIOR: dict[Any, tuple[np.ndarray, np.ndarray]] = {}
#: safety factor of the dense bound of a dropped (not interpolated) term
DROPPED_TERM_SAFETY = 1.1
#: evaluation points of such a bound
DROPPED_TERM_POINTS = 20001
#: relative size below which an interpolation coefficient of the wrong parity is rounding noise
PARITY_TOL = 1e-10


def polynomial_nominal(
    system: CartPoleSystem, degree: int | None = None, box_lo=None, box_hi=None
) -> NominalPolynomial:
    """The nominal model with `A_j`, `g_j` (degree `degree`, default 3) and `B_j` (degree `degree - 2`)
    interpolated in theta on the box (see the module docstring); remainder (k,) along the directions (0 along
    the position corrections: the nominal model's position rows are exact)."""
    lo, hi = system.model_box
    box_lo = lo if box_lo is None else np.asarray(box_lo, float)
    box_hi = hi if box_hi is None else np.asarray(box_hi, float)
    degree = system.NOMINAL_DEGREE if degree is None else int(degree)
    if degree < 0:
        raise ValueError(f"polynomial degree must be >= 0, got {degree}")
    p = system.params
    t_lo, t_hi = float(box_lo[2]), float(box_hi[2])
    if not (-np.pi / 2 < t_lo < t_hi < np.pi / 2):
        raise ValueError(f"the model box's theta range must lie in (-pi/2, pi/2), got [{t_lo}, {t_hi}]")
    thd_max = float(max(abs(box_lo[3]), abs(box_hi[3])))
    names = system.state_names
    fits, remainder = [], np.zeros(2)
    for j in range(2):

        def part(idx: int, j: int = j):
            return lambda theta: system._nominal_terms(theta)[j][idx]

        a = ChebyshevModel(part(0), t_lo, t_hi, degree=degree)
        g = ChebyshevModel(part(2), t_lo, t_hi, degree=degree)
        if degree >= 2:
            b = ChebyshevModel(part(1), t_lo, t_hi, degree=degree - 2)
            b_coef, xi_b = b.power_coefficients, b.remainder_bound
        else:
            th = np.linspace(t_lo, t_hi, DROPPED_TERM_POINTS)
            b_coef, xi_b = np.zeros(1), DROPPED_TERM_SAFETY * float(np.max(np.abs(part(1)(th))))
        fits.append((a.power_coefficients, b_coef, g.power_coefficients))
        remainder[j] = p.dt * (a.remainder_bound + xi_b * thd_max**2 + g.remainder_bound * p.max_force)

    F, G = [], []
    for j, vel, pos in ((0, 1, 0), (1, 3, 2)):
        a_c, b_c, g_c = fits[j]
        v = {tuple(int(i == vel) for i in range(4)): 1.0}
        for key, c in _theta_terms(a_c, p.dt).items():
            v[key] = v.get(key, 0.0) + c
        for key, c in _theta_terms(b_c, p.dt, (0, 0, 0, 2)).items():
            v[key] = v.get(key, 0.0) + c
        x_pos = {tuple(int(i == pos) for i in range(4)): 1.0}
        for key, c in v.items():
            x_pos[key] = x_pos.get(key, 0.0) + p.dt * c
        F += [Polynomial.from_terms(x_pos, names), Polynomial.from_terms(v, names)]
        G += [
            (Polynomial.from_terms(_theta_terms(g_c, p.dt * p.dt), names),),
            (Polynomial.from_terms(_theta_terms(g_c, p.dt), names),),
        ]
    remainder = np.r_[remainder, np.zeros(system.uncertainty_dim - 2)]
    return NominalPolynomial(
        tuple(F),
        tuple(G),
        remainder,
        box_lo,
        box_hi,
        {"cheb_degree": degree, "cheb_interval": [t_lo, t_hi], "cheb_remainder_along_e": remainder.tolist()},
    )


def _theta_terms(coef, scale: float, extra: tuple[int, ...] = (0, 0, 0, 0)) -> dict:
    """The terms `scale c_k theta^k` (times the monomial `extra`) of interpolation coefficients `coef` in theta."""
    # A_j, B_j are odd and g_j even in theta: the other parity's interpolation coefficients are rounding
    # noise (below PARITY_TOL of the largest), dropped so that the model keeps its degree
    top = float(np.max(np.abs(coef))) if len(coef) else 0.0
    return {
        (extra[0], extra[1], extra[2] + k, extra[3]): scale * float(c)
        for k, c in enumerate(coef)
        if abs(c) > max(1e-14, PARITY_TOL * top)
    }


def cartpole_prior(system: CartPoleSystem) -> tuple[np.ndarray, np.ndarray]:
    """The sampled range (k,), (k,) of the unknown term over the model box, the force box and the parameter box
    (`CartPoleSystem.residual_prior`), cached per parameter set."""
    p = system.params
    key = p  # a frozen dataclass of numbers: hashable, and hashed in a microsecond (astuple took 40 us per step)
    if key in _PRIOR:
        return _PRIOR[key]
    n_pole, n_force, n_param = system.PRIOR_GRID
    lo, hi = system.model_box
    th, thd = np.meshgrid(np.linspace(lo[2], hi[2], n_pole), np.linspace(lo[3], hi[3], n_pole), indexing="ij")
    S = np.zeros((th.size, 4))
    S[:, 2], S[:, 3] = th.ravel(), thd.ravel()
    F = np.linspace(-p.max_force, p.max_force, n_force)
    SS, FF = np.repeat(S, n_force, axis=0), np.tile(F, len(S))
    nominal = np.stack([system.nominal_affine(s)[0] for s in S])
    B = np.stack([system.nominal_affine(s)[1][:, 0] for s in S])
    E = system.uncertainty_directions
    nom = np.repeat(nominal, n_force, axis=0) + np.repeat(B, n_force, axis=0) * FF[:, None]
    E_inv = np.linalg.pinv(E)
    d_lo, d_hi = np.full(E.shape[1], np.inf), np.full(E.shape[1], -np.inf)
    for m in np.linspace(p.pole_mass_min, p.pole_mass_max, n_param):
        for length in np.linspace(p.pole_length_min, p.pole_length_max, n_param):
            S1 = step_batch(p, SS, FF, float(m), float(length), int(p.substeps), p.integrator == "rk4")
            D = (S1 - nom) @ E_inv.T
            d_lo, d_hi = np.minimum(d_lo, D.min(axis=0)), np.maximum(d_hi, D.max(axis=0))
    _PRIOR[key] = (d_lo, d_hi)
    return d_lo, d_hi
