"""The GP's per-step prediction in few numpy calls: `FastPosterior`, the constants of one fit (sosrl.models.gp).

`FastPosterior.affine_predict(s)` makes the same operations on the same numbers as
`GpResidualModel.affine_predict` (bit for bit on one machine; tests/test_fast_path_decisions.py), the GP terms'
elementwise work stacked and the constants of the fit (the data's side of every RBF, the factors of R&W eqs.
2.41-2.42) kept from one call to the next.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.models.gp_prediction import AffinePrediction
from sosrl.polynomial import monomial_values


@dataclass(frozen=True)
class FastPosterior:
    """What the fast prediction reads of one fit: the scaled data x (N, n) and u (N, m) it was fitted on, the
    hyperparameters (amplitudes (T,), length scales (T, n), noise), the data's side of every term's RBF, the basis
    exponents and the posterior's factors (`alpha` = Ky^-1 (y - H^T beta), `beta`, `V` = Ky^-1 H^T, `Ainv`,
    `Kinv`); built by `build`."""

    x: np.ndarray
    state_scale: np.ndarray
    ls: np.ndarray
    zbT: list[np.ndarray]
    zb2: np.ndarray
    amps: np.ndarray
    amps_flat: np.ndarray
    uT: np.ndarray
    noise: float
    exponents: np.ndarray
    ks: int
    P: int
    action_cols: list[tuple[int, int]]
    diag: np.ndarray
    unscale_i: np.ndarray
    unscale_j: np.ndarray
    sa: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    V: np.ndarray
    Ainv: np.ndarray
    Kinv: np.ndarray

    @classmethod
    def build(
        cls,
        x: np.ndarray,
        u: np.ndarray,
        hyper: tuple[np.ndarray, np.ndarray, float],
        zdata: list[tuple[np.ndarray, np.ndarray]],
        exponents: tuple[np.ndarray, np.ndarray],
        input_scale: np.ndarray,
        factors: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    ) -> FastPosterior:
        """From the fit: data x, u; `hyper` (amps, ls, noise); `zdata` (per term `(x / ls, |x / ls|^2)`);
        `exponents` (state part, action part); `input_scale` (n + m,); `factors` (alpha, beta, V, Ainv, Kinv)."""
        amps, ls, noise = hyper
        state_exponents, action_exponents = exponents
        state_dim, action_dim = x.shape[1], u.shape[1]
        ks, ka = len(state_exponents), len(action_exponents)
        sa = input_scale[state_dim:]
        unscale = np.concatenate([[1.0], 1.0 / sa])
        alpha, beta, V, Ainv, Kinv = factors
        return cls(
            x=x,
            state_scale=input_scale[:state_dim],
            ls=np.asarray(ls, float)[:, None, :],
            zbT=[z.T for z, _ in zdata],
            zb2=np.stack([z2 for _, z2 in zdata])[:, None, :],
            amps=np.asarray(amps, float)[:, None, None],
            amps_flat=np.asarray(amps, float),
            uT=u.T[:, None, :],
            noise=noise,
            exponents=np.vstack([state_exponents, action_exponents]),
            ks=ks,
            P=ks + action_dim * ka,
            action_cols=[(ks + j * ka, ks + (j + 1) * ka) for j in range(action_dim)],
            diag=np.arange(1 + action_dim),
            unscale_i=unscale[None, :, None],
            unscale_j=unscale[None, None, :],
            sa=sa,
            alpha=alpha,
            beta=beta,
            V=V,
            Ainv=Ainv,
            Kinv=Kinv,
        )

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
