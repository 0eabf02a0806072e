"""The cart-pole's set certified for the learned model (sosrl.barriers.planes_manager), checked by an independent
oracle: dense sampling of the set under its backup law, every corner of the model's interval."""

import numpy as np
import pytest

from sosrl.barriers.planes_manager import PlanesManager
from sosrl.models.factories import default_model, reference_model
from sosrl.systems import make_system

#: a coarse bound grid keeps the tests quick (the runs use the system's)
GRID = (7, 7, 7, 7)
#: states sampled in the certified set for the oracle
N_CHECK = 2000
#: a successor may pass a plane by this much (rounding of the two computations)
PLANE_TOL = 1e-9


@pytest.fixture(scope="module")
def learned():
    system = make_system("cartpole")
    model, _ = reference_model(system, n_episodes=8, seed=0)
    return system, model


def uniform_in(H, b, lo, hi, n, rng):
    out, count = [], 0
    while count < n:
        X = rng.uniform(lo, hi, (20 * n, len(lo)))
        X = X[np.all(b[None, :] >= X @ H.T, axis=1)]
        out.append(X)
        count += len(X)
    return np.vstack(out)[:n]


def test_the_certified_set_is_invariant_for_the_learned_model_under_its_backup_law(learned):
    system, model = learned
    mgr = PlanesManager(bound_grid=GRID)
    barrier = mgr.update(model)
    assert barrier is not None and mgr.has_certified and mgr.still_certified(model)
    meta = barrier.metadata
    H, b, K = np.array(meta["H"]), np.array(meta["b"]), np.array(meta["K"])
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    rng = np.random.default_rng(0)
    S = uniform_in(H, b, lo, hi, N_CHECK, rng)
    # the exact volume agrees with the sampled fraction of the box
    X = rng.uniform(lo, hi, (200_000, 4))
    assert meta["volume_fraction"] == pytest.approx(np.all(b >= X @ H.T, axis=1).mean(), abs=0.005)
    assert mgr.certified_area == pytest.approx(meta["volume_fraction"] * np.prod(hi - lo))
    a = -(S @ K.T)[:, 0]
    assert np.all(np.abs(a) <= 10.0 + 1e-9)  # the backup law is inside the force box
    worst = -np.inf
    for s, u in zip(S, a):
        st = model.step_model(s)
        mid = st.c + np.asarray(st.B, float)[:, 0] * u
        for corner in np.array(np.meshgrid(*zip(st.lo, st.hi), indexing="ij")).reshape(4, -1).T:
            worst = max(worst, float(np.max(H @ (mid + st.E @ corner) - b)))
    assert worst <= PLANE_TOL, worst


def test_the_prior_model_certifies_no_set_and_says_why():
    system = make_system("cartpole")
    mgr = PlanesManager(bound_grid=GRID, box_scales=(1.0, 0.5))
    assert mgr.update(default_model(system)) is None
    assert not mgr.has_certified and mgr.certified_area == 0.0
    assert "no certified set for the refitted model" in mgr.last_reason
    assert "exhausts a constraint" in mgr.last_reason


def test_a_refit_that_keeps_the_bound_keeps_the_set_and_a_larger_set_replaces_it(learned):
    _, model = learned
    mgr = PlanesManager(bound_grid=GRID)
    first = mgr.update(model)
    assert first is not None
    assert mgr.update(model) is None  # the same model: the same set is the largest, kept
    assert mgr.has_certified and mgr.barrier is first
    assert mgr.history[-1]["kind"] == "kept"


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"lqr_r": (0.3, -1.0)}, "barrier.lqr_r must be positive"),
        ({"box_scales": (0.5, 1.0)}, "barrier.box_scales must be fractions in"),
        ({"fixed_point_iters": 0}, "barrier.fixed_point_iters must be >= 1"),
    ],
)
def test_bad_options_are_refused_by_name(options, match):
    with pytest.raises(ValueError, match=match):
        PlanesManager(**options)
