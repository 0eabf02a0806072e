"""Discrete LQR and the saturated linear policy: known answers, Riccati residuals, named errors."""
import numpy as np
import pytest

from sosrl.control import SaturatedLinearPolicy, dlqr, robust_admissible_set

TOL = 1e-10
GOLDEN = (1 + np.sqrt(5)) / 2


def test_scalar_riccati_has_the_golden_ratio_solution():
    # x+ = x + u, cost x^2 + u^2:  P = 1 + P - P^2 / (1 + P)  ->  P^2 - P - 1 = 0,  K = P / (1 + P)
    K, P = dlqr([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    assert P[0, 0] == pytest.approx(GOLDEN, abs=TOL)
    assert K[0, 0] == pytest.approx(GOLDEN / (1 + GOLDEN), abs=TOL)


def test_riccati_residual_and_stability_for_a_double_integrator():
    dt = 0.1
    A, B = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.5 * dt * dt], [dt]])
    Q, R = np.diag([1.0, 0.5]), np.array([[0.01]])
    K, P = dlqr(A, B, Q, R)
    residual = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q - P
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(P))
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0
    # the optimal cost from x0 is x0' P x0: check against a long closed-loop rollout
    x, cost = np.array([1.0, -0.5]), 0.0
    x0 = x.copy()
    for _ in range(2000):
        u = -K @ x
        cost += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    assert cost == pytest.approx(x0 @ P @ x0, rel=1e-9)


@pytest.mark.parametrize("args, message", [
    (([[1.0, 0.0]], [[1.0]], [[1.0]], [[1.0]]), "inconsistent shapes"),
    (([[1.0, 0.0], [0.0, 1.0]], [[1.0], [0.0]], [[1.0, 1.0], [0.0, 1.0]], [[1.0]]), "Q must be symmetric"),
    (([[1.0]], [[1.0]], [[-1.0]], [[1.0]]), "Q must be positive semidefinite"),
    (([[1.0]], [[1.0]], [[1.0]], [[0.0]]), "R must be positive definite"),
    (([[2.0]], [[0.0]], [[1.0]], [[1.0]]), "no stabilising solution|does not stabilise"),
])
def test_bad_problems_are_named(args, message):
    with pytest.raises(ValueError, match=message):
        dlqr(*args)


def test_saturated_policy_is_linear_inside_the_box_and_clips_outside():
    pi = SaturatedLinearPolicy(np.array([[2.0, 1.0]]), [-3.0], [3.0])
    np.testing.assert_allclose(pi([0.5, 0.5]), [-1.5], atol=TOL)
    np.testing.assert_allclose(pi([5.0, 0.0]), [-3.0], atol=TOL)
    np.testing.assert_allclose(pi([-5.0, 0.0]), [3.0], atol=TOL)
    shifted = SaturatedLinearPolicy(np.array([[2.0, 1.0]]), [-3.0], [3.0], x_ref=[1.0, 0.0], u_ref=[0.5])
    np.testing.assert_allclose(shifted([1.0, 0.0]), [0.5], atol=TOL)
    with pytest.raises(ValueError, match="action box"):
        SaturatedLinearPolicy(np.array([[2.0, 1.0]]), [3.0], [-3.0])


def test_robust_admissible_set_keeps_every_disturbed_trajectory_and_is_maximal(rng):
    """A double integrator under LQR with a disturbance box: simulated trajectories from the set never leave the
    constraints (constant worst-case vertex sequences and random ones); without disturbance the set is exactly
    the states whose trajectory keeps them (simulation is the oracle)."""
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    K, _ = dlqr(A, B, np.eye(2), np.array([[1.0]]))
    A_cl = A - B @ K
    C = np.vstack([np.diag([1.0, 1.0 / 2.0]), K / 3.0])      # |x| <= 1, |v| <= 2, |u| <= 3
    E = np.array([[0.0], [1.0]])
    w = 0.02
    H, b = robust_admissible_set(A_cl, C, E, [w])
    X = rng.uniform([-1.0, -2.0], [1.0, 2.0], (4000, 2))
    X = X[(b >= X @ H.T).all(axis=1)]
    assert len(X) > 500
    for seq in ("plus", "minus", "random"):
        x = X.copy()
        for _ in range(200):
            ws = {"plus": w, "minus": -w}.get(seq, rng.uniform(-w, w, (len(x), 1)))
            x = x @ A_cl.T + (np.broadcast_to(ws, (len(x), 1)) @ E.T)
            assert np.abs(x @ C.T).max() <= 1.0 + 1e-9        # never outside the constraints
            assert (x @ H.T <= b + 1e-9).all()                 # robustly invariant
    # maximal (without disturbance the set is exactly the states whose undisturbed trajectory keeps |C x| <= 1)
    H0, b0 = robust_admissible_set(A_cl, C, E, [0.0])
    Y = rng.uniform([-1.0, -2.0], [1.0, 2.0], (4000, 2))
    keeps = np.ones(len(Y), bool)
    y = Y.copy()
    for _ in range(400):
        keeps &= np.abs(y @ C.T).max(axis=1) <= 1.0
        y = y @ A_cl.T
    np.testing.assert_array_equal((b0 + 1e-12 >= Y @ H0.T).all(axis=1), keeps)
    assert (b0 + 1e-9 >= X @ H0.T).all() and (~keeps).sum() > 100   # the robust set lies inside the nominal one
    with pytest.raises(ValueError, match="exhausts a constraint"):
        robust_admissible_set(A_cl, C, E, [1.0])
