"""The SOS filter's scalar path's polynomial data: q_i's coefficients for one uncertainty direction and one action.

At the known state the learned model gives `s+ = c + b a + e w`, `w = w_mid + w_rad u`, `u in [-1, 1]`, and

    q_i(a, u) = h_i(c + b a + e (w_mid + w_rad u)) - (1 - gamma_i) h_i(s_t)

(`sosrl.filters.cbf_sos`, whose `ScalarSosPath` decides with them). For barriers of degree 2 the coefficients
are exact, on plain floats (`QuadraticBank`); otherwise they come from the polynomial's values at Chebyshev
nodes (the Vandermonde inverse), and the monomials above each polynomial's own degree are set to exact zeros.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sosrl.filters.sos_core import SosCore, cheb_nodes
from sosrl.univariate import poly_min_on_interval


class ChebyshevInterp:
    """Coefficients of a degree-d polynomial from its values at Chebyshev nodes (Vandermonde inverse)."""

    def __init__(self, d: int, lo: float, hi: float):
        self.nodes = 0.5 * (hi - lo) * cheb_nodes(d + 1) + 0.5 * (hi + lo)
        self.inv = np.linalg.inv(self.nodes[:, None] ** np.arange(d + 1)[None, :])


@lru_cache(maxsize=64)
def chebyshev_interp(d: int, lo: float, hi: float) -> ChebyshevInterp:
    """The `ChebyshevInterp` of degree d on [lo, hi], made once per process."""
    return ChebyshevInterp(d, lo, hi)


class ScalarPolynomials:
    """q_i's coefficients on the scalar path for the core's current barrier (module docstring): in u at one action
    (`univariate`), in (x, u) for `a = a0 + a1 x` (`bivariate`), and their worst margins (`margin_at`).

    `ix` interpolates on [-1, 1] (u, and the action box's coordinate), `iv` on [0, 1] (the search's v)."""

    def __init__(self, core: SosCore):
        self.core = core
        d = core.degree
        self.powers = np.arange(d + 1)
        self.ix = chebyshev_interp(d, -1.0, 1.0)
        self.iv = chebyshev_interp(d, 0.0, 1.0)
        # q_i's monomials x^j u^l with j + l <= deg h_i (interpolation leaves rounding noise elsewhere)
        self.pmask = np.add.outer(np.arange(d + 1), np.arange(d + 1))[None] <= np.array(core.degs)[:, None, None]

    def univariate(self, step, a, hnow):
        """Coefficients (k, d+1) of q_i(a, u) in u in [-1, 1]."""
        core = self.core
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        if core.quad is not None:  # exact closed form on plain floats (the per-step path)
            e = step.e.tolist()
            s0 = [ci + bi * a + ei * wm for ci, bi, ei in zip(step.c.tolist(), step.B[:, 0].tolist(), e)]
            rows = core.quad.univariate(s0, [ei * wr for ei in e])
            for row, keep, h in zip(rows, core.keep, hnow.tolist()):
                row[0] -= keep * h
            return np.array(rows)
        base = step.c + step.B[:, 0] * a
        S = base[None, :] + step.e[None, :] * (wm + wr * self.ix.nodes)[:, None]
        C = core.eval_h(S) @ self.ix.inv.T
        C[:, 0] -= (1.0 - core.rates) * hnow
        return C

    def bivariate(self, step, a0, a1, interp_a, hnow):
        """Coefficients (k, d+1, d+1) of q_i(x, u), a = a0 + a1 x with x on interp_a's interval."""
        core = self.core
        wm, wr = 0.5 * (step.w_lo + step.w_hi), 0.5 * (step.w_hi - step.w_lo)
        if core.quad is not None:  # exact closed form (the interpolation interval does not matter)
            b, e = step.B[:, 0].tolist(), step.e.tolist()
            s0 = [ci + bi * a0 + ei * wm for ci, bi, ei in zip(step.c.tolist(), b, e)]
            rows = core.quad.bivariate(s0, [bi * a1 for bi in b], [ei * wr for ei in e])
            for row, keep, h in zip(rows, core.keep, hnow.tolist()):
                row[0][0] -= keep * h
            return np.array(rows)
        xa, xu = interp_a.nodes, self.ix.nodes
        S = (
            step.c[None, None, :]
            + step.B[:, 0][None, None, :] * (a0 + a1 * xa)[:, None, None]
            + step.e[None, None, :] * (wm + wr * xu)[None, :, None]
        )
        V = core.eval_h(S.reshape(-1, len(step.c))).reshape(core.n_polys, len(xa), len(xu))
        C = interp_a.inv @ V @ self.ix.inv.T
        C[:, 0, 0] -= (1.0 - core.rates) * hnow
        return C * self.pmask  # each polynomial's own degree: exact zeros where interpolation leaves noise

    def univariate_at(self, Cb, x: float):
        """Coefficients (k, d+1) in u of q_i(x, u) at one x, from the bivariate coefficients (k, d+1, d+1)."""
        return (x**self.powers) @ Cb

    @staticmethod
    def margin_at(Cb, x):
        """min_i min_u q_i(x, u) for x (N,) from bivariate coefficients (k, d+1, d+1)."""
        x = np.atleast_1d(x)
        xp = x[:, None] ** np.arange(Cb.shape[1])[None, :]
        Cu = np.einsum("nj,ijk->ink", xp, Cb).reshape(-1, Cb.shape[2])  # all polynomials in one batch
        return poly_min_on_interval(Cu, -1.0, 1.0)[0].reshape(Cb.shape[0], -1).min(axis=0)
