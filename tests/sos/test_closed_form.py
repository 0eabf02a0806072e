"""Closed-form step-1 certificates (sosrl.sos.interval): against a dense grid, and inside the SOS filter."""

import numpy as np
import pytest

from sosrl.barriers import load_preset
from sosrl.barriers.oracle import exact_safe_actions, min_on_interval, worst_case_margin
from sosrl.filters import make_filter
from sosrl.models.factories import reference_model
from sosrl.sos.interval import quadratic_interval_certificate
from sosrl.systems.pendulum import PendulumSystem

U = np.linspace(-1.0, 1.0, 20001)
#: the dense grid's minimum exceeds the true one by at most (max |p''| / 8) * spacing^2: below this here
GRID_TOL = 1e-7
#: the closed-form optimum and the interior-point solver's agree to this (the solver's accuracy)
OPT_TOL = 1e-6
#: a certified action may lie outside the exact safe set by at most this much (root refinement)
ACTION_TOL = 1e-6


def _coefficients(rng, n):
    return rng.uniform(-2, 2, size=(n, 3)) * rng.choice([1e-3, 1.0, 10.0], size=(n, 1))


def test_minimum_on_the_interval_equals_the_dense_grid(rng):
    for a, b, c in _coefficients(rng, 400):
        grid = float(np.min(a * U**2 + b * U + c))
        exact = min_on_interval(np.array([[c, b, a]]), -1.0, 1.0)  # the minimum the closed form certifies
        assert exact == pytest.approx(grid, abs=GRID_TOL * max(1, abs(a)))


def test_certificate_is_an_identity_and_psd_exactly_when_nonnegative_on_the_interval(rng):
    n_pos = n_neg = 0
    for a, b, c in _coefficients(rng, 600):
        m = min_on_interval(np.array([[c, b, a]]), -1.0, 1.0)
        # shift so that about half are nonnegative on [-1, 1], some of them tight (minimum exactly 0)
        c = c - m + rng.choice([0.0, 1e-3, -1e-3, 0.5, -0.5])
        m = float(np.min(a * U**2 + b * U + c))
        cert = quadratic_interval_certificate(a, b, c)
        if cert is None:
            assert m < 0
            n_neg += 1
            continue
        lam, S = cert
        assert lam >= 0
        u = rng.uniform(-1, 1, 50)
        lhs = S[0, 0] + 2 * S[0, 1] * u + S[1, 1] * u**2 + lam * (1 - u**2)
        np.testing.assert_allclose(lhs, a * u**2 + b * u + c, atol=1e-12 * max(1, abs(a), abs(b), abs(c)))
        eig = np.linalg.eigvalsh(S)[0]
        if m >= GRID_TOL * max(1, abs(a)):
            assert eig >= -1e-12 * max(1, abs(a), abs(c))
            n_pos += 1
        elif m < -GRID_TOL * max(1, abs(a)):
            assert eig < 0
            n_neg += 1
    assert n_pos > 100 and n_neg > 100


@pytest.fixture(scope="module")
def filters():
    system = PendulumSystem()
    model, _ = reference_model(system, n_episodes=2, seed=7)
    barrier = load_preset("pendulum-warm-switched", system)  # walls at rate 1 + quadratic h: degree 2
    closed = make_filter("sos", system, model, barrier=barrier)
    sdp = make_filter("sos", system, model, barrier=barrier, closed_form=False)
    return system, model, closed, sdp


def test_closed_form_is_used_for_degree_two_and_not_for_quartics(filters):
    system, model, closed, sdp = filters
    assert closed.path.closed_cols is not None and sdp.path.closed_cols is None
    quartic = make_filter("sos", system, model, barrier=load_preset("pendulum-true-deg4", system))
    assert quartic.path.closed_cols is None
    ok, val, sol = closed.certify_action(np.array([0.1, 0.2]), 0.0)
    assert sol.outcome.status == "closed_form" and sol.check.passed and ok
    ok2, val2, sol2 = sdp.certify_action(np.array([0.1, 0.2]), 0.0)
    assert sol2.outcome.solver == "clarabel" and ok2 and val == pytest.approx(val2, abs=OPT_TOL)


def test_closed_form_filter_agrees_with_the_solver_and_stays_in_the_exact_safe_set(filters):
    _, model, closed, sdp = filters
    rng = np.random.default_rng(11)
    n_certified = n_corrected = 0
    for _ in range(150):
        s = rng.uniform([-1.0, -5.0], [1.0, 5.0])
        a_nom = np.array([rng.uniform(-20, 20)])
        r0, r1 = closed.certify(s, a_nom), sdp.certify(s, a_nom)
        assert r0.certified == r1.certified or abs(r0.extra.get("exact_margin", 1.0)) < OPT_TOL
        if not r0.certified:
            continue
        n_certified += 1
        n_corrected += r0.intervened
        # the independent oracle: the applied action is in the exact safe set of the same step model
        step = model.step_model(s, a_nom)
        ivs = exact_safe_actions(closed.barrier, s, step, -15.0, 15.0)
        a = float(r0.action[0])
        assert any(lo - ACTION_TOL <= a <= hi + ACTION_TOL for lo, hi in ivs)
        assert worst_case_margin(closed.barrier, s, step, [a])[0] >= -ACTION_TOL
        if r1.certified and r0.status == r1.status == "certified":
            assert r0.extra["eps"] == pytest.approx(r1.extra["eps"], abs=OPT_TOL)
    assert n_certified > 50 and n_corrected > 10


def test_fault_injection_still_reaches_the_solver(filters):
    system, model, _, _ = filters
    f = make_filter("sos", system, model, barrier="default", fault_rate=1.0, fault_kinds=("status",))
    r = f.certify(np.array([0.1, 0.2]), [0.0])
    assert not r.certified and r.solver_failure and r.fallback


def test_closed_form_option_is_validated(filters):
    system, model, _, _ = filters
    with pytest.raises(ValueError, match=r"filter\.closed_form must be true or false"):
        make_filter("sos", system, model, closed_form="yes")
