"""Chebyshev and GP known answers (docs/method.md)."""

import numpy as np
import pytest

from sosrl.models import ChebyshevModel, GpResidualModel, LearnedModel, k_delta_probability
from sosrl.models.conversion import polynomial_model
from sosrl.systems import PendulumSystem

POLY_EXACT = 1e-10


@pytest.mark.parametrize("coef", [[1.0], [0.5, -2.0], [1.0, 0.0, 3.0, -0.25]])
def test_chebyshev_is_exact_on_low_degree_polynomials(coef):
    def f(x):
        return np.polynomial.polynomial.polyval(x, coef)

    m = ChebyshevModel(f, -2.0, 3.0, degree=len(coef) - 1)
    assert m.remainder_bound < POLY_EXACT
    np.testing.assert_allclose(m.power_coefficients[: len(coef)], coef, atol=1e-9)


def test_chebyshev_sin_remainder_bound_is_honest():
    m = ChebyshevModel(np.sin, -3.0, 3.0, degree=7)
    x = np.linspace(-3, 3, 100_001)
    err = np.max(np.abs(np.sin(x) - m(x)))
    assert err <= m.remainder_bound <= 1.2 * err
    # power form equals the Chebyshev form
    np.testing.assert_allclose(np.polynomial.polynomial.polyval(x, m.power_coefficients), m(x), atol=1e-12)


def test_chebyshev_degree_from_tolerance():
    m = ChebyshevModel(np.sin, -3.0, 3.0, degree=None, tol=1e-6)
    assert m.remainder_bound <= 1e-6
    assert ChebyshevModel(np.sin, -3.0, 3.0, degree=m.degree - 1).remainder_bound > 1e-6


def test_chebyshev_bad_box():
    with pytest.raises(ValueError, match="lo < hi"):
        ChebyshevModel(np.sin, 1.0, 1.0)


def test_gp_interpolates_near_noise_free_data(rng):
    s = rng.uniform(-1, 1, size=(150, 2))
    a = rng.uniform(-1, 1, size=(150, 1))

    def f(s, a):
        return np.sin(3 * s[:, 0]) * np.cos(2 * s[:, 1]) + 0.5 * a[:, 0]

    gp = GpResidualModel(2, 1, mean_degree=1, max_points=150, min_noise_level=1e-8, noise_level=1e-6).fit(s, a, f(s, a))
    pred = gp.predict(s[:20], a[:20])
    np.testing.assert_allclose(pred.mean, f(s[:20], a[:20]), atol=1e-3)
    assert np.all(pred.std < 1e-2)
    far = gp.predict(np.array([[8.0, 8.0]]), np.array([[0.0]]))
    assert far.std[0] > 10 * pred.std.max()  # uncertainty grows away from the data


def test_fast_predict_equals_dense_joint_gaussian_conditioning(rng):
    """The cached R&W 2.7 factors give the posterior of the dense joint Gaussian with covariance K + H B H^T."""
    s = rng.uniform(-1, 1, size=(80, 2))
    a = rng.uniform(-15, 15, size=(80, 1))
    d = 0.3 * s[:, 0] ** 2 + 0.01 * a[:, 0] + 0.01 * rng.standard_normal(80)
    gp = GpResidualModel(2, 1, mean_degree=2, max_points=60, input_scale=[1, 5, 15]).fit(s, a, d)
    idx = gp._subsample(*gp._scaled(s, a))
    X, U, y = s[idx], a[idx], d[idx]
    q, qa = rng.uniform(-1.5, 1.5, size=(30, 2)), rng.uniform(-15, 15, size=(30, 1))
    noise = gp.noise_variance
    Kxx = gp.prior_covariance(X, U, X, U) + (noise + 1e-10) * np.eye(len(X))
    Kqx, Kqq = gp.prior_covariance(q, qa, X, U), gp.prior_covariance(q, qa, q, qa)
    mean = Kqx @ np.linalg.solve(Kxx, y)
    std = np.sqrt(np.diag(Kqq - Kqx @ np.linalg.solve(Kxx, Kqx.T)) + noise)
    p = gp.predict(q, qa)
    np.testing.assert_allclose(p.mean, mean, atol=1e-8)
    np.testing.assert_allclose(p.std, std, rtol=1e-6, atol=1e-9)


def test_gp_keeps_a_bounded_set(rng):
    n = 2000
    s, a = rng.uniform(-1, 1, size=(n, 2)), rng.uniform(-1, 1, size=(n, 1))
    gp = GpResidualModel(2, 1, max_points=100).fit(s, a, s[:, 0])
    assert gp.hyperparameters["points"] == 100 and gp.n_fit == n


def test_k_delta_probability():
    assert k_delta_probability(1.0) == pytest.approx(0.682689, abs=1e-6)
    assert k_delta_probability(2.0) == pytest.approx(0.954500, abs=1e-6)


def _pendulum_data(sysm, rng, n=600):
    S = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-3, 3, n)])
    A = rng.uniform(-15, 15, size=(n, 1))
    S1 = np.array([sysm.true_step(s, a) for s, a in zip(S, A)])
    return S, A, S1


def test_learned_model_prior_before_data_then_learns_the_mismatch(rng):
    sysm = PendulumSystem()
    m = LearnedModel(sysm, k_delta=2.0, prior_bound=0.7)
    st = m.step_model(np.array([0.3, 0.5]))
    assert (st.w_lo, st.w_hi) == (-0.7, 0.7)  # explicit prior, not an untrained GP
    S, A, S1 = _pendulum_data(sysm, rng)
    m.add_episode(S, A, S1)
    assert m.refit()
    for _ in range(20):
        s, a = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-2.5, 2.5)]), np.array([rng.uniform(-15, 15)])
        st = m.step_model(s, a)
        true = sysm.true_step(s, a)
        lo, hi = st.next_state(a, st.w_lo), st.next_state(a, st.w_hi)
        # the true next state lies inside the model's interval (rate row), which is narrow
        assert lo[1] - 1e-9 <= true[1] <= hi[1] + 1e-9
        assert hi[1] - lo[1] < 0.1


def test_transitions_are_aligned_with_the_applied_action(rng):
    """d_k pairs s_{k+1} with the action applied at step k (the original code's off-by-one is not copied)."""
    sysm = PendulumSystem()
    m = LearnedModel(sysm)
    S, A, S1 = _pendulum_data(sysm, rng, n=5)
    m.add_episode(S, A, S1)
    for k in range(5):
        c, B = sysm.nominal_affine(S[k])
        assert m.data.d[k] == pytest.approx(S1[k][1] - (c[1] + B[1, 0] * A[k, 0]), abs=1e-12)


def test_polynomial_model_bounds_the_true_plant(rng):
    sysm = PendulumSystem()
    m = LearnedModel(sysm, k_delta=3.0)
    S, A, S1 = _pendulum_data(sysm, rng)
    m.add_episode(S, A, S1)
    m.refit()
    pm = polynomial_model(m, [-1, -3], [1, 3])
    for s, a in zip(S[:100], A[:100]):
        nxt = pm.next_state(s, a)[0]
        true = sysm.true_step(s, a)
        w = true[1] - nxt[1]
        assert pm.w_lo - 1e-9 <= w <= pm.w_hi + 1e-9


@pytest.mark.parametrize("bad", [{"k_delta": 0.0}, {"k_delta": -1.0}, {"prior_bound": -0.1}])
def test_learned_model_refuses_bad_values(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        LearnedModel(PendulumSystem(), **bad)


def _plain_cover(max_points, x, u):
    """The farthest-point subsample written out with an (N, k, d) distance array (the reference)."""
    N, n_new = len(x), max_points // 2
    Z = np.hstack([x, u])
    chosen = list(range(N - n_new, N))
    old = Z[: N - n_new]
    d2 = np.min(((old[:, None, :] - Z[None, chosen, :]) ** 2).sum(-1), axis=1)
    picks = []
    for _ in range(max_points - n_new):
        k = int(np.argmax(d2))
        picks.append(k)
        d2 = np.minimum(d2, ((old - old[k]) ** 2).sum(1))
        d2[k] = -1.0
    return np.concatenate([np.sort(np.array(picks, int)), np.array(chosen, int)])


@pytest.mark.parametrize("n, max_points, dim", [(3000, 300, 2), (900, 301, 4), (400, 2, 3)])
def test_subsample_is_the_farthest_point_cover_of_the_plain_formula(rng, n, max_points, dim):
    x, u = rng.standard_normal((n, dim)), rng.uniform(-1, 1, (n, 1))
    x[5] = x[6]  # a duplicate
    gp = GpResidualModel(dim, 1, max_points=max_points)
    idx = gp._subsample(x, u)
    np.testing.assert_array_equal(idx, _plain_cover(max_points, x, u))
    assert len(idx) == max_points and len(np.unique(idx)) == max_points


def test_prediction_reuses_the_data_side_of_each_kernel_term_exactly(rng):
    s, a = rng.uniform(-1, 1, size=(400, 2)), rng.uniform(-1, 1, size=(400, 1))
    gp = GpResidualModel(2, 1, max_points=100).fit(s, a, np.sin(s[:, 0]) + 0.1 * a[:, 0])
    x = rng.uniform(-2, 2, size=(7, 2))
    for j, ls in enumerate(gp._hyper[1]):
        np.testing.assert_array_equal(gp._rbf(x, gp._x, ls, gp._zdata[j]), gp._rbf(x, gp._x, ls))


def test_variance_cover_never_has_less_variance(rng):
    """Conditioning on a quarter of the points: the dense-conditioning variance at every probe is at least the
    full model's (the oracle: the dense joint Gaussian of the test above, on the cover's points)."""
    s, a = rng.uniform(-1, 1, size=(300, 2)), rng.uniform(-15, 15, size=(300, 1))
    d = 0.3 * np.sin(3 * s[:, 0]) + 0.01 * a[:, 0] * s[:, 1] + 0.01 * rng.standard_normal(300)
    gp = GpResidualModel(2, 1, mean_degree=2, max_points=200, input_scale=[1, 5, 15]).fit(s, a, d)
    cover = gp.variance_cover(4)
    assert len(cover.rows) == 50 and gp.variance_cover(4) is cover  # cached until the next fit
    q, qa = rng.uniform(-1.5, 1.5, size=(400, 2)), rng.uniform(-15, 15, size=(400, 1))
    full, sub = gp.predict(q, qa).std, cover.predict(q, qa).std
    assert np.all(sub >= full * (1 - 1e-9))
    assert np.mean(sub > 1.2 * full) > 0.1  # a real difference, so the check above can fail
    # the cover is the same GP on those points: dense conditioning on them gives its variance
    X, U = gp._x[cover.rows] * gp.input_scale[:2], gp._u[cover.rows] * gp.input_scale[2:]
    noise = gp.noise_variance
    Kxx = gp.prior_covariance(X, U, X, U) + (noise + 1e-10) * np.eye(len(X))
    Kqx, Kqq = gp.prior_covariance(q, qa, X, U), gp.prior_covariance(q, qa, q, qa)
    dense = np.sqrt(np.diag(Kqq - Kqx @ np.linalg.solve(Kxx, Kqx.T)) + noise)
    np.testing.assert_allclose(sub, dense, rtol=1e-6, atol=1e-9)
    gp.fit(s[:250], a[:250], d[:250])
    assert gp.variance_cover(4) is not cover


def test_pruned_bound_over_many_states_equals_the_full_evaluation(rng):
    """residual_bound over thousands of states (pruned with the variance cover) gives the extremes of the full
    posterior at every state."""
    from sosrl.models import bounds as learned

    sysm = PendulumSystem()
    m = LearnedModel(sysm, k_delta=2.0)
    S, A, S1 = _pendulum_data(sysm, rng, n=600)
    m.add_episode(S, A, S1)
    m.refit()
    states = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-8, 8, 3000)])
    verts = learned.box_vertices(sysm.action_low, sysm.action_high)
    assert len(states) >= learned.BOUND_PRUNE_MIN_STATES
    full = learned._gp_bound_at(m, states, verts)
    exact = [0]
    plain = learned._gp_bound_at

    def counting(model, S_, v, ap=None):
        exact[0] += len(S_)
        return plain(model, S_, v, ap)

    learned._gp_bound_at = counting
    try:
        pruned = learned._pruned_gp_bound(m, states, verts)
    finally:
        learned._gp_bound_at = plain
    np.testing.assert_allclose(pruned, full, rtol=1e-12, atol=1e-14)
    assert exact[0] < len(states) // 2  # most states were settled by the cover's bound
    lo, hi = learned.residual_bound(m, states)
    assert (lo, hi) == (min(pruned[0], -m.min_halfwidth), max(pruned[1], m.min_halfwidth))


def test_the_interval_floor_follows_the_size_of_the_unknown_term():
    """`model.min_halfwidth` is at most FLOOR_FRACTION of the largest term the prior allows: the pendulum keeps its
    0.01 (its term reaches 2.52), a prior a thousand times smaller gets a floor a thousand times smaller."""
    from sosrl.models.learned import FLOOR_FRACTION

    sysm = PendulumSystem()
    assert LearnedModel(sysm).min_halfwidth == 0.01
    assert LearnedModel(sysm, prior_bound=2.5).min_halfwidth == 0.01
    small = LearnedModel(sysm, prior_bound=0.0025)
    assert small.min_halfwidth == pytest.approx(FLOOR_FRACTION * 0.0025, rel=1e-12)
    assert small.interval(np.zeros(2)).halfwidth == pytest.approx(0.0025, rel=1e-12)  # the prior itself, above it
