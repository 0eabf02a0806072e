"""Linear-quadratic control helpers shared by every layer: discrete LQR and the saturated linear law."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time LQR of `s+ = A s + B a` with cost `sum s^T Q s + a^T R a`.

    Returns `(K, P)`: the gain of `a = -K s` (m, n) and the Riccati solution P (n, n) of
    `P = A^T P A - A^T P B (R + B^T P B)^-1 B^T P A + Q`. Raises numpy/scipy's LinAlgError when the
    Riccati equation has no stabilising solution.
    """
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def saturated_linear(K: np.ndarray, low: np.ndarray, high: np.ndarray, offset: np.ndarray | None = None):
    """The policy `s -> clip(offset - K s, low, high)` (K (m, n)), as a function of a state (n,)."""
    K = np.atleast_2d(np.asarray(K, float))
    low, high = np.asarray(low, float), np.asarray(high, float)
    a0 = np.zeros(K.shape[0]) if offset is None else np.asarray(offset, float)

    def policy(state: np.ndarray) -> np.ndarray:
        return np.clip(a0 - K @ np.asarray(state, float), low, high)

    return policy
