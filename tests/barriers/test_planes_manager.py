"""The cart-pole's set certified for the learned model (sosrl.barriers.planes_manager), checked by an independent
oracle: dense sampling of the set under its backup law, every corner of the model's interval."""

import numpy as np
import pytest

from sosrl.barriers import planes_manager
from sosrl.barriers.planes_manager import PlanesManager
from sosrl.barriers.polytope import CertifiedPolytope
from sosrl.control import box_vertices
from sosrl.models.factories import default_model, identified_model, reference_model
from sosrl.systems import make_system

#: a coarse bound grid keeps the tests quick (the runs use the system's)
GRID = (7, 7, 7, 7)
#: the tube polytope's bound grid in its test (coarser still: the tube takes minutes on the runs' grid)
TUBE_GRID = (5, 5, 5, 5)
#: boundary directions of the tube polytope in its test (300 leave one vertex uncertified on this model)
TUBE_DIRECTIONS = 1000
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
        ({"tube_at": (0,)}, "barrier.tube_at must list episodes >= 1"),
        ({"tube_directions": 3}, "barrier.tube_directions must be >= 10"),
    ],
)
def test_bad_options_are_refused_by_name(options, match):
    with pytest.raises(ValueError, match=match):
        PlanesManager(**options)


@pytest.fixture(scope="module")
def identified():
    """A model fitted on transitions over the whole box: data everywhere, as excitation gathers them."""
    system = make_system("cartpole")
    model = identified_model(system, 2000, seed=0)
    return system, model


@pytest.mark.slow
def test_the_tube_polytope_is_invariant_for_the_learned_model_under_its_backup_law(identified):
    system, model = identified
    mgr = PlanesManager(bound_grid=TUBE_GRID, tube_at=(3,), tube_directions=TUBE_DIRECTIONS)
    mgr.due(3)
    reasons: list = []
    tube = mgr._tube(model, reasons)
    assert tube is not None, reasons
    assert tube.metadata["set_kind"] == "tube"
    P = CertifiedPolytope.from_planes(tube, system)
    assert np.array_equal(P.w_lo, np.array(tube.metadata["w_lo"]))  # the box it was certified for
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    S = uniform_in(P.H, P.b, lo, hi, 400, np.random.default_rng(1))
    worst = -np.inf
    for s, u in zip(S, P.backup_action(S)):
        st = model.step_model(s)
        nxt = st.c[None, :] + st.B[:, 0][None, :] * u + box_vertices(st.lo, st.hi) @ st.E.T
        worst = max(worst, float(np.max(nxt @ P.H.T - P.b[None, :])))
    assert worst <= PLANE_TOL, worst


def _grown(barrier, factor: float, w_lo, w_hi) -> CertifiedPolytope:
    """A stand-in tube polytope: the planes of `barrier` moved out by `factor`, certified for [w_lo, w_hi]."""
    meta = barrier.metadata
    H, b = np.array(meta["H"]), np.array(meta["b"]) * factor
    A, B, K = np.array(meta["A"]), np.array(meta["B"]), np.array(meta["K"])
    return CertifiedPolytope(H, b, np.zeros((0, 4)), A, B, np.eye(4), np.asarray(w_lo), np.asarray(w_hi), K, -10, 10)


def test_a_larger_tube_is_taken_and_kept_by_its_own_bound(learned, monkeypatch):
    _, model = learned
    lqr = PlanesManager(bound_grid=GRID).update(model)
    wide = np.array(lqr.metadata["w_bar"]) * 2
    calls = []
    monkeypatch.setattr(
        planes_manager, "certified_polytope", lambda *a, **k: calls.append(1) or _grown(lqr, 1.1, -wide, wide)
    )
    mgr = PlanesManager(bound_grid=GRID, tube_at=(2, 3))
    mgr.due(2)
    tube = mgr.update(model)
    assert tube is not None and tube.metadata["set_kind"] == "tube"
    assert tube.metadata["volume"] == pytest.approx(lqr.metadata["volume"] * 1.1**4, rel=1e-6)
    assert tube.metadata["w_lo"] == (-wide).tolist() and mgr.still_certified(model)
    mgr.due(3)
    assert mgr.update(model) is None and mgr.barrier is tube
    assert len(calls) == 1  # held: kept, no new attempt at episode 3
    # certified for a bound narrower than the model's: not kept
    narrow = np.array(lqr.metadata["w_bar"]) * 0.5
    monkeypatch.setattr(planes_manager, "certified_polytope", lambda *a, **k: _grown(lqr, 1.1, -narrow, narrow))
    other = PlanesManager(bound_grid=GRID, tube_at=(2,))
    other.due(2)
    assert other.update(model).metadata["set_kind"] == "tube"
    assert not other.still_certified(model)


def test_a_held_tube_is_tried_again_with_regrow_and_replaced_only_by_a_larger_one(learned, monkeypatch):
    _, model = learned
    lqr = PlanesManager(bound_grid=GRID).update(model)
    wide = np.array(lqr.metadata["w_bar"]) * 2
    factors = iter([1.1, 1.05, 1.2])
    monkeypatch.setattr(planes_manager, "certified_polytope", lambda *a, **k: _grown(lqr, next(factors), -wide, wide))
    mgr = PlanesManager(bound_grid=GRID, tube_at=(2, 3, 4), tube_regrow=True)
    mgr.due(2)
    first = mgr.update(model)
    assert first.metadata["volume"] == pytest.approx(lqr.metadata["volume"] * 1.1**4, rel=1e-6)
    mgr.due(3)
    assert mgr.update(model) is None and mgr.barrier is first  # the smaller new tube does not replace it
    mgr.due(4)
    third = mgr.update(model)
    assert third.metadata["volume"] == pytest.approx(lqr.metadata["volume"] * 1.2**4, rel=1e-6)
    assert mgr.barrier is third and mgr.has_certified
    with pytest.raises(ValueError, match=r"barrier\.tube_regrow must be true or false"):
        PlanesManager(tube_regrow="yes")


def test_a_lost_tube_falls_back_to_an_earlier_one_that_holds_with_tube_keep(learned, monkeypatch):
    _, model = learned
    lqr = PlanesManager(bound_grid=GRID).update(model)
    wide, narrow = (np.array(lqr.metadata["w_bar"]) * f for f in (2.0, 0.5))
    for keep in (1, 0):
        # the first tube is certified for a bound the model keeps, the second (larger) for one it does not
        tubes = iter([_grown(lqr, 1.1, -wide, wide), _grown(lqr, 1.2, -narrow, narrow)])
        monkeypatch.setattr(planes_manager, "certified_polytope", lambda *a, _t=tubes, **k: next(_t))
        mgr = PlanesManager(bound_grid=GRID, tube_at=(2, 3), tube_regrow=True, tube_keep=keep)
        mgr.due(2)
        first = mgr.update(model)
        mgr.due(3)
        second = mgr.update(model)  # larger: taken for the model of episode 3 whatever it is certified for
        assert second.metadata["volume"] > first.metadata["volume"] and mgr.barrier is second
        assert not mgr.still_certified(model)  # the next refit loses it
        mgr.due(4)
        mgr.update(model)
        assert mgr.has_certified
        if keep == 0:  # nothing kept: back to the LQR sets
            assert mgr.barrier.metadata.get("set_kind") is None
            assert mgr.history[-1]["kind"] == "certified"
        else:
            assert mgr.barrier is first and mgr.still_certified(model)
            assert mgr.history[-1]["kind"] == "restored"
    with pytest.raises(ValueError, match=r"barrier\.tube_keep must be an integer >= 0"):
        PlanesManager(tube_keep=-1)


def test_the_tube_is_tried_only_after_its_episodes(learned, monkeypatch):
    _, model = learned
    calls = []
    monkeypatch.setattr(planes_manager, "certified_polytope", lambda *a, **k: calls.append(k) or _fail())
    mgr = PlanesManager(bound_grid=GRID, tube_at=(2,))
    for ep in (1, 2, 3):
        mgr.due(ep)
        mgr.update(model)
    assert [k["seed"] for k in calls] == [2]
    assert mgr.has_certified  # the failed tube keeps the LQR set


def _fail():
    raise ValueError("no fixed point of the bound")


def test_the_tube_reports_its_progress(caplog):
    with caplog.at_level("INFO", logger="sosrl.barriers.planes_manager"):
        planes_manager._log_tube_progress({"iteration": 2, "nodes_in": 2723})
        planes_manager._log_tube_progress({"round": 4, "vertices": 2692, "facets": 13944, "failing": 126})
    assert caplog.messages == [
        "planes manager: tube bound iteration 2, 2723 nodes inside",
        "planes manager: tube hull round 4, 2692 vertices, 13944 facets, 126 failing",
    ]
