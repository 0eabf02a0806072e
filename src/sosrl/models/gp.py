"""Gaussian-process model of the unknown term `d` with a polynomial mean (the paper's Lemma 1).

`d(z) ~ phi(z)^T w + r(z)`, `z = (s, a)`: `phi` a polynomial basis of degree `mean_degree` in the state
times `[1, a]` (so the learned model stays control-affine and polynomial), `w` by ridge least squares
on all stored transitions, and `r` a zero-mean GP (scikit-learn `GaussianProcessRegressor`, ARD RBF +
white noise) on the remaining residual of a bounded subsample, giving the posterior std `sigma(z)`.
Prediction repeats scikit-learn's Algorithm 2.1 (Rasmussen & Williams) in numpy with the factor
cached at fit time, so one query costs microseconds (tested against scikit-learn's own `predict`).
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from sosrl.polynomial import monomial_exponents, monomial_values

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Prediction:
    """Posterior of `d` at N points: mean (N,), std (N,)."""

    mean: np.ndarray
    std: np.ndarray

    def interval(self, k_delta: float) -> tuple[np.ndarray, np.ndarray]:
        return self.mean - k_delta * self.std, self.mean + k_delta * self.std


class GpResidualModel:
    """Polynomial-mean GP of a scalar residual `d(s, a)`; inputs `s` (N, n), `a` (N, m)."""

    def __init__(self, state_dim: int, action_dim: int = 1, mean_degree: int = 3, action_mean_degree: int = 0,
                 max_points: int = 300, input_scale=None, length_scale: float = 1.0, noise_level: float = 1e-3,
                 max_length_scale: float = 5.0, min_noise_level: float = 1e-6, ridge: float = 1e-6, seed: int = 0,
                 optimize: bool = True, optimize_every: int = 10):
        if mean_degree < 0 or action_mean_degree < 0:
            raise ValueError("model.mean_degree and model.action_mean_degree must be >= 0")
        if max_points < 1:
            raise ValueError(f"model.max_points must be >= 1, got {max_points}")
        self.state_dim, self.action_dim = state_dim, action_dim
        self.state_exponents = monomial_exponents(state_dim, mean_degree)
        self.action_exponents = monomial_exponents(state_dim, action_mean_degree)
        self.max_points = int(max_points)
        scale = np.ones(state_dim + action_dim) if input_scale is None else np.asarray(input_scale, float)
        if scale.shape != (state_dim + action_dim,) or np.any(scale <= 0):
            raise ValueError(f"model.input_scale must be {state_dim + action_dim} positive numbers")
        self.input_scale = scale
        if not (0 < length_scale <= max_length_scale):
            raise ValueError(f"model.length_scale must be in (0, max_length_scale={max_length_scale}]")
        if not (0 < min_noise_level <= noise_level):
            raise ValueError("model.noise_level must be >= model.min_noise_level > 0")
        self.length_scale, self.noise_level, self.ridge = length_scale, noise_level, ridge
        # bounded length scales and a noise floor keep sigma from collapsing far from the data
        self.max_length_scale, self.min_noise_level = max_length_scale, min_noise_level
        self.optimize = optimize
        if optimize_every < 1:
            raise ValueError(f"model.optimize_every must be >= 1, got {optimize_every}")
        # hyperparameters are re-optimised on the first fits and then every `optimize_every` fits; in
        # between, the GP is refit on the new data with the last optimised kernel (one Cholesky factor)
        self.optimize_every = int(optimize_every)
        self.n_fits = 0
        self._rng = np.random.default_rng(seed)
        self.weights: np.ndarray | None = None
        self._gp: GaussianProcessRegressor | None = None
        self.n_fit = 0

    @property
    def is_fitted(self) -> bool:
        return self.weights is not None

    # -- polynomial mean ------------------------------------------------------------------------
    def features(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """phi(s, a) = [s^E_state, a_j * s^E_action for each action j], shape (N, K)."""
        s = np.atleast_2d(s)
        a = np.atleast_2d(a)
        fs = monomial_values(s, self.state_exponents)
        fa = monomial_values(s, self.action_exponents)
        return np.hstack([fs] + [a[:, j:j + 1] * fa for j in range(self.action_dim)])

    def mean_split(self) -> tuple[np.ndarray, np.ndarray]:
        """Weights of the state part (K_s,) and of the action part (m, K_a) of the polynomial mean."""
        if self.weights is None:
            raise RuntimeError("GP model is not fitted")
        ks = len(self.state_exponents)
        return self.weights[:ks], self.weights[ks:].reshape(self.action_dim, -1)

    # -- fitting --------------------------------------------------------------------------------
    def fit(self, s: np.ndarray, a: np.ndarray, d: np.ndarray) -> GpResidualModel:
        s, a, d = np.atleast_2d(s), np.atleast_2d(a), np.asarray(d, float).reshape(-1)
        if not (len(s) == len(a) == len(d)) or len(d) == 0:
            raise ValueError(f"fit needs equal non-zero lengths, got {len(s)}, {len(a)}, {len(d)}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(a)) and np.all(np.isfinite(d))):
            raise ValueError("fit data contain NaN or inf")
        F = self.features(s, a)
        A = F.T @ F + self.ridge * len(d) * np.eye(F.shape[1])
        self.weights = np.linalg.solve(A, F.T @ d)
        resid = d - F @ self.weights
        idx = np.arange(len(d))
        if len(d) > self.max_points:
            # keep the newest half and a uniform sample of the older data: bounded, but remembers the past
            n_new = self.max_points // 2
            old = self._rng.choice(len(d) - n_new, size=self.max_points - n_new, replace=False)
            idx = np.concatenate([np.sort(old), np.arange(len(d) - n_new, len(d))])
        Z = self._inputs(s[idx], a[idx])
        reoptimize = self.optimize and (self._gp is None or self.n_fits < 3 or self.n_fits % self.optimize_every == 0)
        if self._gp is None:
            kernel = (ConstantKernel(max(float(np.var(resid)), 1e-6), (1e-8, 1e3))
                      * RBF(np.full(Z.shape[1], self.length_scale), (1e-2, self.max_length_scale))
                      + WhiteKernel(self.noise_level, (self.min_noise_level, 1e0)))
        else:
            kernel = self._gp.kernel_  # warm start from the last optimised hyperparameters
        gp = GaussianProcessRegressor(kernel, normalize_y=False, optimizer="fmin_l_bfgs_b" if reoptimize else None,
                                      random_state=0)
        with warnings.catch_warnings():
            # hyperparameters at their bounds are expected (bounded on purpose); not an error
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(Z, resid[idx])
        self._gp = gp
        self._Z = Z
        self._alpha = gp.alpha_.reshape(-1)
        self._Kinv = cho_solve((gp.L_, True), np.eye(len(Z)))
        k1 = gp.kernel_.k1  # Constant * RBF
        self._amp = float(k1.k1.constant_value)
        self._ls = np.asarray(k1.k2.length_scale, float).reshape(-1) * np.ones(Z.shape[1])
        self._noise = float(gp.kernel_.k2.noise_level)
        self._Zs = Z / self._ls
        self._Zsq = (self._Zs * self._Zs).sum(1)
        self.n_fit = len(d)
        self.n_fits += 1
        return self

    def _inputs(self, s, a):
        return np.hstack([np.atleast_2d(s), np.atleast_2d(a)]) / self.input_scale

    # -- prediction -----------------------------------------------------------------------------
    def predict(self, s: np.ndarray, a: np.ndarray) -> Prediction:
        """Posterior mean and std of d at (s, a); s (N, n) or (n,), a (N, m) or (m,)."""
        if self._gp is None:
            raise RuntimeError("GP model is not fitted")
        s, a = np.atleast_2d(s), np.atleast_2d(a)
        if len(a) == 1 and len(s) > 1:
            a = np.repeat(a, len(s), axis=0)
        if len(s) == 1 and len(a) > 1:
            s = np.repeat(s, len(a), axis=0)
        res = self.residual_predict(s, a)
        return Prediction(self.features(s, a) @ self.weights + res.mean, res.std)

    def residual_predict(self, s: np.ndarray, a: np.ndarray) -> Prediction:
        """Posterior of the residual GP alone (d minus the polynomial mean); equal-length s (N, n), a (N, m)."""
        if self._gp is None:
            raise RuntimeError("GP model is not fitted")
        Z = self._inputs(s, a)
        Zs, Ts = Z / self._ls, self._Zs
        sq = (Zs * Zs).sum(1)[:, None] + self._Zsq[None, :] - 2.0 * Zs @ Ts.T
        Ks = self._amp * np.exp(-0.5 * np.maximum(sq, 0.0))
        var = self._amp + self._noise - np.sum((Ks @ self._Kinv) * Ks, axis=1)
        return Prediction(Ks @ self._alpha, np.sqrt(np.maximum(var, 0.0)))

    def residual_predict_sklearn(self, s, a) -> Prediction:
        """scikit-learn's own predict of the residual GP (the reference for the fast path)."""
        m, sd = self._gp.predict(self._inputs(s, a), return_std=True)
        return Prediction(m + self.features(s, a) @ self.weights, sd)

    @property
    def kernel_description(self) -> str:
        return str(self._gp.kernel_) if self._gp is not None else "unfitted"
