"""Discrete LQR and the saturated linear policy: known answers, Riccati residuals, named errors."""

import numpy as np
import pytest

from sosrl.control import (
    RobustTubeSet,
    SaturatedLinearPolicy,
    action_intervals,
    box_support,
    dlqr,
    hull_facets,
    invariant_hull,
    robust_admissible_set,
)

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


@pytest.mark.parametrize(
    "args, message",
    [
        (([[1.0, 0.0]], [[1.0]], [[1.0]], [[1.0]]), "inconsistent shapes"),
        (([[1.0, 0.0], [0.0, 1.0]], [[1.0], [0.0]], [[1.0, 1.0], [0.0, 1.0]], [[1.0]]), "Q must be symmetric"),
        (([[1.0]], [[1.0]], [[-1.0]], [[1.0]]), "Q must be positive semidefinite"),
        (([[1.0]], [[1.0]], [[1.0]], [[0.0]]), "R must be positive definite"),
        (([[2.0]], [[0.0]], [[1.0]], [[1.0]]), "no stabilising solution|does not stabilise"),
    ],
)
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
    C = np.vstack([np.diag([1.0, 1.0 / 2.0]), K / 3.0])  # |x| <= 1, |v| <= 2, |u| <= 3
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
            assert np.abs(x @ C.T).max() <= 1.0 + 1e-9  # never outside the constraints
            assert (x @ H.T <= b + 1e-9).all()  # robustly invariant
    # maximal (without disturbance the set is exactly the states whose undisturbed trajectory keeps |C x| <= 1)
    H0, b0 = robust_admissible_set(A_cl, C, E, [0.0])
    Y = rng.uniform([-1.0, -2.0], [1.0, 2.0], (4000, 2))
    keeps = np.ones(len(Y), bool)
    y = Y.copy()
    for _ in range(400):
        keeps &= np.abs(y @ C.T).max(axis=1) <= 1.0
        y = y @ A_cl.T
    np.testing.assert_array_equal((b0 + 1e-12 >= Y @ H0.T).all(axis=1), keeps)
    assert (b0 + 1e-9 >= X @ H0.T).all() and (~keeps).sum() > 100  # the robust set lies inside the nominal one
    with pytest.raises(ValueError, match="exhausts a constraint"):
        robust_admissible_set(A_cl, C, E, [1.0])


def _double_integrator():
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    K, _ = dlqr(A, B, np.eye(2), np.array([[1.0]]))
    return A, B, K, np.diag([1.0, 0.5]), np.array([[0.0], [1.0]])  # |x| <= 1, |v| <= 2, |u| <= 3, w on v


def test_action_intervals_equal_a_dense_action_grid(rng):
    """The exact certified interval against brute force: every action of a fine grid, every corner of the box."""
    H = rng.standard_normal((12, 2))
    b = rng.uniform(0.5, 1.5, 12)
    B, E = np.array([0.3, -0.8]), np.array([[1.0, 0.2], [0.0, 1.0]])
    w_lo, w_hi = np.array([-0.05, -0.02]), np.array([0.03, 0.04])
    C = rng.uniform(-0.6, 0.6, (40, 2))
    lo, hi = action_intervals(H, b, C, B, E, w_lo, w_hi, -1.0, 1.0)
    us = np.linspace(-1.0, 1.0, 20001)
    corners = np.array([[a, c] for a in (w_lo[0], w_hi[0]) for c in (w_lo[1], w_hi[1])])
    assert box_support(H @ E, w_lo, w_hi) == pytest.approx(np.max(corners @ (H @ E).T, axis=0), abs=1e-15)
    n_empty = 0
    for c, a, z in zip(C, lo, hi):
        nxt = c[None, None, :] + us[:, None, None] * B + (corners @ E.T)[None, :, :]  # (U, corners, n)
        ok = np.all(nxt @ H.T <= b + 1e-12, axis=(1, 2))
        if not ok.any():
            assert a > z
            n_empty += 1
            continue
        assert us[ok].min() == pytest.approx(a, abs=1e-4) and us[ok].max() == pytest.approx(z, abs=1e-4)
    assert 0 < n_empty < len(C)  # both cases occur


def test_tube_set_is_robustly_invariant_under_its_law_and_holds_the_admissible_set(rng):
    """Simulation is the oracle: from states of the tube set the tube law keeps the successor in it for the
    disturbance box's ends and random disturbances, inside the constraints and the input box; the LQR law's
    robust admissible set lies inside it, and the free inputs make it larger."""
    A, B, K, Cx, E = _double_integrator()
    w = 0.02
    T = RobustTubeSet(A, B, E, [w], K, Cx, -3.0, 3.0, horizon=10, tail=120)
    H0, b0 = robust_admissible_set(A - B @ K, np.vstack([Cx, K / 3.0]), E, [w])
    X = rng.uniform([-1.0, -2.0], [1.0, 2.0], (400, 2))
    inside = np.array([T.contains(x) for x in X])
    in_adm = (b0 >= X @ H0.T).all(axis=1)
    assert np.all(inside[in_adm]) and (inside & ~in_adm).sum() > 20
    for x in X[inside][:150]:
        u = T.action(x)
        assert -3.0 <= u <= 3.0
        for wk in (w, -w, rng.uniform(-w, w)):
            nxt = A @ x + B[:, 0] * u + E[:, 0] * wk
            assert np.abs(Cx @ nxt).max() <= 1.0 + 1e-9 and T.contains(nxt)
    assert T.action(np.array([1.0, 2.0])) is None  # a corner of the box that no input saves
    with pytest.raises(ValueError, match="exhausts a constraint"):
        RobustTubeSet(A, B, E, [1.0], K, Cx, -3.0, 3.0)


def test_invariant_hull_is_certified_and_simulation_keeps_every_state_in_it(rng):
    """The closed hull: every vertex certified (exact intervals); from uniform states of the hull the certified
    law keeps the double integrator in it for 150 steps of random and extreme disturbances (the oracle); it lies
    in the tube set."""
    A, B, K, Cx, E = _double_integrator()
    w = 0.02
    T = RobustTubeSet(A, B, E, [w + 1e-4], K, Cx, -3.0, 3.0, horizon=10, tail=120)
    D = rng.standard_normal((60, 2)) * np.array([1.0, 2.0])
    V, H, b, rounds = invariant_hull(A, B, E, [-w], [w], T, D)
    assert rounds >= 1 and len(V) >= 6
    assert all(T.contains(v * (1 - 1e-7)) for v in V)
    X = rng.uniform([-1.0, -2.0], [1.0, 2.0], (3000, 2))
    x = X[(b >= X @ H.T).all(axis=1)]
    assert len(x) > 300
    for t in range(150):
        lo, hi = action_intervals(H, b, x @ A.T, B, E, [-w], [w], -3.0, 3.0)
        assert np.all(lo <= hi + 1e-12)
        u = np.clip(-(x @ K.T)[:, 0], lo, hi)
        wk = rng.choice([-w, w], len(x)) if t % 2 else rng.uniform(-w, w, len(x))
        x = x @ A.T + np.outer(u, B[:, 0]) + np.outer(wk, E[:, 0])
        assert (x @ H.T <= b + 1e-9).all()
    with pytest.raises(ValueError, match="tube set is built for"):
        invariant_hull(A, B, E, [-2 * w], [2 * w], T, D)


def test_hull_facets_of_a_square_are_its_four_sides():
    H, b = hull_facets(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]))
    rows = sorted(zip(np.round(H, 12).tolist(), np.round(b, 12).tolist()))
    assert rows == [([-1.0, 0.0], 0.0), ([0.0, -1.0], 0.0), ([0.0, 1.0], 1.0), ([1.0, 0.0], 1.0)]


def test_contains_many_decides_as_one_program_per_state_with_fewer_programs(rng, monkeypatch):
    """The triage of `contains_many` (a polytope inside the tube set and one around it, from radial programs) gives
    every state's `contains` answer, on a grid that crosses the set's boundary, with fewer programs than states."""
    A, B, K, Cx, E = _double_integrator()
    T = RobustTubeSet(A, B, E, [0.02], K, Cx, -3.0, 3.0, horizon=10, tail=120)
    g = np.linspace(-1.0, 1.0, 21)
    X = np.stack(np.meshgrid(g, 2.0 * g, indexing="ij"), -1).reshape(-1, 2)
    one_by_one = np.array([T.contains(x) for x in X])
    assert 50 < one_by_one.sum() < len(X) - 50  # both answers are common
    calls = []
    contains = T.contains
    monkeypatch.setattr(T, "contains", lambda x: calls.append(1) or contains(x))
    assert np.array_equal(T.contains_many(X, batch=16), one_by_one)
    assert len(calls) < len(X) // 2
    calls.clear()
    assert np.array_equal(T.contains_many(X[:20], batch=16), one_by_one[:20])  # few states: one program each
    assert len(calls) == 20


def test_invariant_hull_plans_each_vertex_once(rng, monkeypatch):
    """A vertex that fails in several rounds gets the tube law's program once: its answer is kept."""
    A, B, K, Cx, E = _double_integrator()
    w = 0.02
    T = RobustTubeSet(A, B, E, [w + 1e-4], K, Cx, -3.0, 3.0, horizon=10, tail=120)
    D = rng.standard_normal((60, 2)) * np.array([1.0, 2.0])
    asked: list[bytes] = []
    action = T.action
    monkeypatch.setattr(T, "action", lambda x: asked.append(np.asarray(x, float).tobytes()) or action(x))
    rounds = invariant_hull(A, B, E, [-w], [w], T, D)[3]
    assert rounds >= 2  # vertices carried over rounds exist
    assert len(asked) == len(set(asked)) > 0
