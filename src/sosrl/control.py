"""Linear-quadratic control helpers: discrete-time LQR (Riccati) and a saturated linear state feedback.

For `x+ = A x + B u` and the stage cost `x' Q x + u' R u`, the infinite-horizon optimum is `u = -K x` with

    P = A' P A - A' P B (R + B' P B)^{-1} B' P A + Q,      K = (R + B' P B)^{-1} B' P A

(the discrete algebraic Riccati equation, solved by `scipy.linalg.solve_discrete_are`). A shared
utility: it imports nothing from sosrl.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg


def dlqr(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time LQR: the gain K (m, n) of `u = -K x` and the Riccati solution P (n, n).

    Shapes: A (n, n), B (n, m), Q (n, n) symmetric PSD, R (m, m) symmetric PD. Raises ValueError on
    inconsistent shapes, a non-symmetric or indefinite weight, or when no stabilising solution exists
    (e.g. (A, B) not stabilisable).
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, Q, R))
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape != (n, m) or Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"dlqr: inconsistent shapes A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape}")
    for name, M in (("Q", Q), ("R", R)):
        if not np.allclose(M, M.T):
            raise ValueError(f"dlqr: {name} must be symmetric, got {M.tolist()}")
    if np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ValueError(f"dlqr: Q must be positive semidefinite, got {Q.tolist()}")
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ValueError(f"dlqr: R must be positive definite, got {R.tolist()}")
    try:
        P = linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"dlqr: no stabilising solution of the Riccati equation ({err})") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if np.max(np.abs(np.linalg.eigvals(A - B @ K))) >= 1.0:
        raise ValueError("dlqr: the Riccati solution does not stabilise (A, B)")
    return K, P


@dataclass(frozen=True)
class SaturatedLinearPolicy:
    """`u(x) = clip(u_ref - K (x - x_ref), low, high)`: linear state feedback inside an action box.

    Shapes: K (m, n), x_ref (n,), u_ref, low, high (m,). Calling it with a state (n,) returns (m,).
    """

    K: np.ndarray
    low: np.ndarray
    high: np.ndarray
    x_ref: np.ndarray | None = None
    u_ref: np.ndarray | None = None
    name: str = "saturated linear feedback"

    def __post_init__(self) -> None:
        K = np.atleast_2d(np.asarray(self.K, float))
        m, n = K.shape
        low, high = np.asarray(self.low, float).reshape(-1), np.asarray(self.high, float).reshape(-1)
        if low.shape != (m,) or high.shape != (m,) or np.any(low > high):
            raise ValueError(f"action box [{low.tolist()}, {high.tolist()}] does not fit a gain of shape {K.shape}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "x_ref", np.zeros(n) if self.x_ref is None else np.asarray(self.x_ref, float))
        object.__setattr__(self, "u_ref", np.zeros(m) if self.u_ref is None else np.asarray(self.u_ref, float))

    def __call__(self, state) -> np.ndarray:
        x = np.asarray(state, float).reshape(-1)
        return np.clip(self.u_ref - self.K @ (x - self.x_ref), self.low, self.high)
