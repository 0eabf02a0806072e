"""The GP's per-step prediction in few numpy calls: `FastPosterior`, the constants of one fit (sosrl.models.gp).

`FastPosterior.affine_predict(s)` makes the same operations on the same numbers as
`GpResidualModel.affine_predict` (bit for bit on one machine; tests/filters/test_fast_path_decisions.py), the GP terms'
elementwise work stacked and the constants of the fit (the data's side of every RBF, the factors of R&W eqs.
2.41-2.42) kept from one call to the next.
"""

from __future__ import annotations

import numpy as np

from sosrl.models.gp_prediction import AffinePrediction
from sosrl.polynomial import monomial_values


class FastPosterior:
    """What the fast prediction reads of one fit, kept from one call to the next.

    From the fit: the scaled data x (N, n) and u (N, m) it was fitted on; `hyper` (amplitudes (T,), length scales
    (T, n), noise); `zdata` (per term, the data's side of its RBF: `(x / ls, |x / ls|^2)`); `exponents` (the
    basis' state and action parts); `input_scale` (n + m,); `factors` (`alpha` = Ky^-1 (y - H^T beta), `beta`,
    `V` = Ky^-1 H^T, `Ainv`, `Kinv`).
    """

    def __init__(
        self,
        x: np.ndarray,
        u: np.ndarray,
        hyper: tuple[np.ndarray, np.ndarray, float],
        zdata: list[tuple[np.ndarray, np.ndarray]],
        exponents: tuple[np.ndarray, np.ndarray],
        input_scale: np.ndarray,
        factors: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    ):
        amps, ls, noise = hyper
        state_exponents, action_exponents = exponents
        n, m = x.shape[1], u.shape[1]
        ks, ka = len(state_exponents), len(action_exponents)
        self.x, self.state_scale, self.sa = x, input_scale[:n], input_scale[n:]
        # the terms stacked: length scales (T, 1, n), the data's side of the RBFs (T, 1, N), amplitudes (T, 1, 1)
        self.ls = np.asarray(ls, float)[:, None, :]
        self.zbT, self.zb2 = [z.T for z, _ in zdata], np.stack([z2 for _, z2 in zdata])[:, None, :]
        self.amps_flat = np.asarray(amps, float)
        self.amps, self.uT, self.noise = self.amps_flat[:, None, None], u.T[:, None, :], noise
        # the basis: one monomial evaluation, the action part's columns per action coordinate
        self.exponents = np.vstack([state_exponents, action_exponents])
        self.ks, self.P = ks, ks + m * ka
        self.action_cols = [(ks + j * ka, ks + (j + 1) * ka) for j in range(m)]
        self.diag = np.arange(1 + m)
        # from [1, u] to [1, a]: u_j = a_j / scale_a_j
        unscale = np.concatenate([[1.0], 1.0 / self.sa])
        self.unscale_i, self.unscale_j = unscale[None, :, None], unscale[None, None, :]
        self.alpha, self.beta, self.V, self.Ainv, self.Kinv = factors

    def affine_predict(self, s: np.ndarray) -> AffinePrediction:
        """`GpResidualModel.affine_predict` at states s (M, n) or (n,), in fewer numpy calls.

        Every small product (a state's cross term, its products with `alpha`, `beta`, `V` and `A^-1`) is the same
        BLAS call on the same shapes as for that state alone, so a state's answer does not depend on the others;
        the large product with `Ky^-1` and the contractions run over all M states at once (their rows are the
        one-state rows wherever the BLAS's are; the tests check it).
        """
        C, x = self._cross(s)
        T, M, N = C.shape
        mv = monomial_values(x, self.exponents)
        G = np.zeros((T, M, self.P))
        G[0, :, : self.ks] = mv[:, : self.ks]
        for j, (lo, hi) in enumerate(self.action_cols):
            G[j + 1, :, lo:hi] = mv[:, self.ks :]
        gp_mean, basis_mean = np.empty((M, T)), np.empty((M, T))
        R, RA = np.empty((T, M, self.P)), np.empty((T, M, self.P))
        for i in range(M):
            Ci, Gi = C[:, i : i + 1], G[:, i : i + 1]
            gp_mean[i] = (Ci @ self.alpha)[:, 0]
            basis_mean[i] = (Gi @ self.beta)[:, 0]
            R[:, i : i + 1] = Gi - Ci @ self.V
            RA[:, i : i + 1] = R[:, i : i + 1] @ self.Ainv
        KC = (C.reshape(T * M, N) @ self.Kinv).reshape(T, M, N)
        Q = np.einsum("imp,jmp->mij", RA, R) - np.einsum("imn,jmn->mij", KC, C)
        Q = 0.5 * (Q + Q.transpose(0, 2, 1))
        Q[:, self.diag, self.diag] += self.amps_flat
        Q[:, 0, 0] += self.noise
        Q = Q * self.unscale_i * self.unscale_j
        mean = gp_mean + basis_mean
        sa = self.sa
        return AffinePrediction(mean[:, 0], mean[:, 1:] / sa, gp_mean[:, 0], gp_mean[:, 1:] / sa, Q)

    def _cross(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The k parts `amp_j RBF_j(x, X) u_j` of the data (T, M, N) and the scaled states x (M, n)."""
        x = np.atleast_2d(np.asarray(s, float)) / self.state_scale
        T, M, N = len(self.amps_flat), len(x), len(self.x)
        za = x[None, :, :] / self.ls  # (T, M, n), as `rbf`'s xa / ls per term
        sq = np.add((za * za).sum(2)[:, :, None], self.zb2)
        cross = np.empty((T, M, N))
        for j in range(T):
            zbT, zj = self.zbT[j], 2.0 * za[j]
            for i in range(M):
                cross[j, i : i + 1] = zj[i : i + 1] @ zbT
        np.subtract(sq, cross, out=sq)
        np.maximum(sq, 0.0, out=sq)
        np.multiply(sq, -0.5, out=sq)
        C = np.exp(sq, out=sq)
        C *= self.amps  # amp_j RBF_j
        C[1:] *= self.uT  # times u_j for the action terms
        return C, x
