"""Discrete LQR and the saturated linear policy: known answers, Riccati residuals, named errors."""
import numpy as np
import pytest

from sosrl.control import SaturatedLinearPolicy, dlqr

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
