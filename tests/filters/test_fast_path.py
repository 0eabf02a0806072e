"""The SOS filter's exact proposal (filter.nearest="exact"): root-finding safe set, certificates, fallback, options."""

import numpy as np
import pytest
from filter_states import learned_pendulum
from scipy.signal import convolve2d

from sosrl.barriers import PolynomialBarrier, load_preset
from sosrl.barriers.oracle import (
    exact_safe_actions,
    exact_safe_set,
    nearest_point,
    nearest_safe_point,
    total_length,
)
from sosrl.filters import cbf_sos, make_filter
from sosrl.models.factories import reference_model
from sosrl.polynomial import Polynomial
from sosrl.systems.pendulum import PendulumSystem

#: a certified action may lie outside the exact set by at most this much (root refinement, solver accuracy)
ACTION_TOL = 1e-6
#: the root-finding set and the scanning oracle agree on every interval end to this (action units)
ENDS_TOL = 1e-8
#: the exact proposal's correction exceeds the exact minimal correction by at most this (action units):
#: the action_margin (1e-6) it keeps from the boundary, plus the proposal margin's share
EXCESS_TOL = 2e-6


@pytest.fixture(scope="module")
def learned():
    return learned_pendulum()[:2]


def _barriers():
    """Default ellipse, walls + quadratic (the ddpg-sosp warm start), walls + quartic, and an intersection."""
    wall = Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0}, ("theta", "thetadot"))
    quartic = Polynomial.from_terms(
        {(0, 0): 1.0, (4, 0): -1.0, (2, 0): -0.5, (0, 2): -0.05, (1, 1): -0.1}, ("theta", "thetadot")
    )
    return {
        "default": load_preset("default", PendulumSystem()),
        "walls-quadratic": load_preset("pendulum-warm-switched", PendulumSystem()),
        "walls-quartic": load_preset("pendulum-true-deg4", PendulumSystem()),
        "quartic-and-wall": PolynomialBarrier((quartic, wall), 0.2, "quartic-and-wall", gammas=(0.2, 1.0)),
    }


def _bivariate(f, model, s, a_nom):
    """q_i(x, u) coefficients on the torque box (x = a / 15) and the step model used."""
    step = model.step_model(s, a_nom)
    return f.path.poly.bivariate(step, 0.0, 15.0, f.path.poly.ix, f.core.h_now(s)), step


@pytest.mark.parametrize("name", sorted(_barriers()))
def test_root_finding_set_matches_the_scanning_oracle(learned, name):
    system, model = learned
    barrier = _barriers()[name]
    f = make_filter("sos", system, model, barrier=barrier)
    rng = np.random.default_rng(21)
    n_nonempty = n_split = 0
    for _ in range(60):
        s = rng.uniform([-1.05, -5.0], [1.05, 5.0])
        a_nom = np.array([rng.uniform(-20, 20)])
        P, step = _bivariate(f, model, s, a_nom)
        fast = exact_safe_set(P)
        # the barrier the filter enforces: the given one with the walls it lacks (filter.walls)
        ref = [iv for iv in exact_safe_actions(f.barrier, s, step, -15, 15) if iv[1] > iv[0]]
        assert fast is not None
        assert len(fast) == len(ref), (s, fast, ref)
        for (lo, hi), (rlo, rhi) in zip(fast, ref):
            assert 15 * lo == pytest.approx(rlo, abs=ENDS_TOL) and 15 * hi == pytest.approx(rhi, abs=ENDS_TOL)
        n_nonempty += bool(ref)
        n_split += any(lo > -15 or hi < 15 for lo, hi in ref)
        # the nearest point without building the set agrees with the set's nearest point
        x = float(np.clip(a_nom[0] / 15, -1, 1))
        p, why = nearest_safe_point(P, x)
        q = nearest_point(fast, x)
        assert (p is None) == (q is None) and (why == "empty") == (q is None)
        if p is not None:
            assert p == pytest.approx(q, abs=1e-12)
    assert n_nonempty > 20 and n_split > 10  # the states exercise real boundaries


def test_root_finding_known_answers():
    # q(x, u) = 1 - (x + 0.1 u)^2 on u in [-1, 1]: safe iff |x| <= 0.9; with shift 0.19: |x| <= 0.8
    P = np.zeros((1, 3, 3))
    P[0, 0, 0], P[0, 2, 0], P[0, 1, 1], P[0, 0, 2] = 1.0, -1.0, -0.2, -0.01
    ((lo, hi),) = exact_safe_set(P)
    assert (lo, hi) == pytest.approx((-0.9, 0.9), abs=1e-14)
    ((lo, hi),) = exact_safe_set(P, shift=0.19)
    assert (lo, hi) == pytest.approx((-0.8, 0.8), abs=1e-14)
    assert nearest_safe_point(P, 0.95) == (pytest.approx(0.9, abs=1e-14), "")
    assert nearest_safe_point(P, 0.95, inset=0.01)[0] == pytest.approx(0.89, abs=1e-14)
    assert nearest_safe_point(P, 0.3) == (0.3, "")
    # convex in u with an interior minimum: q = x^2 + u^2 - 0.25 - (its minimum over u is x^2 - 0.25)
    P = np.zeros((1, 3, 3))
    P[0, 0, 0], P[0, 2, 0], P[0, 0, 2] = -0.25, 1.0, 1.0
    assert exact_safe_set(P) == [pytest.approx((-1.0, -0.5), abs=1e-14), pytest.approx((0.5, 1.0), abs=1e-14)]
    assert nearest_safe_point(P, 0.1)[0] == pytest.approx(0.5, abs=1e-14)
    assert nearest_safe_point(P, -0.2)[0] == pytest.approx(-0.5, abs=1e-14)
    # nothing safe
    assert exact_safe_set(P - 2.0 * (np.arange(3)[None, :, None] == 0) * (np.arange(3)[None, None, :] == 0)) == []


def _brute_safe(P, n_x=4001, n_u=2001):
    """(x grid, safe mask) of min_u P(x, u) >= 0 by dense sampling (a reference for known-answer tests)."""
    x, u = np.linspace(-1, 1, n_x), np.linspace(-1, 1, n_u)
    V = np.einsum("xj,ijl,ul->ixu", x[:, None] ** np.arange(P.shape[1]), P, u[:, None] ** np.arange(P.shape[2]))
    return x, V.min(axis=(0, 2)) >= 0


def test_quartic_interior_minimum_by_resultant():
    # q(x, u) = (u - x + 0.3)^2 (1 + u^2) - 0.04 + 0.1 x: for x > -0.7 its minimum in u is inside u's box,
    # near u = x - 0.3 (value about 0.1 x - 0.04): that end of the set is a root of the resultant only
    sq = np.zeros((3, 3))
    sq[0, 0], sq[1, 0], sq[0, 1], sq[2, 0], sq[1, 1], sq[0, 2] = 0.09, -0.6, 0.6, 1.0, -2.0, 1.0
    Q = convolve2d(sq, np.array([[1.0, 0.0, 1.0]]))
    Q[0, 0] -= 0.04
    Q[1, 0] += 0.1
    S = exact_safe_set(Q[None])
    x, safe = _brute_safe(Q[None])
    dx = x[1] - x[0]
    assert len(S) == 2 and S[0][0] == -1.0 and S[1][1] == 1.0
    for lo, hi in S:
        inside = (x > lo + 2 * dx) & (x < hi - 2 * dx)
        assert np.all(safe[inside])
    between = (x > S[0][1] + 2 * dx) & (x < S[1][0] - 2 * dx)
    assert between.any() and not np.any(safe[between])
    assert S[1][0] == pytest.approx(0.4, abs=0.02)  # where 0.1 x - 0.04 crosses zero, up to the u^2 factor


def test_repeated_factor_is_reported_not_guessed():
    # q(x, u) = -(u - x/3)^2 (u + 2): a double root in u for every x, so Res_u(q, dq/du) vanishes identically
    sq = np.zeros((3, 3))
    sq[0, 2], sq[1, 1], sq[2, 0] = 1.0, -2.0 / 3.0, 1.0 / 9.0
    Q = -convolve2d(sq, np.array([[2.0, 1.0]]))
    assert exact_safe_set(Q[None]) is None
    assert nearest_safe_point(Q[None], 0.5) == (None, "degenerate")


@pytest.mark.parametrize(
    "name,n",
    [
        ("default", 400),
        ("walls-quadratic", 400),
        ("walls-quartic", 200),
        ("quartic-and-wall", 150),
        pytest.param("walls-quadratic", 3000, marks=pytest.mark.slow),
        pytest.param("walls-quartic", 2000, marks=pytest.mark.slow),
    ],
)
def test_no_certified_action_outside_the_exact_safe_set(learned, name, n):
    system, model = learned
    barrier = _barriers()[name]
    f = make_filter("sos", system, model, barrier=barrier)
    assert f.nearest == "exact"
    rng = np.random.default_rng(31 + n)
    n_exact = 0
    for _ in range(n):
        s = rng.uniform([-1.05, -5.0], [1.05, 5.0])
        a_nom = np.array([rng.uniform(-25, 25)])
        r = f.certify(s, a_nom)
        exact = exact_safe_actions(f.barrier, s, model.step_model(s, a_nom), -15, 15)  # with its walls
        assert r.recovering == (f.barrier.value(s) < 0) and not (r.certified and r.recovering)
        if r.certified or r.status == "recovering":  # the condition proved, inside C or outside
            a = float(r.action[0])
            assert any(lo - ACTION_TOL <= a <= hi + ACTION_TOL for lo, hi in exact), (s, a_nom, r.status, a, exact)
            assert r.margin >= 0.0
            n_exact += r.extra.get("path") == "exact"
        else:
            assert r.status == "infeasible" and total_length(exact) < 1e-3, (s, exact)
    assert n_exact > n // 10


@pytest.mark.parametrize("name", ["default", "walls-quadratic", "walls-quartic"])
def test_exact_proposal_covers_the_safe_set_at_least_as_well_as_the_search(learned, name):
    system, model = learned
    barrier = _barriers()[name]
    exact = make_filter("sos", system, model, barrier=barrier)
    search = make_filter("sos", system, model, barrier=barrier, nearest="search")
    rng = np.random.default_rng(41)
    excess = {"exact": [], "search": []}
    for _ in range(120):
        s = rng.uniform([-1.0, -5.0], [1.0, 5.0])
        a_nom = np.array([rng.uniform(-20, 20)])
        safe = exact_safe_actions(exact.barrier, s, model.step_model(s, a_nom), -15, 15)  # with its walls
        a_prop = float(np.clip(a_nom[0], -15, 15))
        best = nearest_point(safe, a_prop)
        if best is None or best == a_prop:
            continue
        for key, f in (("exact", exact), ("search", search)):
            r = f.certify(s, a_nom)
            assert (r.certified or r.status == "recovering") and r.intervened
            # the correction beyond the smallest exact one (>= 0 up to ACTION_TOL: nothing beats the set)
            excess[key].append(abs(float(r.action[0]) - a_prop) - abs(best - a_prop))
    ex, se = np.array(excess["exact"]), np.array(excess["search"])
    assert len(ex) > 30
    assert np.all(ex >= -ACTION_TOL) and np.all(ex <= EXCESS_TOL)
    assert ex.mean() <= se.mean() + 1e-9  # coverage unchanged or better


def test_fallback_to_the_search_when_the_proposal_is_not_certified(learned, monkeypatch):
    system, model = learned
    f = make_filter("sos", system, model, barrier="pendulum-warm-switched")
    s, a_nom = np.array([0.2, 0.3]), np.array([15.0])
    clean = f.certify(s, a_nom)
    assert clean.status == "nearest" and clean.extra["path"] == "exact"
    # a wrong proposal (the unsafe proposal itself, nudged): its step-1 certificate must fail
    monkeypatch.setattr(cbf_sos, "nearest_safe_point", lambda P, x, **kw: (x - 1e-3, ""))
    r = f.certify(s, a_nom)
    assert r.extra["exact_rejected"] == "certificate" and r.extra["eps_proposal"] < 0
    assert r.extra["path"] == "search" and r.status == "nearest" and r.certified
    exact = exact_safe_actions(f.barrier, s, model.step_model(s, a_nom), -15, 15)
    assert any(lo - ACTION_TOL <= r.action[0] <= hi + ACTION_TOL for lo, hi in exact)
    assert r.action[0] == pytest.approx(clean.action[0], abs=1e-4)  # the search finds the same boundary
    # the root finding cannot decide (degenerate) or finds nothing: the search decides
    for why in ("degenerate", "empty"):
        monkeypatch.setattr(cbf_sos, "nearest_safe_point", lambda P, x, why=why, **kw: (None, why))
        r = f.certify(s, a_nom)
        assert r.extra["exact_rejected"] == why and r.extra["path"] == "search" and r.status == "nearest"


def test_unsafe_proposal_skips_the_doomed_certificate(learned, monkeypatch):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default")
    calls = []
    solve = f.path.solve_step1  # every step-1 program, in closed form or by the solver
    monkeypatch.setattr(f.path, "solve_step1", lambda *a, **k: calls.append(1) or solve(*a, **k))
    r = f.certify(np.array([0.2, 0.3]), np.array([15.0]))
    assert r.status == "nearest" and r.extra["exact_margin"] < 0 and len(calls) == 1  # the proposal's only
    calls.clear()
    r = f.certify(np.array([0.2, 0.3]), np.array([0.0]))
    assert r.status == "certified" and r.extra["exact_margin"] >= 0 and len(calls) == 1


def test_solver_fault_on_the_proposal_applies_the_declared_fallback(learned):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default", fault_rate=1.0, fault_kinds=("status",), seed=3)
    s, a_nom = np.array([0.2, 0.3]), np.array([15.0])
    r = f.certify(s, a_nom)  # a_nom is unsafe: the first solve is the proposal's
    assert r.status.startswith("fault:") and r.solver_failure and r.fallback and not r.certified
    a_c, m_c = make_filter("sos", system, model, barrier="default").max_margin_action(s, a_nom)
    assert r.action[0] == pytest.approx(a_c) and r.margin == pytest.approx(m_c)
    assert f.injector.n_injected == 1


@pytest.mark.parametrize("value,method", [(True, "exact"), ("exact", "exact"), ("search", "search"), (False, False)])
def test_nearest_option_values(learned, value, method):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default", nearest=value)
    assert f.nearest == method and (f.core.nearest_program is None) == (method is False)
    r = f.certify(np.array([0.2, 0.3]), np.array([15.0]))
    assert r.certified and r.status == ("seed" if method is False else "nearest")


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"nearest": "fast"}, "filter.nearest must be one of 'exact', 'search'"),
        ({"nearest": 1}, "filter.nearest"),
        ({"proposal_margin": -1e-9}, "filter.proposal_margin must be a number >= 0"),
        ({"proposal_margin": float("nan")}, "filter.proposal_margin"),
        ({"proposal_margin": True}, "filter.proposal_margin"),
        ({"proposal_margin": "small"}, "filter.proposal_margin"),
    ],
)
def test_options_are_validated(learned, kwargs, match):
    system, model = learned
    with pytest.raises(ValueError, match=match):
        make_filter("sos", system, model, **kwargs)


def test_config_accepts_and_rejects_the_options():
    from sosrl.experiments.config import make_config

    cfg = make_config("ddpg-sosp", overrides={"filter.nearest": "search", "filter.proposal_margin": 0.0})
    assert cfg.filter["nearest"] == "search"
    with pytest.raises(ValueError, match=r"filter\.nearest_method"):
        make_config("ddpg-sosp", overrides={"filter.nearest_method": "exact"})


def test_degree_1_general_path_proposes_the_exact_interval_and_certifies_in_closed_form(rng):
    """Several directions, one action, planes (the cart-pole's admissible planes): the exact proposal's action is the
    search's up to its margin, each applied action carries a checked certificate whose worst margin holds under
    dense sampling of W, and the closed-form step 1 attains the solver's optimum."""
    from sosrl.filters.sampled import sampled_worst_margin
    from sosrl.polynomial import halfplanes
    from sosrl.systems import CartPoleSystem

    system = CartPoleSystem()
    model, _ = reference_model(system, n_episodes=2, seed=0)
    H, b = system.admissible_halfplanes()
    keep = np.r_[np.arange(8), rng.choice(np.arange(8, len(H)), 16, replace=False)]  # a subset: faster to build
    planes = PolynomialBarrier(tuple(halfplanes(H[keep], b[keep], system.state_names)), 1.0, "planes")
    exact = make_filter("sos", system, model, barrier=planes)
    search = make_filter("sos", system, model, barrier=planes, nearest="search")
    solver = make_filter("sos", system, model, barrier=planes, closed_form=False)
    lim = system.params.limits
    X = rng.uniform(-lim, lim, (6000, 4))
    X = X[exact.barrier.contains(X)][:30]
    paths = []
    for s in X:
        a = rng.uniform(-10.0, 10.0, 1)
        r, q = exact.certify(s, a), search.certify(s, a)
        assert r.certified == q.certified
        if r.certified:
            assert abs(float(r.action[0]) - float(q.action[0])) <= 1e-4
            step = model.step_model(s, r.action)
            assert sampled_worst_margin(exact.barrier, s, step, r.action[None])[0] >= -1e-9
        paths.append(r.extra.get("path", r.status))
        ok_c, eps_c, sol_c = exact.path.certify_point(model.step_model(s, a), np.clip(a, -10, 10), exact.core.h_now(s))
        ok_s, eps_s, sol_s = solver.path.certify_point(
            model.step_model(s, a), np.clip(a, -10, 10), solver.core.h_now(s)
        )
        assert sol_c.outcome.status == "closed_form" and sol_s.outcome.status != "closed_form"
        assert ok_c == ok_s and abs(eps_c - eps_s) <= 1e-6
    assert paths.count("exact") >= 3  # proposals outside the set were corrected by the exact path
