"""Barrier synthesis for n states and k uncertainty directions: the pendulum's answers unchanged, a 3-state
problem with two directions checked densely and by worst-case simulation, option errors."""

import json
from pathlib import Path

import numpy as np
import pytest

from sosrl.barriers.check import backup_action, dense_check, sample_in_set
from sosrl.barriers.synthesis import synthesize
from sosrl.models.polynomial_model import PolynomialModel, nominal_model
from sosrl.polynomial import Polynomial
from sosrl.systems.pendulum import PendulumParams, PendulumSystem

#: the pendulum's synthesis by the code before the generalisation (commit cd39ca0), same options
MAIN = json.loads((Path(__file__).parents[1] / "data" / "pendulum_synthesis_main.json").read_text())
#: agreement with those numbers, at the accuracy a two-round bilinear alternation of interior-point solves has.
#: The arithmetic is the same, but the solver's iterations carry the rounding of the machine's BLAS kernels, which
#: differ between CPUs, and the second round amplifies the first round's differences: on one machine the SkylakeX and
#: Zen kernels of OpenBLAS (OPENBLAS_CORETYPE) give barrier coefficients up to 1.1e-5 apart, 5.4e-6 of the largest
#: coefficient (5e-5 relative on a coefficient of 1.7e-5). Coefficients are therefore compared in absolute value
#: relative to the polynomial's largest one, with headroom; a changed program or algorithm moves them by far more.
COEF_TOL = 1e-3
#: the certified area (a count of grid cells of C), relative, and the certificate's margin (its target is 1e-3)
AREA_RTOL = 1e-3
MARGIN_ATOL = 1e-7

DT = 0.1
NAMES = ("x", "v", "y")
W = 0.05  # the box bound of both directions
A_MAX = 1.0
#: the 3-state problem's certified set covers at least this fraction of its wall box (measured 0.140 after 3 rounds)
MIN_FRACTION_3D = 0.12
SIM_STEPS = 200
SIM_STATES = 400


@pytest.mark.parametrize("case", sorted(MAIN))
def test_pendulum_answers_unchanged(case):
    ref = MAIN[case]
    pm = nominal_model(PendulumSystem(PendulumParams(nominal_mass=1, nominal_length=1)))
    opts = dict(ref["options"])
    res = synthesize(pm, budget_s=1e4, cache=False, **opts)
    b = res.barrier.to_json()
    assert res.rounds == ref["rounds"]
    assert res.area == pytest.approx(ref["area"], rel=AREA_RTOL)
    for new, old in zip(b["polynomials"], ref["polynomials"], strict=True):
        assert [t[0] for t in new["terms"]] == [t[0] for t in old["terms"]]
        want = np.array([t[1] for t in old["terms"]])
        np.testing.assert_allclose([t[1] for t in new["terms"]], want, rtol=0, atol=COEF_TOL * np.abs(want).max())
    assert b["certified_for"]["certificate_margin"] == pytest.approx(ref["certificate_margin"], abs=MARGIN_ATOL)


def _poly(terms):
    return Polynomial.from_terms(terms, NAMES)


def three_state_model(w: float = W) -> PolynomialModel:
    """x+ = x + dt v+, v+ = v + dt (a + w1), y+ = 0.9 y + dt (0.5 a + w2): two directions, one input."""
    F = (_poly({(1, 0, 0): 1.0, (0, 1, 0): DT}), _poly({(0, 1, 0): 1.0}), _poly({(0, 0, 1): 0.9}))
    G = ((_poly({(0, 0, 0): DT * DT}),), (_poly({(0, 0, 0): DT}),), (_poly({(0, 0, 0): 0.5 * DT}),))
    E = np.array([[DT * DT, 0.0], [DT, 0.0], [0.0, DT]])
    walls = (_poly({(0, 0, 0): 1.0, (2, 0, 0): -1.0}), _poly({(0, 0, 0): 1.0, (0, 0, 2): -1.0}))
    return PolynomialModel(
        F,
        G,
        E,
        np.full(2, -w),
        np.full(2, w),
        np.array([-1.0, -2.0, -1.0]),
        np.array([1.0, 2.0, 1.0]),
        np.array([-A_MAX]),
        np.array([A_MAX]),
        {"source": "3-state test"},
        walls,
    )


@pytest.fixture(scope="module")
def three_state():
    pm = three_state_model()
    return pm, synthesize(
        pm,
        degree=2,
        controller_degree=1,
        budget_s=600.0,
        max_rounds=3,
        regions=1,
        wall_gamma=1.0,
        cache=False,
        volume_samples=8192,
    )


def test_three_state_synthesis_is_certified_and_grows(three_state):
    _, res = three_state
    assert res.certified and res.barrier is not None
    cf = res.barrier.certified_for
    assert cf["uncertainty"] == "vertices" and cf["w_lo"] == [-W, -W] and cf["w_hi"] == [W, W]
    assert np.asarray(cf["e"]).shape == (3, 2) and cf["certificate_margin"] > 0
    box = 2.0 * 4.0 * 2.0  # the wall-bounded box |x| <= 1, |v| <= 2, |y| <= 1
    assert res.area / box >= MIN_FRACTION_3D
    accepted = [r.area for r in res.history if r.certified]
    assert accepted[-1] > accepted[0]  # the rounds enlarged the initial ellipse
    assert "backup_action" in res.barrier.metadata and "backup_increment" not in res.barrier.metadata


def test_three_state_dense_check_and_worst_case_simulation(three_state):
    """Every sampled state of C has a safe action (sampled check), the stored law is one, and the model under
    the law stays in C for 200 steps against random vertex disturbances (the certificate's worst case)."""
    pm, res = three_state
    b = res.barrier
    chk = dense_check(b, pm, (7, 9, 7))
    assert chk.method == "sampled" and chk.n_states > 40
    assert chk.passed and chk.fraction_backup == 1.0
    S = sample_in_set(b, pm.box_lo, pm.box_hi, SIM_STATES, seed=1)
    rng = np.random.default_rng(2)
    for _ in range(SIM_STEPS):
        a = np.clip(backup_action(b, S), -A_MAX, A_MAX)
        w = rng.choice([-W, W], size=(len(S), 2))
        S = pm.next_state(S, a[:, None], w)
        assert np.all(b.value(S) >= -1e-9)
    # the law is needed: without it (a = 0) some states leave C
    S = sample_in_set(b, pm.box_lo, pm.box_hi, SIM_STATES, seed=1)
    left = np.zeros(len(S), bool)
    for _ in range(SIM_STEPS):
        S = pm.next_state(S, np.zeros((len(S), 1)), np.full((len(S), 2), W))
        left |= b.value(S) < 0
    assert left.any()


def test_a_wider_bound_certifies_a_smaller_set(three_state):
    _, res = three_state
    wide = synthesize(
        three_state_model(2 * W),
        degree=2,
        controller_degree=1,
        budget_s=600.0,
        max_rounds=3,
        regions=1,
        wall_gamma=1.0,
        cache=False,
        volume_samples=8192,
    )
    assert wide.certified and wide.area < res.area


def test_synthesis_options_are_validated():
    pm = three_state_model()
    with pytest.raises(ValueError, match="backup_law 'increment' needs one uncertainty direction"):
        synthesize(pm, degree=2, backup_law="increment", cache=False)
    with pytest.raises(ValueError, match="uncertainty 'vertices' needs"):
        synthesize(pm, degree=4, uncertainty="vertices", cache=False)
    with pytest.raises(ValueError, match="coordinate_scale has 2 entries for 3 states"):
        synthesize(pm, degree=2, coordinate_scale=(1.0, 1.0), cache=False)
    with pytest.raises(ValueError, match="uncertainty must be one of"):
        synthesize(pm, degree=2, uncertainty="box", cache=False)


def test_quadratic_envelopes_bound_their_monomials(rng):
    from sosrl.barriers.synthesis.problem import envelope

    bound = np.array([1.0, 0.5, 2.0, 1.5])
    X = rng.uniform(-bound, bound, (20000, 4))
    for e in ([0, 0, 3, 0], [0, 0, 1, 2], [1, 1, 1, 0], [2, 0, 1, 1], [1, 0, 0, 1], [0, 0, 0, 2], [1, 2, 0, 3]):
        env = envelope(np.array(e), bound).terms()
        assert all(sum(k) == 2 and max(k) == 2 for k in env)  # a diagonal quadratic form
        q = sum(c * np.prod(X ** np.array(k), axis=1) for k, c in env.items())
        m = np.abs(np.prod(X ** np.array(e), axis=1))
        assert np.all(q >= m - 1e-12), e
        # tight at a corner of the box for a monomial with a square
    corner = envelope(np.array([0, 0, 1, 2]), bound).terms()
    assert corner == {(0, 0, 0, 2): 2.0}  # |x2 x3^2| <= 2 x3^2 on |x2| <= 2


@pytest.mark.slow
def test_cartpole_true_plant_synthesis_passes_the_dense_and_true_plant_checks():
    """Four states, two directions, the switched law: certified, the sampled model check and the true plant
    under the certified backup law (dense sampling of C, 250-step rollouts) find no violation."""
    from sosrl.barriers.check import true_plant_check
    from sosrl.systems import CartPoleSystem

    sysm = CartPoleSystem()
    pm = nominal_model(sysm.with_true_nominal())
    res = synthesize(
        pm, degree=2, controller_degree=1, budget_s=1800.0, max_rounds=5, regions=3, wall_gamma=1.0, cache=False
    )
    assert res.certified and len(res.barrier.metadata["backup_pieces"]) == 3
    assert res.area > res.history[0].area
    chk = dense_check(res.barrier, pm, (7, 7, 7, 7))
    assert chk.method == "sampled" and chk.passed and chk.fraction_backup == 1.0
    tc = true_plant_check(res.barrier, sysm, 5000, steps=250)
    assert tc.passed, tc
