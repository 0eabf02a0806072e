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


def robust_admissible_set(A_cl, C, E, w_bar, max_steps: int = 300, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The maximal robust output-admissible set of `x+ = A_cl x + E w`, `|w_j| <= w_bar_j`, for `|C x| <= 1`.

    `O = {x : c_i A_cl^t x <= 1 - sum_{s<t} |c_i A_cl^s E| w_bar  for every row +-c_i of C and t = 0..T}`
    (Gilbert and Tan 1991; Kolmanovsky and Gilbert 1998): every trajectory from O under the linear law keeps
    `|C x| <= 1` for every disturbance sequence in the box, and O is robustly invariant (`x in O` implies
    `A_cl x + E w in O`). Rows implied by the ones kept (a linear program each) are dropped; the recursion
    stops when a whole step adds none (then the remaining horizon adds none either, A_cl being stable: the
    usual finite determinedness, checked up to `max_steps`).

    Returns `(H, b)` with `O = {x : H x <= b}`. ValueError when the tightening exhausts a constraint (no
    robust set for this disturbance) or no step adds nothing within `max_steps`.

    >>> H, b = robust_admissible_set(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), [0.25])
    >>> H.ravel().tolist(), b.tolist()   # |x| <= 1: then |0.5 x + w| <= 0.75 keeps it
    ([1.0, -1.0], [1.0, 1.0])
    >>> robust_admissible_set(np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), [0.5])  # 0.5 / 0.1 > 1
    Traceback (most recent call last):
    ValueError: robust_admissible_set: the disturbance bound exhausts a constraint (no robust set)
    """
    from scipy.optimize import linprog

    A_cl, C, E = (np.atleast_2d(np.asarray(M, float)) for M in (A_cl, C, E))
    n = A_cl.shape[0]
    w_bar = np.broadcast_to(np.asarray(w_bar, float), (E.shape[1],))
    if np.max(np.abs(np.linalg.eigvals(A_cl))) >= 1.0:
        raise ValueError("robust_admissible_set: A_cl is not stable")
    rows: list[np.ndarray] = []
    offs: list[float] = []
    M = np.eye(n)
    tight = np.zeros(len(C))
    for _ in range(max_steps):
        added = False
        for i, r in enumerate(C @ M):
            b = 1.0 - tight[i]
            if b <= 0.0:
                raise ValueError("robust_admissible_set: the disturbance bound exhausts a constraint (no robust set)")
            for h in (r, -r):
                if rows:
                    res = linprog(-h, A_ub=np.array(rows), b_ub=np.array(offs), bounds=[(None, None)] * n,
                                  method="highs")
                    if res.status == 0 and -res.fun <= b + tol:
                        continue
                rows.append(h)
                offs.append(b)
                added = True
        if not added and len(rows) > 0:
            return np.array(rows), np.array(offs)
        tight += np.abs(C @ M @ E) @ w_bar
        M = A_cl @ M
    raise ValueError(f"robust_admissible_set: not finitely determined within {max_steps} steps")
