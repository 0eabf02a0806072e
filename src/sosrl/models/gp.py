"""Gaussian-process model of the unknown term `d` with explicit polynomial basis functions (R&W 2.7).

    d(s, a) = h(s, a)^T beta + f(s, a) + noise,     beta ~ N(0, weight_std^2 I),
    h(s, a) = [x^E_state, u_j x^E_action for each action j],   x = s / scale_s,  u = a / scale_a,
    f(s, a) = f_0(x) + sum_j u_j f_j(x),   f_j ~ GP(0, amp_j RBF_j(x, x')),   noise ~ N(0, noise_level).

`h` is the polynomial mean of the paper's Lemma 1 (degree `mean_degree` in the state, `action_mean_degree`
for the action gain), so the learned model stays polynomial and control-affine. Unlike a least-squares
fit, the weights carry a Gaussian prior whose posterior enters the predictive variance (Rasmussen &
Williams, *Gaussian Processes for Machine Learning*, section 2.7, eqs. 2.41-2.42, with prior mean b = 0
and covariance B = weight_std^2 I):

    beta_bar = A^-1 H Ky^-1 y,      A = B^-1 + H Ky^-1 H^T,       Ky = K + noise_level I,
    mean(z)  = k(z)^T Ky^-1 (y - H^T beta_bar) + h(z)^T beta_bar,
    var(z)   = k(z, z) - k(z)^T Ky^-1 k(z) + r^T A^-1 r + noise_level,     r = h(z) - H Ky^-1 k(z),

so the variance grows away from the data wherever the data leave a direction of `beta` undetermined
(one constant action, for example, cannot separate the action gain from the offset). The kernel is
affine in the action (one state GP per action coordinate, `f_j` scaled by `u_j`), as the basis is:
the posterior mean is affine in `a` and the variance a convex quadratic in `a` at every state, so
`max_a std` over the action box is attained at a vertex of the box (`affine_predict`, `box_std`) and
one interval valid for every action costs two evaluations for a scalar action.

Hyperparameters (amplitudes, ARD length scales, noise) maximise the marginal likelihood of
`y ~ N(0, K + noise I + H B H^T)` (analytic gradient, L-BFGS-B) within bounds: the signal std of every
GP term is at least `min_signal_std`, a number tied to the stated prior scale of the unknown term (not to
the data's residual, which is tiny when the basis fits the data), so the variance cannot collapse away
from the data. Data are subsampled to `max_points` (the newest half and a farthest-point cover of the
older data, deterministic). Prediction is numpy with the factors cached at fit time (tested against a
dense joint-Gaussian conditioning).

The posterior's values are in sosrl.models.gp_prediction, the RBF and the subsample in sosrl.models.gp_kernel, the
per-step prediction with the fit's constants kept in sosrl.models.gp_fast.
"""

from __future__ import annotations

import copy
import logging

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from sosrl.grids import box_vertices
from sosrl.models.gp_fast import FastPosterior
from sosrl.models.gp_kernel import rbf, subsample
from sosrl.models.gp_prediction import AffinePrediction, Prediction, vertex_rows
from sosrl.polynomial import monomial_exponents, monomial_values

__all__ = ["JITTER", "AffinePrediction", "GpResidualModel", "Prediction", "box_vertices", "vertex_rows"]

log = logging.getLogger(__name__)

#: added to the diagonal of every covariance that is factorised (numerical floor, far below min_noise_level)
JITTER = 1e-10


class GpResidualModel:
    """Polynomial-basis GP of a scalar residual `d(s, a)` (module docstring); inputs `s` (N, n), `a` (N, m).

    weight_std: prior std of each basis weight on the scaled inputs. min_signal_std / max_signal_std: bounds
    of each GP term's signal std. length_scale (initial), min_length_scale / max_length_scale: bounds of the
    ARD length scales (scaled inputs). noise_level (initial) / min_noise_level: the noise variance and its
    floor (default 1e-8, a std of 1e-4: far above the float32 rounding of the applied action, and it keeps
    the Gram matrix conditioned; it also bounds how precisely the data determine the basis weights, hence
    how far the interval stays narrow when extrapolating). ridge: kept for configuration compatibility; the
    weight prior replaces it (unused).
    """

    #: a variance cover's points among its model's (`variance_cover`; set on the cover only)
    rows: np.ndarray

    def __init__(
        self,
        state_dim: int,
        action_dim: int = 1,
        mean_degree: int = 3,
        action_mean_degree: int = 0,
        max_points: int = 300,
        input_scale=None,
        length_scale: float = 1.0,
        noise_level: float = 1e-3,
        max_length_scale: float = 5.0,
        min_noise_level: float = 1e-8,
        ridge: float = 1e-6,
        seed: int = 0,
        optimize: bool = True,
        optimize_every: int = 10,
        weight_std: float = 1.0,
        min_signal_std: float = 0.02,
        max_signal_std: float = 10.0,
        min_length_scale: float = 0.1,
    ):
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
        if not (0 < min_length_scale <= length_scale <= max_length_scale):
            raise ValueError(
                f"model.length_scale must be in [min_length_scale={min_length_scale}, "
                f"max_length_scale={max_length_scale}], got {length_scale}"
            )
        if not (0 < min_noise_level <= noise_level):
            raise ValueError("model.noise_level must be >= model.min_noise_level > 0")
        if not (np.isfinite(weight_std) and weight_std > 0):
            raise ValueError(f"model.weight_std must be > 0, got {weight_std!r}")
        if not (0 < min_signal_std < max_signal_std):
            raise ValueError(
                f"the GP signal std bounds must satisfy 0 < min ({min_signal_std}) < max ({max_signal_std})"
            )
        self.length_scale, self.noise_level, self.ridge = float(length_scale), float(noise_level), ridge
        self.min_length_scale, self.max_length_scale = float(min_length_scale), float(max_length_scale)
        self.min_noise_level = float(min_noise_level)
        self.weight_std = float(weight_std)
        self.min_signal_std, self.max_signal_std = float(min_signal_std), float(max_signal_std)
        self.optimize = optimize
        if optimize_every < 1:
            raise ValueError(f"model.optimize_every must be >= 1, got {optimize_every}")
        # hyperparameters are re-optimised on the first fits and then every `optimize_every` fits; in
        # between, the model is refit on the new data with the last optimised hyperparameters
        self.optimize_every = int(optimize_every)
        self.n_fits = 0
        self.seed = seed
        self._theta: np.ndarray | None = None  # log hyperparameters (see _unpack)
        self.weights: np.ndarray | None = None  # posterior mean of beta on the raw features
        self.n_fit = 0

    @property
    def is_fitted(self) -> bool:
        return self.weights is not None

    @property
    def n_terms(self) -> int:
        """Number of GP terms: the state term and one per action coordinate."""
        return 1 + self.action_dim

    # -- basis ----------------------------------------------------------------------------------
    def _scaled(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        s, a = np.atleast_2d(np.asarray(s, float)), np.atleast_2d(np.asarray(a, float))
        return s / self.input_scale[: self.state_dim], a / self.input_scale[self.state_dim :]

    def _basis_parts(self, x: np.ndarray) -> list[np.ndarray]:
        """The basis as `h(x, u) = g_0(x) + sum_j u_j g_j(x)`: [g_0, g_1, ...], each (N, P)."""
        fs = monomial_values(x, self.state_exponents)
        fa = monomial_values(x, self.action_exponents)
        ks, ka = fs.shape[1], fa.shape[1]
        P = ks + self.action_dim * ka
        parts = [np.hstack([fs, np.zeros((len(x), P - ks))])]
        for j in range(self.action_dim):
            g = np.zeros((len(x), P))
            g[:, ks + j * ka : ks + (j + 1) * ka] = fa
            parts.append(g)
        return parts

    def _basis(self, x, u) -> np.ndarray:
        parts = self._basis_parts(x)
        return parts[0] + sum(u[:, j : j + 1] * parts[j + 1] for j in range(self.action_dim))

    def _raw_factor(self) -> np.ndarray:
        """Per basis function: scaled feature = raw feature * factor (so raw weight = scaled weight * factor)."""
        ss, sa = self.input_scale[: self.state_dim], self.input_scale[self.state_dim :]
        fs = 1.0 / np.prod(ss[None, :] ** self.state_exponents, axis=1)
        fa = 1.0 / np.prod(ss[None, :] ** self.action_exponents, axis=1)
        return np.concatenate([fs] + [fa / sa[j] for j in range(self.action_dim)])

    def features(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """phi(s, a) = [s^E_state, a_j * s^E_action for each action j] on the raw inputs, shape (N, K)."""
        s = np.atleast_2d(s)
        a = np.atleast_2d(a)
        fs = monomial_values(s, self.state_exponents)
        fa = monomial_values(s, self.action_exponents)
        return np.hstack([fs] + [a[:, j : j + 1] * fa for j in range(self.action_dim)])

    def mean_split(self) -> tuple[np.ndarray, np.ndarray]:
        """Posterior-mean weights of the state part (K_s,) and of the action part (m, K_a) on the raw features."""
        if self.weights is None:
            raise RuntimeError("GP model is not fitted")
        ks = len(self.state_exponents)
        return self.weights[:ks], self.weights[ks:].reshape(self.action_dim, -1)

    # -- kernel ---------------------------------------------------------------------------------
    def _unpack(self, theta) -> tuple[np.ndarray, np.ndarray, float]:
        """theta = [log amp_0, log ls_0 (n), ..., log amp_m, log ls_m (n), log noise] -> amps, ls (T, n), noise."""
        n, T = self.state_dim, self.n_terms
        t = np.asarray(theta, float)
        blocks = t[:-1].reshape(T, n + 1)
        return np.exp(blocks[:, 0]), np.exp(blocks[:, 1:]), float(np.exp(t[-1]))

    def _bounds(self) -> list[tuple[float, float]]:
        n = self.state_dim
        amp = (2 * np.log(self.min_signal_std), 2 * np.log(self.max_signal_std))
        ls = (np.log(self.min_length_scale), np.log(self.max_length_scale))
        return ([amp] + [ls] * n) * self.n_terms + [(np.log(self.min_noise_level), 0.0)]

    #: RBF(xa, xb, ls, zb_side) (sosrl.models.gp_kernel.rbf)
    _rbf = staticmethod(rbf)

    def _gp_terms(self, xa, xb, theta) -> list[np.ndarray]:
        """The GP covariance terms without their action factors: amp_j RBF_j(xa, xb), each (Na, Nb)."""
        amps, ls, _ = self._unpack(theta)
        return [amps[j] * self._rbf(xa, xb, ls[j]) for j in range(self.n_terms)]

    def prior_covariance(self, s1, a1, s2, a2, basis: bool = True) -> np.ndarray:
        """The prior covariance of `d` between two point sets (no noise): GP kernel (+ `h B h'^T` with basis).

        Uses the fitted hyperparameters; the reference for tests of the fast prediction.
        """
        if self._theta is None:
            raise RuntimeError("GP model is not fitted")
        x1, u1 = self._scaled(s1, a1)
        x2, u2 = self._scaled(s2, a2)
        terms = self._gp_terms(x1, x2, self._theta)
        K = terms[0] + sum(np.outer(u1[:, j], u2[:, j]) * terms[j + 1] for j in range(self.action_dim))
        if basis:
            K = K + self.weight_std**2 * self._basis(x1, u1) @ self._basis(x2, u2).T
        return K

    @property
    def noise_variance(self) -> float:
        if self._theta is None:
            raise RuntimeError("GP model is not fitted")
        return self._unpack(self._theta)[2]

    # -- fitting --------------------------------------------------------------------------------
    def _subsample(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Indices of at most max_points rows: the newest half and a farthest-point cover of the older rows
        (sosrl.models.gp_kernel.subsample)."""
        return subsample(x, u, self.max_points)

    def _nll(self, theta, x, u, y, H) -> tuple[float, np.ndarray]:
        """Negative log marginal likelihood of y ~ N(0, K + noise I + H B H^T) and its gradient in theta."""
        terms = self._gp_terms(x, x, theta)
        uu = [np.ones((len(x), len(x)))] + [np.outer(u[:, j], u[:, j]) for j in range(self.action_dim)]
        _, ls, noise = self._unpack(theta)
        S = sum(t * f for t, f in zip(terms, uu)) + (noise + JITTER) * np.eye(len(x)) + self.weight_std**2 * H @ H.T
        try:
            c = cho_factor(S, lower=True)
        except np.linalg.LinAlgError:
            return 1e25, np.zeros_like(theta)
        alpha = cho_solve(c, y)
        nll = 0.5 * float(y @ alpha) + float(np.sum(np.log(np.diag(c[0])))) + 0.5 * len(y) * np.log(2 * np.pi)
        W = cho_solve(c, np.eye(len(y))) - np.outer(alpha, alpha)
        grad = []
        for j, (t, f) in enumerate(zip(terms, uu)):
            Kj = t * f
            grad.append(0.5 * float(np.sum(W * Kj)))  # d/d log amp
            for d in range(self.state_dim):
                D2 = (x[:, d : d + 1] - x[:, d : d + 1].T) ** 2 / ls[j, d] ** 2
                grad.append(0.5 * float(np.sum(W * Kj * D2)))
        grad.append(0.5 * float(np.trace(W)) * noise)
        return nll, np.array(grad)

    def _initial_theta(self, y) -> np.ndarray:
        amp = np.clip(max(float(np.var(y)), self.min_signal_std**2), self.min_signal_std**2, self.max_signal_std**2)
        block = [np.log(amp)] + [np.log(self.length_scale)] * self.state_dim
        return np.array(block * self.n_terms + [np.log(self.noise_level)])

    def fit(self, s: np.ndarray, a: np.ndarray, d: np.ndarray, reoptimize: bool | None = None) -> GpResidualModel:
        """Fit the posterior to transitions (s, a) -> d; hyperparameters re-optimised on schedule (or as told)."""
        s, a, d = np.atleast_2d(s), np.atleast_2d(a), np.asarray(d, float).reshape(-1)
        if not (len(s) == len(a) == len(d)) or len(d) == 0:
            raise ValueError(f"fit needs equal non-zero lengths, got {len(s)}, {len(a)}, {len(d)}")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(a)) and np.all(np.isfinite(d))):
            raise ValueError("fit data contain NaN or inf")
        x_all, u_all = self._scaled(s, a)
        idx = self._subsample(x_all, u_all)
        x, u, y = x_all[idx], u_all[idx], d[idx]
        H = self._basis(x, u)
        if reoptimize is None:
            reoptimize = self.optimize and (
                self._theta is None or self.n_fits < 3 or self.n_fits % self.optimize_every == 0
            )
        theta = self._theta if self._theta is not None else self._initial_theta(y)
        if reoptimize:
            theta = self._optimize(theta, x, u, y, H)
        self._set_posterior(theta, x, u, y, H)
        self.n_fit = len(d)
        self.n_fits += 1
        return self

    def _optimize(self, theta0, x, u, y, H) -> np.ndarray:
        bounds = self._bounds()
        starts = [np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])]
        fresh = np.clip(self._initial_theta(y), [b[0] for b in bounds], [b[1] for b in bounds])
        if not np.allclose(fresh, starts[0]):
            starts.append(fresh)
        best, best_val = starts[0], np.inf
        for t0 in starts:
            res = minimize(
                self._nll, t0, args=(x, u, y, H), jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 200}
            )
            if np.isfinite(res.fun) and res.fun < best_val:
                best, best_val = res.x, float(res.fun)
        return np.asarray(best, float)

    def _set_posterior(self, theta, x, u, y, H) -> None:
        """Cache the factors of R&W eqs. 2.41-2.42 for prediction."""
        terms = self._gp_terms(x, x, theta)
        _, _, noise = self._unpack(theta)
        K = terms[0] + sum(np.outer(u[:, j], u[:, j]) * terms[j + 1] for j in range(self.action_dim))
        Ky = K + (noise + JITTER) * np.eye(len(x))
        L = np.linalg.cholesky(Ky)
        V = cho_solve((L, True), H)  # Ky^-1 H^T  (N, P)
        A = np.eye(H.shape[1]) / self.weight_std**2 + H.T @ V
        LA = np.linalg.cholesky(A + JITTER * np.eye(len(A)))
        beta = cho_solve((LA, True), V.T @ y)  # A^-1 H Ky^-1 y
        self._theta = np.asarray(theta, float)
        self._hyper = self._unpack(self._theta)  # amps, length scales, noise of the fitted theta
        self._x, self._u = x, u
        self._cover: tuple[tuple[int, int], GpResidualModel] | None = None  # `variance_cover`'s, by (fit, stride)
        self._fast: FastPosterior | None = None  # `affine_predict_fast`'s constants, rebuilt at first need
        # the data's side of every term's RBF (scaled points and their squared norms), as _rbf computes it
        self._zdata = [(x / ls_j, ((x / ls_j) * (x / ls_j)).sum(1)) for ls_j in self._hyper[1]]
        self._V = V
        # explicit inverses: prediction is then matmuls only (microseconds per state; tested against the
        # dense conditioning, the conditioning being bounded by the noise floor)
        self._Kinv = cho_solve((L, True), np.eye(len(x)))
        self._Ainv = cho_solve((LA, True), np.eye(len(A)))
        self._beta = beta
        self._alpha = cho_solve((L, True), y - H @ beta)  # Ky^-1 (y - H^T beta)
        self.weights = beta * self._raw_factor()

    # -- prediction -----------------------------------------------------------------------------
    def affine_predict(self, s: np.ndarray) -> AffinePrediction:
        """The posterior at states s (N, n) as an affine mean and a quadratic variance in the action.

        The GP terms are stacked (T, M, N) so that one state (the per-step query) costs a handful of numpy
        calls: one product with `Ky^-1` for every term, one contraction per quadratic form.
        """
        return self._affine_from(*self._cross(s))  # _cross refuses an unfitted model

    def _affine_from(self, x: np.ndarray, C: np.ndarray, G: np.ndarray | None = None) -> AffinePrediction:
        """`affine_predict` from the scaled states x (M, n), their k parts C (T, M, N) (`_cross`) and their basis
        parts G (T, M, P) (`_basis_parts`, computed here when not given)."""
        amps, _, noise = self._fitted_hyper()
        T, M, N = C.shape
        G = np.stack(self._basis_parts(x)) if G is None else G  # (T, M, P)
        gp_mean = (C @ self._alpha).T  # (M, T) coefficients in [1, u]
        basis_mean = (G @ self._beta).T
        KC = (C.reshape(T * M, N) @ self._Kinv).reshape(T, M, N)  # k parts times Ky^-1
        R = G - C @ self._V  # r parts (T, M, P)
        Q = np.einsum("imp,jmp->mij", R @ self._Ainv, R) - np.einsum("imn,jmn->mij", KC, C)
        Q = 0.5 * (Q + Q.transpose(0, 2, 1))
        diag = np.arange(T)
        Q[:, diag, diag] += amps
        Q[:, 0, 0] += noise
        # from [1, u] to [1, a]: u_j = a_j / scale_a_j
        sa = self.input_scale[self.state_dim :]
        unscale = np.concatenate([[1.0], 1.0 / sa])
        Q = Q * unscale[None, :, None] * unscale[None, None, :]
        mean = gp_mean + basis_mean
        return AffinePrediction(mean[:, 0], mean[:, 1:] / sa, gp_mean[:, 0], gp_mean[:, 1:] / sa, Q)

    def affine_predict_fast(self, s: np.ndarray) -> AffinePrediction:
        """`affine_predict` in fewer numpy calls: the same operations on the same numbers (bit for bit on one
        machine; tested against it), the GP terms' elementwise work stacked and the constants of the fit kept
        (`FastPosterior`, sosrl.models.gp_fast). States s (M, n) or (n,); a state's answer does not depend on the
        others."""
        if self._theta is None:
            raise RuntimeError("GP model is not fitted")
        return self._fast_posterior().affine_predict(s)

    def _fast_posterior(self) -> FastPosterior:
        """What `affine_predict_fast` reads of the fit, kept until the next fit (`_set_posterior`)."""
        fast = getattr(self, "_fast", None)
        if fast is not None and fast.x is self._x:
            return fast
        hyper = self._fitted_hyper()
        zdata = getattr(self, "_zdata", None) or [
            (self._x / l, ((self._x / l) * (self._x / l)).sum(1)) for l in hyper[1]
        ]
        self._fast = FastPosterior(
            self._x,
            self._u,
            hyper,
            zdata,
            (self.state_exponents, self.action_exponents),
            self.input_scale,
            (self._alpha, self._beta, self._V, self._Ainv, self._Kinv),
        )
        return self._fast

    def _fitted_hyper(self):
        return self._hyper if getattr(self, "_hyper", None) is not None else self._unpack(self._theta)

    def _cross(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The scaled states x (M, n) and the k parts `amp_j RBF_j(x, X) u_j` of the data (T, M, N)."""
        if self._theta is None:
            raise RuntimeError("GP model is not fitted")
        x = np.atleast_2d(np.asarray(s, float)) / self.input_scale[: self.state_dim]
        amps, ls, _ = self._fitted_hyper()
        C = np.empty((self.n_terms, len(x), len(self._x)))
        zdata = getattr(self, "_zdata", None)  # absent in a model pickled before it was kept
        for j in range(self.n_terms):
            C[j] = amps[j] * self._rbf(x, self._x, ls[j], None if zdata is None else zdata[j])
            if j:
                C[j] *= self._u[:, j - 1][None, :]
        return x, C

    def residual_mean(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The GP's own posterior mean from the k parts C (T, M, N) of M states (`_cross`) as `r0 + r1 a`:
        r0 (M,), r1 (M, m) (`AffinePrediction`'s r0, r1 without the quadratic forms)."""
        gp_mean = (C @ self._alpha).T
        return gp_mean[:, 0], gp_mean[:, 1:] / self.input_scale[self.state_dim :]

    def variance_cover(self, stride: int = 3) -> GpResidualModel:
        """The same GP conditioned on every `stride`-th of its points: its predictive variance is at least this
        model's at every input (conditioning a Gaussian on fewer observations never lowers a variance), for a
        fraction of the cost. For variances only: it is conditioned on zero targets (a variance does not depend
        on them), so its mean is not this model's. Cached until the next fit."""
        cached = getattr(self, "_cover", None)
        if cached is not None and cached[0] == (self.n_fits, stride):
            return cached[1]
        sub = copy.copy(self)
        sub._cover = None
        idx = np.arange(0, len(self._x), stride)
        x, u = self._x[idx], self._u[idx]
        sub._set_posterior(self._theta, x, u, np.zeros(len(idx)), self._basis(x, u))
        sub.rows = idx  # its points among this model's: its k parts are those columns of this model's
        self._cover = ((self.n_fits, stride), sub)
        return sub

    def predict(self, s: np.ndarray, a: np.ndarray) -> Prediction:
        """Posterior mean and std of d at (s, a); s (N, n) or (n,), a (N, m) or (m,)."""
        s, a = self._broadcast(s, a)
        ap = self.affine_predict(s)
        return Prediction(ap.m0 + np.sum(ap.m1 * a, axis=1), ap.std(a))

    def residual_predict(self, s: np.ndarray, a: np.ndarray) -> Prediction:
        """The posterior of d minus the polynomial mean `phi^T w` (the GP's own mean) and the full std."""
        s, a = self._broadcast(s, a)
        ap = self.affine_predict(s)
        return Prediction(ap.r0 + np.sum(ap.r1 * a, axis=1), ap.std(a))

    def _broadcast(self, s, a):
        s, a = np.atleast_2d(np.asarray(s, float)), np.atleast_2d(np.asarray(a, float))
        if len(a) == 1 and len(s) > 1:
            a = np.repeat(a, len(s), axis=0)
        if len(s) == 1 and len(a) > 1:
            s = np.repeat(s, len(a), axis=0)
        return s, a

    @property
    def hyperparameters(self) -> dict:
        """The fitted amplitudes (signal std), ARD length scales (scaled inputs) and noise std."""
        if self._theta is None:
            return {}
        amps, ls, noise = self._unpack(self._theta)
        return {
            "signal_std": np.sqrt(amps).tolist(),
            "length_scales": ls.tolist(),
            "noise_std": float(np.sqrt(noise)),
            "weight_std": self.weight_std,
            "points": len(self._x),
        }

    @property
    def kernel_description(self) -> str:
        if self._theta is None:
            return "unfitted"
        amps, ls, noise = self._unpack(self._theta)
        parts = [
            f"{np.sqrt(a):.3g}**2 * RBF({np.round(l, 3).tolist()})" + ("" if j == 0 else f" * u{j}u{j}'")
            for j, (a, l) in enumerate(zip(amps, ls))
        ]
        return " + ".join(parts) + f" + basis({self.weight_std:.3g}**2) + White({noise:.3g})"
