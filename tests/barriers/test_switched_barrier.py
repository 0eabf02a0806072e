"""Per-polynomial decay rates and the switched backup law: barriers, exact oracle, SOS filter, synthesis.

The oracle's safe actions are compared with brute force over (a, w) on the model's one-step map; the
filter's certified actions with the oracle; the shipped true-plant barrier with the viability kernel and
the dense check (both independent of the synthesis that produced it).
"""

import numpy as np
import pytest

from sosrl.barriers import load_preset
from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.check import backup_action, dense_check, model_step
from sosrl.barriers.oracle import exact_safe_actions
from sosrl.barriers.synthesis import recertify, synthesize
from sosrl.barriers.viability import true_kernel
from sosrl.filters import make_filter
from sosrl.models.polynomial_model import nominal_model
from sosrl.polynomial import Polynomial
from sosrl.systems.pendulum import PendulumParams, PendulumSystem

TRUE = PendulumParams(nominal_mass=1, nominal_length=1)
NAMES = ("theta", "thetadot")
WALLS = Polynomial.from_terms({(0, 0): 1.0, (2, 0): -1.0}, NAMES)
#: a brute-force action grid of this spacing resolves the oracle's intervals to within one step
BRUTE_N_ACTIONS = 3001
BRUTE_N_W = 9
#: the shipped quartic barrier covers at least this fraction of the true plant's viability kernel
MIN_RATIO_DEG4 = 0.9
#: the fast switched synthesis (degree 2, 8 rounds) reaches at least this area (measured 22.3)
MIN_AREA_FAST = 18.0


class TrueStepModel:
    """The filter's model interface on the true-plant polynomial model (no learning)."""

    def __init__(self, pm):
        self.pm = pm

    def step_model(self, state, a_nom=None):
        return model_step(self.pm, state)


def brute_safe(barrier, state, step, n_a=BRUTE_N_ACTIONS, n_w=BRUTE_N_W):
    a = np.linspace(-15.0, 15.0, n_a)
    ws = np.linspace(step.w_lo, step.w_hi, n_w)
    ok = np.ones(n_a, bool)
    h_now = barrier.values(np.asarray(state, float))
    for w in ws:
        S = step.c[None, :] + np.outer(a, step.B[:, 0]) + step.e[None, :] * w
        ok &= np.all(barrier.values(S) >= (1.0 - barrier.rates)[None, :] * h_now[None, :] - 1e-12, axis=1)
    return a, ok


def test_rates_are_validated_and_saved(tmp_path):
    h = Polynomial.from_terms({(0, 0): 1.0, (0, 2): -0.01}, NAMES)
    with pytest.raises(ValueError, match="decay rates"):
        PolynomialBarrier((WALLS, h), 0.1, gammas=(1.0,))
    with pytest.raises(ValueError, match="decay rates"):
        PolynomialBarrier((WALLS, h), 0.1, gammas=(1.5, 0.1))
    b = PolynomialBarrier((WALLS, h), 0.1, "two", gammas=(1.0, 0.1))
    np.testing.assert_array_equal(b.rates, [1.0, 0.1])
    b.save(tmp_path / "b.json")
    back = PolynomialBarrier.load(tmp_path / "b.json")
    assert back.gammas == (1.0, 0.1)
    np.testing.assert_array_equal(PolynomialBarrier((WALLS, h), 0.2).rates, [0.2, 0.2])
    assert b.with_gamma(0.3).gammas is None and b.with_gamma(0.3).gamma == 0.3


@pytest.fixture(scope="module")
def true_deg4():
    return load_preset("pendulum-true-deg4", PendulumSystem()), nominal_model(PendulumSystem(TRUE))


def test_oracle_uses_per_polynomial_rates(true_deg4):
    """Near a wall, moving towards it: rate 1 for the walls admits actions that rate 0.1 forbids."""
    barrier, pm = true_deg4
    uniform = barrier.with_gamma(barrier.gamma)
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(0.85, 0.99, 40), rng.uniform(0.5, 2.5, 40)])
    states = states[barrier.value(states) >= 0]
    assert len(states) >= 20
    widened = 0
    for s in states:
        step = model_step(pm, s)
        for b in (barrier, uniform):
            a, ok = brute_safe(b, s, step)
            safe = exact_safe_actions(b, s, step, -15.0, 15.0)
            inside = np.zeros_like(ok)
            for lo, hi in safe:
                inside |= (a >= lo - 1e-9) & (a <= hi + 1e-9)
            # the intervals are exact: they agree with brute force except within one grid step of an end
            step_a = a[1] - a[0]
            near_end = np.zeros_like(ok)
            for lo, hi in safe:
                near_end |= (np.abs(a - lo) <= step_a) | (np.abs(a - hi) <= step_a)
            assert np.all((inside == ok) | near_end)
        widened += (
            sum(h - l for l, h in exact_safe_actions(barrier, s, step, -15, 15))
            > sum(h - l for l, h in exact_safe_actions(uniform, s, step, -15, 15)) + 1e-6
        )
    assert widened >= len(states) // 2


def test_sos_filter_certifies_only_exactly_safe_actions_with_rates(true_deg4):
    barrier, pm = true_deg4
    f = make_filter("sos", PendulumSystem(TRUE), TrueStepModel(pm), barrier=barrier)
    np.testing.assert_array_equal(f.barrier.rates, [1.0, 0.1])
    rng = np.random.default_rng(1)
    th = rng.uniform(-1, 1, 400)
    states = np.column_stack([th, rng.uniform(-14, 14, 400)])
    states = states[barrier.value(states) >= 0][:150]
    certified = 0
    for s in states:
        r = f.certify(s, [rng.uniform(-20, 20)])
        safe = exact_safe_actions(barrier, s, model_step(pm, s), -15, 15)
        assert safe, f"no safe action at {s} of C"
        if r.certified:
            certified += 1
            assert any(lo - 1e-6 <= r.action[0] <= hi + 1e-6 for lo, hi in safe), s
    assert certified == len(states)


def test_backup_action_picks_the_first_region_that_holds():
    one = Polynomial.from_terms({(0, 0): 3.0}, NAMES)
    th = Polynomial.from_terms({(1, 0): 1.0}, NAMES)
    neg = Polynomial.from_terms({(1, 0): -1.0}, NAMES)
    ctrl = {
        "pieces": [
            {"region": th.to_json(), "numerator": Polynomial.from_terms({(0, 0): -6.0}, NAMES).to_json()},
            {"region": neg.to_json(), "numerator": Polynomial.from_terms({(0, 0): 6.0}, NAMES).to_json()},
        ],
        "denominator": one.to_json(),
    }
    b = PolynomialBarrier((WALLS,), 0.1, metadata={"backup_controller": ctrl})
    np.testing.assert_allclose(backup_action(b, np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 1.0]])), [-2.0, 2.0, -2.0])


def test_shipped_true_plant_barrier_covers_the_kernel_and_passes_the_dense_check(true_deg4):
    barrier, pm = true_deg4
    kernel = true_kernel(PendulumSystem())
    th = np.linspace(-1, 1, 401)
    wd = np.linspace(-16, 16, 801)
    S = np.stack(np.meshgrid(th, wd, indexing="ij"), -1).reshape(-1, 2)
    area = float(np.sum(barrier.value(S) >= 0)) * (th[1] - th[0]) * (wd[1] - wd[0])
    assert area / kernel.area >= MIN_RATIO_DEG4
    chk = dense_check(barrier, pm, (21, 41))
    assert chk.passed and chk.fraction_backup == 1.0


#: the training's synthesis structure (the ddpg-sosp preset): quadratic h, linear laws, switched, walls at rate 1
SWITCHED = {"degree": 2, "controller_degree": 1, "regions": 3, "wall_gamma": 1.0}


@pytest.fixture(scope="module")
def switched():
    return synthesize(nominal_model(PendulumSystem(TRUE)), budget_s=120.0, max_rounds=8, cache=False, **SWITCHED)


def test_switched_synthesis_is_certified_checked_and_warm_starts(switched):
    pm = nominal_model(PendulumSystem(TRUE))
    res = switched
    assert res.certified and res.area >= MIN_AREA_FAST
    b = res.barrier
    np.testing.assert_array_equal(b.rates, [1.0, 0.1])
    assert len(b.metadata["backup_pieces"]) == 3
    chk = dense_check(b, pm, (21, 41))
    assert chk.passed and chk.fraction_backup == 1.0
    warm = synthesize(
        pm,
        degree=2,
        controller_degree=1,
        budget_s=60.0,
        max_rounds=1,
        regions=3,
        wall_gamma=1.0,
        warm_start=b,
        cache=False,
    )
    assert warm.certified and warm.history[0].step == "warm start (shift 0.0)"
    assert warm.area >= res.area - 1e-9


def test_recertify_keeps_the_set_for_a_slightly_wider_bound_and_refuses_a_wide_one(switched):
    """The cheap path of a re-synthesis: the same C certified for a new model, checked by the dense check of
    that model; a bound it cannot hold is refused without shrinking anything."""
    b = switched.barrier
    X = np.random.default_rng(3).uniform([-1, -8], [1, 8], (4000, 2))
    wider = nominal_model(PendulumSystem(TRUE), 0.01)  # the bound the fast synthesis was certified for, plus 0.01
    res = recertify(wider, b, cache=False, **SWITCHED)
    assert res.certified and res.rounds == 0
    np.testing.assert_array_equal(res.barrier.contains(X), b.contains(X))  # the same set
    assert res.area == pytest.approx(switched.area, rel=1e-12)
    assert res.barrier.certified_for["w_hi"] > b.certified_for["w_hi"] + 0.005  # certified for the new model
    chk = dense_check(res.barrier, wider, (21, 41))
    assert chk.passed and chk.fraction_backup == 1.0
    wide = nominal_model(PendulumSystem(TRUE), 5.0)  # a third of the torque's authority: C cannot be held
    bad = recertify(wide, b, cache=False, **SWITCHED)
    assert not bad.certified and bad.barrier is None
    assert bad.reason.startswith("the barrier is not certified for this model")
    np.testing.assert_array_equal(b.contains(X), switched.barrier.contains(X))  # the input barrier is untouched
