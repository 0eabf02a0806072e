"""The SOS filter on barriers of thousands of planes: built sparse (no dense matrix), and deciding as the exact
certified interval of the learned model says."""

from fractions import Fraction

import numpy as np
import pytest
from scipy.optimize import linprog

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.filters import make_filter
from sosrl.filters.sos_core import DENSE_BANK_BYTES, PolyBank
from sosrl.filters.sos_planes import ACTIVE_TOL, active_planes
from sosrl.models.factories import reference_model
from sosrl.polynomial import halfplanes
from sosrl.systems import make_system

#: planes added to the cart-pole's admissible set (each tangent to it, so the set is the same)
EXTRA_PLANES = 1200
#: the exact certified interval and the filter's action agree to this (N): rounding of the two computations
ACTION_TOL = 1e-6
#: the step-1 certified values of the subset and the full certificate agree to this (barrier units): their error
#: bounds, a few ulps of the planes' coefficients each
EPS_TOL = 1e-9


@pytest.fixture(scope="module")
def cartpole_sets():
    system = make_system("cartpole")
    model, data = reference_model(system, n_episodes=2, seed=0)
    H, b = system.admissible_halfplanes()
    rng = np.random.default_rng(0)
    D = rng.standard_normal((EXTRA_PLANES, 4)) / np.asarray(system.model_box[1], float)
    support = [-linprog(-d, A_ub=H, b_ub=b, bounds=[(None, None)] * 4, method="highs").fun for d in D]
    H2, b2 = np.vstack([H, D]), np.concatenate([b, support])
    big = PolynomialBarrier(tuple(halfplanes(H2, b2, system.state_names)), 1.0, "tangent-planes")
    small = PolynomialBarrier(tuple(halfplanes(H, b, system.state_names)), 1.0, "admissible")
    return system, model, data, (H2, b2), big, small


def exact_interval(system, model, H, b, s):
    """The certified actions at s of the planes `H s+ <= b` for every w of the model's interval (rate 1): an
    interval of the force, computed directly (the oracle)."""
    st = model.step_model(s)
    wm, wr = 0.5 * (st.lo + st.hi), 0.5 * (st.hi - st.lo)
    slack = b - H @ (st.c + st.E @ wm) - np.abs(H @ st.E) @ wr
    beta = H @ np.asarray(st.B, float)[:, 0]
    lo, hi = float(system.action_low[0]), float(system.action_high[0])
    up, dn = beta > 0, beta < 0  # beta a <= slack: an upper end where beta > 0, a lower end where beta < 0
    return max([lo, *list(slack[dn] / beta[dn])]), min([hi, *list(slack[up] / beta[up])])


def test_a_bank_of_thousands_of_planes_is_sparse_and_evaluates_the_same(cartpole_sets):
    _, _, data, (H2, b2), big, _ = cartpole_sets
    bank = PolyBank(big.polynomials)
    assert bank.sparse and len(big.polynomials) * len(bank.E) * 8 <= DENSE_BANK_BYTES  # 5 distinct monomials
    S = data["states"][:50]
    assert np.allclose(bank(S).T, b2[None, :] - S @ H2.T, atol=1e-12)


def test_the_filter_decides_with_thousands_of_planes_as_the_exact_interval_says(cartpole_sets):
    system, model, data, (H2, b2), big, small = cartpole_sets
    f_big = make_filter("sos", system, model, barrier=big)
    f_small = make_filter("sos", system, model, barrier=small)
    assert f_big.core.certify_program._A0_sparse is not None  # built sparse: no dense matrix of the planes
    rng = np.random.default_rng(1)
    S = data["states"][::5][:40]
    A = rng.uniform(-15.0, 15.0, size=(len(S), 1))
    decided = {"certified": 0, "nearest": 0}
    for s, a in zip(S, A):
        r_big, r_small = f_big.certify(s, a), f_small.certify(s, a)
        lo, hi = exact_interval(system, model, H2, b2, s)
        assert r_big.certified and r_big.status in decided
        decided[r_big.status] += 1
        x = float(r_big.action[0])
        assert lo - ACTION_TOL <= x <= hi + ACTION_TOL  # certified by the oracle, too
        # the tangent planes cut nothing: the same decision as the 168 planes alone
        assert r_small.status == r_big.status
        assert x == pytest.approx(float(r_small.action[0]), abs=ACTION_TOL)
        if r_big.status == "certified":
            assert x == pytest.approx(float(np.clip(a[0], -10.0, 10.0)), abs=0.0)
    assert min(decided.values()) >= 1, decided  # both paths exercised


def test_step_1_on_the_planes_that_can_bind_decides_as_the_full_certificate(cartpole_sets, monkeypatch):
    system, model, data, _, big, _ = cartpole_sets
    sub, full = (make_filter("sos", system, model, barrier=big, plane_subset=k) for k in (True, False))
    assert sub.path._subset is not None and full.path._subset is None
    rng = np.random.default_rng(2)
    S = data["states"][::7][:30]
    A = rng.uniform(-15.0, 15.0, size=(len(S), 1))
    for s, a in zip(S, A):
        r_sub, r_full = sub.certify(s, a), full.certify(s, a)
        assert (r_sub.status, r_sub.certified) == (r_full.status, r_full.certified)
        assert np.array_equal(r_sub.action, r_full.action)
        # the same eps*; the subset's error bound sums fewer terms, so its certified value is not below the full one
        assert r_sub.extra["eps"] >= r_full.extra["eps"] - EPS_TOL
        assert r_sub.extra["eps"] == pytest.approx(r_full.extra["eps"], abs=EPS_TOL)
    counts = sub.path._subset.counts
    assert counts["subset"] >= len(S) and counts["full"] == 0
    # a subset whose check fails runs the full step 1: the same decision
    for program, *_ in sub.path._subset._buckets.values():
        monkeypatch.setattr(program, "check_candidate", lambda x, t, m=None: None)
    assert sub.certify(S[0], A[0]).status == full.certify(S[0], A[0]).status
    assert counts["full"] >= 1


def test_the_planes_left_out_of_the_certificate_are_proved_by_their_exact_minimum():
    """The oracle: each plane's minimum over the box in exact rational arithmetic of the same doubles."""
    rng = np.random.default_rng(3)
    k = 4
    T = rng.uniform(-1.0, 1.0, size=(400, k + 1))
    T[:, 0] = np.abs(T[:, 0]) + 4.5  # minimum over the box >= 0.5
    T[:50, 0] = np.abs(T[:50, 1:]).sum(axis=1) + 1e-12 * rng.uniform(0, 1, 50)  # near-binding planes
    T[7, 0] = np.abs(T[7, 1:]).sum()
    active, j = active_planes(T, np.arange(1, k + 1), k)
    exact = [Fraction(row[0]) - sum(Fraction(abs(g)) for g in row[1:]) for row in T]
    eps_star = min(exact)
    assert exact[j] == eps_star and j in active
    proved = np.setdiff1d(np.arange(len(T)), active)
    assert len(proved) == len(T) - 50 and set(range(50)) <= set(active.tolist())  # the near-binding ones stay
    assert all(exact[i] >= eps_star + Fraction(ACTIVE_TOL) for i in proved)


def test_plane_subset_must_be_a_boolean(cartpole_sets):
    system, model, *_ = cartpole_sets
    with pytest.raises(ValueError, match=r"filter\.plane_subset must be true or false"):
        make_filter("sos", system, model, plane_subset="yes")
