"""The exact safe-action oracle: closed-form answers, brute force, and the SOS filter measured against it."""

import numpy as np
import pytest

from sosrl.barriers import PolynomialBarrier, load_preset
from sosrl.barriers.ellipse import default_barrier
from sosrl.barriers.oracle import exact_safe_actions, total_length, worst_case_margin
from sosrl.filters import make_filter
from sosrl.models.factories import reference_model
from sosrl.polynomial import Polynomial
from sosrl.systems.base import AffineStep
from sosrl.systems.pendulum import PendulumSystem
from sosrl.univariate import poly_min_on_interval

#: a certified action may lie outside the exact set by at most this much (root refinement, solver accuracy)
ACTION_TOL = 1e-6
#: where the exact set is non-empty, the certified set must cover at least this fraction of its length
COVERAGE_MIN = 0.99
#: agreement of the oracle with closed forms / brute force
EXACT_TOL = 1e-9


def test_poly_min_on_interval_known_answers():
    # (u - 0.3)^2 - 1 on [-1, 1]: min -1 at 0.3; u^3 - u on [-1, 1]: min -2/(3 sqrt 3) at 1/sqrt 3
    C = np.array([[0.09 - 1.0, -0.6, 1.0, 0.0], [0.0, -1.0, 0.0, 1.0], [2.0, 0.0, 0.0, 0.0]])
    v, u = poly_min_on_interval(C, -1.0, 1.0)
    np.testing.assert_allclose(v, [-1.0, -2 / (3 * np.sqrt(3)), 2.0], atol=EXACT_TOL)
    np.testing.assert_allclose(u[:2], [0.3, 1 / np.sqrt(3)], atol=1e-7)


def test_integrator_closed_form():
    # s+ = s + a + w, h = 1 - s^2, gamma = 0.5, s = 0.5, w in [-0.1, 0.1]:
    # |0.5 + a + w| <= sqrt(1 - 0.5 * 0.75) for all w  <=>  a in [-0.5 - R + 0.1, -0.5 + R - 0.1]
    h = Polynomial.from_terms({(0,): 1.0, (2,): -1.0}, ("x",))
    b = PolynomialBarrier((h,), gamma=0.5)
    step = AffineStep(np.array([0.5]), np.array([[1.0]]), np.array([1.0]), -0.1, 0.1)
    R = np.sqrt(0.625)
    ((lo, hi),) = exact_safe_actions(b, np.array([0.5]), step, -3.0, 3.0)
    assert lo == pytest.approx(-0.5 - R + 0.1, abs=EXACT_TOL)
    assert hi == pytest.approx(-0.5 + R - 0.1, abs=EXACT_TOL)
    # too much uncertainty: no action is safe
    wide = AffineStep(step.c, step.B, step.e, -1.0, 1.0)
    assert exact_safe_actions(b, np.array([0.5]), wide, -3.0, 3.0) == []


def test_oracle_matches_brute_force_on_the_pendulum():
    rng = np.random.default_rng(1)
    system = PendulumSystem()
    b = load_preset("paper-ellipse", PendulumSystem())
    A = np.linspace(-15, 15, 601)
    W = np.linspace(0, 1, 401)
    for _ in range(10):
        s = rng.uniform([-1, -2], [1, 2])
        c, B = system.nominal_affine(s)
        wl = -rng.uniform(0, 0.3)
        step = AffineStep(c, B, system.disturbance_direction, wl, wl + rng.uniform(0, 0.5))
        w = step.w_lo + (step.w_hi - step.w_lo) * W
        S = c + B[:, 0] * A[:, None, None] + step.e * w[None, :, None]
        q = b.values(S.reshape(-1, 2)).reshape(len(A), len(W)) - (1 - b.gamma) * b.value(s)
        brute = q.min(axis=1)
        exact = worst_case_margin(b, s, step, A)
        assert np.all(exact <= brute + EXACT_TOL)  # the exact min is below every sampled value
        np.testing.assert_allclose(exact, brute, atol=1e-4)  # and the w-grid is fine enough to approach it
        intervals = exact_safe_actions(b, s, step, -15, 15)
        inside = np.zeros(len(A), bool)
        for lo, hi in intervals:
            inside |= (lo <= A) & (hi >= A)
        assert np.all(inside[exact > 1e-9]) and not np.any(inside[exact < -1e-9])


@pytest.fixture(scope="module")
def learned():
    system = PendulumSystem()
    model, _ = reference_model(system, n_episodes=2, seed=3)
    return system, model


def _barriers():
    lim = Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0}, ("theta", "thetadot"))
    quartic = Polynomial.from_terms(
        {(0, 0): 1.0, (4, 0): -1.0, (2, 0): -0.5, (0, 2): -0.05, (1, 1): -0.1}, ("theta", "thetadot")
    )
    d = default_barrier(PendulumSystem())
    return {
        "default": d,
        "paper": load_preset("paper-ellipse", PendulumSystem()),
        "intersection": PolynomialBarrier((d.polynomials[0], lim), 0.1, "intersection"),
        "quartic": PolynomialBarrier((quartic,), 0.2, "quartic"),
    }


@pytest.mark.parametrize(
    "name,n",
    [
        ("default", 1000),
        ("paper", 500),
        ("intersection", 200),
        ("quartic", 200),
        pytest.param("default", 5000, marks=pytest.mark.slow),
        pytest.param("quartic", 2000, marks=pytest.mark.slow),
    ],
)
def test_certified_actions_lie_in_the_exact_safe_set(learned, name, n):
    system, model = learned
    barrier = _barriers()[name]
    f = make_filter("sos", system, model, barrier=barrier)
    enforced = f.barrier  # the barrier with the walls it lacked (filter.walls)
    rng = np.random.default_rng(7 + n)
    n_cert = n_nearest = n_fault = 0
    for _ in range(n):
        s = rng.uniform([-1.05, -5.0], [1.05, 5.0])
        a_nom = np.array([rng.uniform(-20, 20)])
        r = f.certify(s, a_nom)
        step = model.step_model(s, a_nom)
        exact = exact_safe_actions(enforced, s, step, -15, 15)
        assert r.recovering == (enforced.value(s) < 0)  # outside C: recovering, never certified
        assert not (r.certified and r.recovering)
        if r.certified or r.status == "recovering":  # the condition proved (inside C or outside)
            n_cert += 1
            n_nearest += r.status == "nearest"
            a = float(r.action[0])
            assert any(lo - ACTION_TOL <= a <= hi + ACTION_TOL for lo, hi in exact), (s, a_nom, r.status, a, exact)
            assert r.margin >= -ACTION_TOL
        elif r.solver_failure:  # a declared fault (e.g. a Gram matrix just outside the PSD tolerance): fallback
            n_fault += 1
            assert r.fallback and r.status.startswith("fault:")
        else:  # uncertified only where no action is safe (or too little to certify)
            assert r.status == "infeasible"
            assert total_length(exact) < 1e-3, (s, exact)
    assert n_cert > n // 10 and n_nearest > 0
    assert n_fault <= max(1, n // 100)  # faults are rare numerical events, not a way of declining states


@pytest.mark.parametrize("nearest", ["exact", "search"])
@pytest.mark.parametrize(
    "name,n,n_grid",
    [
        ("default", 40, 121),
        ("paper", 25, 121),
        pytest.param("quartic", 150, 301, marks=pytest.mark.slow),
        pytest.param("default", 300, 301, marks=pytest.mark.slow),
    ],
)
def test_certified_set_covers_the_exact_safe_set(learned, name, n, n_grid, nearest):
    system, model = learned
    barrier = _barriers()[name]
    f = make_filter("sos", system, model, barrier=barrier, nearest=nearest)
    rng = np.random.default_rng(11)
    exact_len = covered = 0.0
    near_exact = near_cert = 0.0
    for _ in range(n):
        s = rng.uniform([-1.0, -4.0], [1.0, 4.0])
        step = model.step_model(s)
        exact = exact_safe_actions(f.barrier, s, step, -15, 15)  # the barrier the filter enforces (its walls)
        if total_length(exact) <= 0:
            continue
        # step 1 (certify a proposal): the certified fraction of a uniform grid of the exact safe set
        grid = np.linspace(-15, 15, n_grid)
        inside = np.zeros(len(grid), bool)
        for lo, hi in exact:
            inside |= (grid > lo + ACTION_TOL) & (grid < hi - ACTION_TOL)
        exact_len += inside.sum()
        covered += sum(f.certify_action(s, a, step)[0] for a in grid[inside])
        # step 2 (nearest certified action): how far towards a proposal beyond the exact set the applied
        # action gets, from the search's seed a_c (or, for the exact proposal, the far end of its interval)
        for a_nom in (-15.0, 15.0):
            r = f._certify(s, np.array([a_nom]))
            if r.status == "nearest":
                a = float(r.action[0])
                for lo, hi in exact:
                    if lo - ACTION_TOL <= a <= hi + ACTION_TOL:
                        ref = r.extra.get("a_c", lo if a_nom > a else hi)
                        near_exact += abs((hi if a_nom > ref else lo) - ref)
                        near_cert += abs(a - ref)
    assert exact_len > 100 and covered / exact_len >= COVERAGE_MIN
    assert near_exact > 0 and near_cert / near_exact >= COVERAGE_MIN
