"""SOS barrier synthesis: certified, inside the constraint set, passes the dense check, grows, warm-starts."""

import itertools

import numpy as np
import pytest

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.check import dense_check
from sosrl.barriers.synthesis import synthesize
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems.pendulum import PendulumParams, PendulumSystem

KERNEL_AREA = 38.4  # true plant, 401 x 801 grid (tests/barriers/test_viability.py)
MIN_RATIO_FAST = 0.25  # deg 2, linear controller, 4 rounds (measured 0.41)
#: rounds, not a time budget, bound the default tier's syntheses: a budget's result depends on the machine's speed
FAST_ROUNDS = 4
WARM_ROUNDS = 3
MIN_RATIO_SLOW = 0.40  # deg 4, linear controller, 180 s budget (measured 0.49)
TRUE = PendulumParams(nominal_mass=1, nominal_length=1)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.getbasetemp() / "sosrl-cache"


@pytest.fixture(scope="module")
def fast(cache):
    return synthesize(
        nominal_model(PendulumSystem(TRUE)),
        degree=2,
        controller_degree=1,
        budget_s=1e4,
        max_rounds=FAST_ROUNDS,
        cache=cache,
    )


def test_fast_case_is_certified_and_large_enough(fast):
    assert fast.certified and fast.barrier is not None
    assert fast.area / KERNEL_AREA >= MIN_RATIO_FAST
    cf = fast.barrier.certified_for
    assert cf["torque_bound"] == 15.0 and cf["gamma"] == 0.1 and cf["certificate_margin"] > 0
    assert cf["w_lo"] <= -2.7e-4 and cf["w_hi"] >= 2.7e-4  # contains the Chebyshev remainder
    # every recorded accepted round has a positive margin, and the area never decreases
    areas = [r.area for r in fast.history if r.certified]
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(areas))


def test_certified_set_inside_constraints_and_dense_check(fast):
    b = fast.barrier
    th = np.linspace(-1.5, 1.5, 301)
    wd = np.linspace(-20, 20, 401)
    X = np.stack(np.meshgrid(th, wd, indexing="ij"), -1).reshape(-1, 2)
    inside = b.contains(X)
    assert inside.any() and np.all(np.abs(X[inside, 0]) <= 1.0)
    chk = dense_check(b, nominal_model(PendulumSystem(TRUE)), (17, 33))
    assert chk.n_states > 50
    assert chk.fraction_feasible == 1.0
    assert chk.fraction_backup == 1.0  # the stored backup controller itself is safe at every state


def test_barrier_json_roundtrip(fast, tmp_path):
    fast.barrier.save(tmp_path / "b.json")
    b = PolynomialBarrier.load(tmp_path / "b.json")
    X = np.random.default_rng(0).uniform([-1, -10], [1, 10], (200, 2))
    assert np.allclose(b.values(X), fast.barrier.values(X))
    assert b.certified_for == fast.barrier.certified_for


def test_cache_returns_the_same_barrier(fast, cache):
    again = synthesize(
        nominal_model(PendulumSystem(TRUE)),
        degree=2,
        controller_degree=1,
        budget_s=1e4,
        max_rounds=FAST_ROUNDS,
        cache=cache,
    )
    assert again.reason == "cached"
    assert again.barrier.to_json()["polynomials"] == fast.barrier.to_json()["polynomials"]


def test_warm_start_after_model_change(fast):
    """A smaller bound (the GP has learned): the warm start is certified as it is, and the rounds only grow it."""
    model = nominal_model(PendulumSystem(TRUE), 0.02)
    res = synthesize(
        model, degree=2, controller_degree=1, budget_s=1e4, max_rounds=WARM_ROUNDS, warm_start=fast.barrier, cache=False
    )
    assert res.certified and res.rounds == WARM_ROUNDS
    assert res.history[0].step.startswith("warm start") and res.history[0].certified
    assert res.area >= fast.area - 1e-9
    assert dense_check(res.barrier, model, (11, 21)).fraction_feasible == 1.0


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"barrier degree must be even in \[2, 8\], got 3"):
        synthesize(nominal_model(PendulumSystem(TRUE)), degree=3)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\], got 0.0"):
        synthesize(nominal_model(PendulumSystem(TRUE)), gamma=0.0)


@pytest.mark.slow
def test_degree_four_true_plant_ratio(cache):
    res = synthesize(nominal_model(PendulumSystem(TRUE)), degree=4, controller_degree=1, budget_s=180.0, cache=cache)
    assert res.certified and res.area / KERNEL_AREA >= MIN_RATIO_SLOW
    assert dense_check(res.barrier, nominal_model(PendulumSystem(TRUE)), (31, 61)).fraction_feasible == 1.0
