"""Certificate semantics: certified steps start in C and keep the successor in the constraint set, steps from
outside C are recovering; periodic coordinates wrapped once for the filter, the model, the barrier and the
records. Oracles: this file's own pendulum physics and membership checks (no sosrl evaluation)."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest
from scipy.optimize import linprog

import sosrl
from sosrl.barriers import PolynomialBarrier, load_preset
from sosrl.experiments.runner import step_rows
from sosrl.filters import make_filter
from sosrl.models.factories import default_model, reference_model
from sosrl.polynomial import Polynomial, coordinate_wall, plane_form, proportional
from sosrl.systems import SYSTEMS, ControlAffineSystem, PendulumSystem, make_system, wrap_periodic

G, MASS, LENGTH, DT, MAX_TORQUE, MAX_SPEED = 10.0, 1.0, 1.0, 0.05, 15.0, 60.0
TWO_PI = 2.0 * math.pi
#: a state shifted by whole periods is wrapped with a rounding error of a few ulps of 2 pi k: decisions, intervals
#: and barrier values agree to this (their units)
SHIFT_TOL = 1e-9
#: the certified successor's barrier value may fall below 0 by this (the certificate's a-posteriori error bound)
CERT_TOL = 1e-9
NAMES = ("theta", "thetadot")


# -- the oracle: own physics, own membership -------------------------------------------------------------
def true_step(s, u):
    """Gymnasium Pendulum-v1's semi-implicit Euler step with the true parameters, the torque as the env sees it."""
    u = min(max(float(np.float32(u)), -MAX_TORQUE), MAX_TORQUE)
    w = s[1] + (1.5 * G / LENGTH * math.sin(s[0]) + 3.0 / (MASS * LENGTH**2) * u) * DT
    w = min(max(w, -MAX_SPEED), MAX_SPEED)
    return np.array([s[0] + w * DT, w])


def true_residual(s, u):
    """d on the rate row: the true rate minus the nominal (m = l = 1.4) rate."""
    u = min(max(float(np.float32(u)), -MAX_TORQUE), MAX_TORQUE)
    nominal = s[1] + (1.5 * G / 1.4 * math.sin(s[0]) + 3.0 / (1.4 * 1.4**2) * u) * DT
    return float(true_step(s, u)[1] - nominal)


def wrap(theta):
    return (theta + math.pi) % TWO_PI - math.pi


def default_ellipse_matrix() -> np.ndarray:
    """P of the configured barrier 1 - s^T P s, read from the preset file as data."""
    data = json.loads(resources.files("sosrl.presets").joinpath("default_ellipse.json").read_text())
    P = np.zeros((2, 2))
    for (i, j), c in data["polynomials"][0]["terms"]:
        if (i, j) == (2, 0):
            P[0, 0] = -c
        elif (i, j) == (0, 2):
            P[1, 1] = -c
        elif (i, j) == (1, 1):
            P[0, 1] = P[1, 0] = -0.5 * c
    return P


P_ELLIPSE = default_ellipse_matrix()


def in_C(s) -> bool:
    """The first episode's certified set: the default ellipse and the wall |theta| <= 1 (theta wrapped)."""
    x = np.array([wrap(s[0]), s[1]])
    return bool(1.0 - x @ P_ELLIPSE @ x >= 0 and abs(x[0]) <= 1.0)


def in_constraints(s) -> bool:
    return abs(wrap(s[0])) <= 1.0


def adversaries(s, rng):
    """Full torque each way, towards the wall the state heads to, and a random torque."""
    heading = MAX_TORQUE if wrap(s[0]) + 0.05 * s[1] >= 0 else -MAX_TORQUE
    return (MAX_TORQUE, -MAX_TORQUE, heading, float(rng.uniform(-MAX_TORQUE, MAX_TORQUE)))


@pytest.fixture(scope="module")
def system():
    return PendulumSystem()


@pytest.fixture(scope="module")
def prior_filter(system):
    """The first episode's SOS filter: the prior interval, the configured barrier (and its walls)."""
    return make_filter("sos", system, default_model(system))


@pytest.fixture(scope="module")
def learned(system):
    model, _ = reference_model(system, n_episodes=2, seed=3)
    return model


# -- (a) certified, recovering --------------------------------------------------------------------------
def test_the_configured_barrier_gets_the_wall_and_keeps_its_values_in_C(system, prior_filter):
    b = prior_filter.barrier
    assert len(b.polynomials) == 2 and b.metadata["walls_added"] == 1
    wall = Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0}, NAMES)
    assert proportional(wall, b.polynomials[1]) and b.rates.tolist() == [0.1, 1.0]
    # the ellipse lies below the wall: min_i h_i is the ellipse's own value, on the grid of the box and beyond
    th, thd = np.meshgrid(np.linspace(-1.2, 1.2, 61), np.linspace(-9, 9, 61))
    S = np.stack([th.ravel(), thd.ravel()], 1)
    ellipse = 1.0 - np.einsum("ni,ij,nj->n", S, P_ELLIPSE, S)
    np.testing.assert_allclose(b.value(S), ellipse, atol=1e-12)
    # a synthesized barrier already holds its walls: nothing is added
    warm = load_preset("pendulum-warm-switched", system)
    assert warm.with_walls(system.constraints) is warm
    plain = make_filter("sos", system, default_model(system), walls=False).barrier
    assert [p.terms() for p in plain.polynomials] == [p.terms() for p in load_preset("default", system).polynomials]
    with pytest.raises(ValueError, match=r"filter\.walls must be true or false"):
        make_filter("sos", system, default_model(system), walls="yes")


def test_walls_known_answers():
    x, y = ("x", "y")
    slab = Polynomial.from_terms({(0, 0): 4.0, (2, 0): -1.0}, (x, y))
    plane = Polynomial.from_terms({(0, 0): 1.0, (0, 1): -1.0}, (x, y))
    poly = PolynomialBarrier((plane,), 0.5, "planes")
    walled = poly.with_walls([slab])  # a polytope gets the slab as its two planes: 1 -+ x / 2
    assert [p.terms() for p in walled.polynomials[1:]] == [{(0, 0): 1.0, (1, 0): -0.5}, {(0, 0): 1.0, (1, 0): 0.5}]
    assert walled.degree == 1 and walled.rates.tolist() == [0.5, 1.0, 1.0]
    assert walled.with_walls([slab]) is walled  # both planes held: the slab is held
    quad = PolynomialBarrier((Polynomial.from_terms({(0, 0): 1.0, (0, 2): -1.0}, (x, y)),), 0.1)
    assert quad.with_walls([slab]).polynomials[1] is slab  # any other barrier: the wall polynomial itself
    scaled = PolynomialBarrier((Polynomial.from_terms({(0, 0): 8.0, (2, 0): -2.0}, (x, y)),), 0.1)
    assert scaled.with_walls([slab]) is scaled  # held up to a positive factor
    negated = Polynomial.from_terms({(0, 0): -4.0, (2, 0): 1.0}, (x, y))
    assert not proportional(slab, negated) and proportional(slab, slab)
    with pytest.raises(ValueError, match=r"wall decay rate must be in \(0, 1\]"):
        poly.with_walls([slab], rate=0.0)
    with pytest.raises(ValueError, match="constraint polynomial in 1 variables for a barrier in 2"):
        poly.with_walls([Polynomial.from_terms({(0,): 1.0}, ("z",))])


def test_no_certified_step_leaves_the_constraint_set_and_outside_C_is_recovering(system, prior_filter):
    """States inside |theta| <= 1 but outside C, and beyond the walls; adversarial proposals; the true plant."""
    rng = np.random.default_rng(26)
    n = {"calls": 0, "outside_C": 0, "recovering": 0, "proved_recovering": 0, "certified": 0}
    for _ in range(600):
        s = np.array([rng.uniform(-1.25, 1.25), rng.uniform(-9.0, 9.0)])
        for a in adversaries(s, rng):
            r = prior_filter.certify(s, np.array([a]))
            s1 = true_step(s, r.action[0])
            n["calls"] += 1
            n["outside_C"] += not in_C(s)
            n["recovering"] += r.recovering
            assert r.recovering == (not in_C(s))  # the independent membership check, step by step
            assert not (r.certified and r.recovering)
            proved = r.certified or r.status == "recovering"
            if not proved:
                continue
            iv = prior_filter.model.interval(s)
            assert abs(true_residual(s, r.action[0]) - iv.mean(r.action)) <= iv.halfwidth  # W holds the truth
            # a proved step ends inside the constraint set, from any state (the wall at rate 1)
            assert in_constraints(s1), (s, a, r.status, s1)
            if r.certified:
                n["certified"] += 1
                x = np.array([wrap(s1[0]), s1[1]])
                assert 1.0 - x @ P_ELLIPSE @ x >= -CERT_TOL  # and a certified one ends in C
            else:
                n["proved_recovering"] += 1
    assert n["recovering"] == n["outside_C"] > 500
    assert n["certified"] > 100 and n["proved_recovering"] > 100  # both kinds of proved steps are exercised


def test_without_walls_proved_steps_from_beyond_the_walls_end_unsafe(system):
    """The walls are what keeps a proved step from outside the constraint set from staying outside: without them
    such steps are proved (and were certified before steps outside C became recovering)."""
    f = make_filter("sos", system, default_model(system), walls=False)
    rng = np.random.default_rng(27)
    unsafe_proved = 0
    for _ in range(300):
        s = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 1.25), rng.uniform(-9.0, 9.0)])
        for a in adversaries(s, rng):
            r = f.certify(s, np.array([a]))
            assert r.recovering and not r.certified
            unsafe_proved += r.status == "recovering" and not in_constraints(true_step(s, r.action[0]))
    assert unsafe_proved > 20


def test_qp_steps_outside_its_polytope_are_recovering(system):
    f = make_filter("qp", system, default_model(system))
    rng = np.random.default_rng(28)
    n_out = 0
    for _ in range(300):
        s = np.array([rng.uniform(-1.2, 1.2), rng.uniform(-10.0, 10.0)])
        r = f.certify(s, np.array([rng.uniform(-15, 15)]))
        outside = 1.0 - abs(s[0]) - 0.05 * abs(s[1]) < 0  # Cheng et al.'s diamond, by hand
        n_out += outside
        assert r.recovering == outside and not (r.certified and r.recovering)
        if outside and r.slack == 0.0 and not r.fallback:
            assert r.status == "recovering" and r.extra["decision"] == "optimal"
    assert 50 < n_out < 250


def test_make_safe_env_counts_recovering_steps(system):
    env = sosrl.make_safe_env("pendulum", filter="sos", **{"env.episode_steps": 15})
    assert env.safety_filter.barrier.metadata["walls_added"] == 1  # the first episode's barrier and its wall
    rng = np.random.default_rng(29)
    s0 = np.array([0.9, 3.0])  # inside |theta| <= 1, outside C
    assert not in_C(s0)
    env.reset(options={"state": s0})
    own = []
    for _ in range(15):
        s = np.asarray(env.unwrapped.state, float).copy()
        own.append(not in_C(s))
        _, _, _, truncated, info = env.step(np.array([adversaries(s, rng)[2]], np.float32))
        assert info["recovering"] == own[-1] and not (info["certified"] and info["recovering"])
    assert truncated
    recs = env.records
    env.end_episode()
    row = env.episode_rows[-1]
    assert row["recovering_steps"] == sum(own) >= 1
    assert row["uncertified_steps"] >= row["recovering_steps"]  # recovering steps are never certified
    assert row["start_outside_certified"] == 1
    csv = step_rows(1, recs, system)
    assert [r["recovering"] for r in csv] == [int(v) for v in own]


# -- (b) periodic coordinates ---------------------------------------------------------------------------
def test_wrap_state_known_answers(system):
    assert system.periodic_coordinates == ((0, TWO_PI),)
    s = np.array([0.1, 2.0])
    out = system.wrap_state(s)
    assert out is not s and out.tolist() == [0.1, 2.0]  # inside: bit for bit, a copy
    np.testing.assert_allclose(system.wrap_state([0.1 + 4 * TWO_PI, 2.0]), [0.1, 2.0], atol=1e-13, rtol=0)
    S = np.array([[math.pi, 1.0], [-math.pi, 0.0], [3 * math.pi, -1.0], [-0.5 - TWO_PI, 5.0]])
    np.testing.assert_allclose(system.wrap_state(S), [[-math.pi, 1], [-math.pi, 0], [-math.pi, -1], [-0.5, 5]])
    assert S[0, 0] == math.pi  # the input is not changed
    assert float(wrap_periodic(3.5, 2.0)) == -0.5
    other = make_system("car-following")
    n = other.state_dim
    assert other.periodic_coordinates == () and other.wrap_state([1e9] * n).tolist() == [1e9] * n


@pytest.mark.parametrize(
    "declared,match",
    [(((2, TWO_PI),), "periodic coordinate index 2 is not one of the 2"), (((0, 0.0),), "period of coordinate 0")],
)
def test_wrap_state_refuses_a_bad_declaration(declared, match):
    class Bad(PendulumSystem):
        periodic_coordinates = declared

    with pytest.raises(ValueError, match=match):
        Bad().wrap_state([0.0, 0.0])


def _shifted_states(rng, n):
    S = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-6.0, 6.0, n)])
    k = rng.choice([-3, -2, -1, 1, 2, 5], size=n)
    return S, S + np.column_stack([TWO_PI * k, np.zeros(n)])


@pytest.mark.parametrize("kind", ["sos", "qp"])
def test_a_shifted_state_gets_the_same_decision_interval_and_barrier_value(system, learned, kind):
    f = make_filter(kind, system, learned)
    S, shifted = _shifted_states(np.random.default_rng(30), 60)
    for s, t in zip(S, shifted):
        a = np.array([12.0 * math.sin(7 * s[1])])
        r, q = f.certify(s, a), f.certify(t, a)
        assert (r.certified, r.recovering, r.status) == (q.certified, q.recovering, q.status)
        assert r.action[0] == pytest.approx(q.action[0], abs=1e-6)  # the nearest-action searches' accuracy
        assert r.barrier_value == pytest.approx(q.barrier_value, abs=SHIFT_TOL)
        assert f.barrier_value(t) == pytest.approx(f.barrier_value(s), abs=SHIFT_TOL)
        iv, jv = learned.interval(s), learned.interval(t)
        assert (jv.mean0, jv.halfwidth) == (pytest.approx(iv.mean0, abs=SHIFT_TOL), pytest.approx(iv.halfwidth))
        np.testing.assert_allclose(jv.mean1, iv.mean1, atol=SHIFT_TOL)
        np.testing.assert_allclose(learned.step_model(t).c, learned.step_model(s).c, atol=SHIFT_TOL)
    # without the wrap the GP's polynomial features would see another state: the test can fail
    raw = learned.gp.affine_predict(shifted[:5])
    assert np.max(np.abs(raw.m0 - learned.gp.affine_predict(S[:5]).m0)) > 1e-3


def test_transitions_across_the_seam_give_the_same_residual(system, learned):
    rng = np.random.default_rng(31)
    for _ in range(40):
        s = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-5.0, 5.0)])
        a = np.array([float(np.float32(rng.uniform(-15, 15)))])  # a torque the oracle's plant applies as given
        s1 = true_step(s, a[0])
        d = true_residual(s, a[0])
        for k in (-2, 1, 3):
            shift = np.array([TWO_PI * k, 0.0])
            for t, t1 in ((s + shift, s1 + shift), (s, s1 + shift), (s + shift, s1)):
                c = learned.check_transition(t, a, t1)
                assert c.d_observed == pytest.approx(d, abs=1e-9)
                assert c.residual == pytest.approx(learned.check_transition(s, a, s1).residual, abs=SHIFT_TOL)
                # the contract's least-squares form reduces the angle row's residual to its nearest representative
                assert ControlAffineSystem.disturbance_target(system, t, a, t1) == pytest.approx(d, abs=1e-9)


def test_shifted_starts_through_make_safe_env_are_the_unshifted_rollouts(system):
    env = sosrl.make_safe_env("pendulum", filter="sos", **{"env.episode_steps": 20})
    rng = np.random.default_rng(32)
    starts = []
    while len(starts) < 8:
        s = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1.0, 1.0)])
        if in_C(s):
            starts.append(s)

    def rollout(s0):
        env.reset(options={"state": s0})
        for _ in range(20):
            s = np.asarray(env.unwrapped.state, float)
            env.step(np.array([adversaries(s, rng)[2]], np.float32))
        return env.records

    unsafe = 0
    for i, s0 in enumerate(starts):
        k = (1, -1, 2, -3)[i % 4]
        ref = rollout(s0)
        got = rollout(s0 + np.array([TWO_PI * k, 0.0]))
        assert np.abs(np.asarray(env.unwrapped.state)[0]) > 4.0  # the plant keeps its continuous angle
        unsafe += sum(r.unsafe for r in got)
        assert [r.certified for r in got] == [r.certified for r in ref]
        assert [r.status for r in got] == [r.status for r in ref]
        for r, q in zip(got, ref):
            assert -math.pi <= r.state[0] < math.pi and -math.pi <= r.next_state[0] < math.pi  # records wrapped
            np.testing.assert_allclose(r.state, q.state, atol=1e-9)
            np.testing.assert_allclose(r.action, q.action, atol=1e-6)
    assert unsafe == 0


# -- every registered system ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_every_system_sos_barrier_holds_its_walls_and_qp_polytope_lies_in_the_constraint_set(name):
    """What makes "a certified step never leaves the constraint set" hold on each system (for d in W): the SOS
    filter enforces every constraint (itself, or a slab's two planes, at rate 1); the QP's certified steps stay
    in its polytope, which lies inside the constraint set (linear programs over the polytope)."""
    system = make_system(name)
    b = load_preset("default", system).with_walls(system.constraints)
    for p in system.constraints:
        wall = coordinate_wall(p)
        held = [i for i, q in enumerate(b.polynomials) if proportional(p, q)]
        if wall is not None and not held:
            k, bound = wall
            unit = tuple(int(j == k) for j in range(system.state_dim))
            zero = tuple([0] * system.state_dim)
            planes = [Polynomial.from_terms({zero: 1.0, unit: sg / bound}, p.variables) for sg in (-1.0, 1.0)]
            held = [i for i, q in enumerate(b.polynomials) if any(proportional(r, q) for r in planes)]
            assert len(held) == 2, (name, p)
        # held at any rate in (0, 1]: h(s+) >= (1 - rate) h(s) >= 0 from h(s) >= 0 (a constraint that is itself the
        # barrier, as a system's default barrier from its constraints, is held at its own slower rate)
        assert held and all(0.0 < b.rates[i] <= 1.0 for i in held), (name, p)
    H, offsets = system.default_qp_halfplanes(), system.default_qp_offsets()
    free = [(None, None)] * system.state_dim
    for p in system.constraints:
        wall = coordinate_wall(p)
        if wall is not None:  # max |x_k| over the polytope is within the slab
            k, bound = wall
            for sg in (-1.0, 1.0):
                c = np.zeros(system.state_dim)
                c[k] = -sg
                res = linprog(c, A_ub=H, b_ub=offsets, bounds=free)
                assert res.status == 0 and -res.fun <= bound + 1e-9, (name, p, sg)
        else:  # an affine constraint: its minimum over the polytope is >= 0
            assert p.degree == 1, (name, p)
            h0, G = plane_form([p])
            res = linprog(G[0], A_ub=H, b_ub=offsets, bounds=free)
            assert res.status == 0 and h0[0] + res.fun >= -1e-9, (name, p)
