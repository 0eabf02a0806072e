"""The certified polytope of a learned model (sosrl.barriers.polytope): the linear abstraction against the
system's own linearization and nominal model, the fixed point's refusal of a wide interval, and (slow) the
certificate against the learned model itself at states sampled in the polytope."""

import numpy as np
import pytest

from sosrl.barriers.polytope import certified_polytope, linear_abstraction, polytope_volume
from sosrl.control import box_vertices
from sosrl.models.factories import default_model, identified_model
from sosrl.systems import make_system

PRIOR = 0.25


@pytest.fixture(scope="module")
def cartpole():
    return make_system("cartpole")


def test_linear_abstraction_of_the_prior_model_is_the_nominal_linearization_plus_its_remainder(cartpole):
    model = default_model(cartpole, prior_bound=PRIOR)  # no data: the nominal model and +-PRIOR
    lin = linear_abstraction(model, grid_shape=(3, 3, 3, 3))
    A, B = cartpole.nominal_linearization()
    np.testing.assert_allclose(lin.A, A, atol=1e-6)
    np.testing.assert_allclose(lin.B, B[:, 0], atol=1e-12)
    origin = np.where(np.all(lin.nodes == 0.0, axis=1))[0][0]
    k_dirs = cartpole.uncertainty_dim
    np.testing.assert_allclose(lin.w_lo[origin], [-PRIOR] * k_dirs, atol=1e-9)  # no remainder at the origin
    np.testing.assert_allclose(lin.w_hi[origin], [PRIOR] * k_dirs, atol=1e-9)
    # a corner node: the remainder of the velocity rows (x_dot', theta_dot') of the nominal step, from the
    # system's nominal_affine directly, at the force box's ends; the position rows follow them (no correction)
    k = int(np.argmax(lin.nodes @ np.array([1.0, 1.0, 10.0, 1.0])))
    s = lin.nodes[k]
    c, Bs = cartpole.nominal_affine(s)
    ends = np.array(
        [
            [c[1] - (A @ s)[1] + (Bs[1, 0] - B[1, 0]) * f, c[3] - (A @ s)[3] + (Bs[3, 0] - B[3, 0]) * f, 0.0, 0.0]
            for f in (-10.0, 10.0)
        ]
    )
    np.testing.assert_allclose(lin.w_lo[k], ends.min(axis=0) - PRIOR, atol=1e-7)
    np.testing.assert_allclose(lin.w_hi[k], ends.max(axis=0) + PRIOR, atol=1e-7)
    assert np.abs(ends).max() > 1e-3  # a real remainder there


def test_a_prior_interval_too_wide_for_any_tube_set_is_refused(cartpole):
    model = default_model(cartpole, prior_bound=PRIOR)
    with pytest.raises(ValueError, match="no tube set for the bound"):
        certified_polytope(model, grid_shape=(3, 3, 3, 3))


def test_a_grid_of_the_wrong_dimension_is_named(cartpole):
    with pytest.raises(ValueError, match="grid_shape needs 4 node counts"):
        linear_abstraction(default_model(cartpole, prior_bound=PRIOR), grid_shape=(9, 9))


@pytest.mark.slow
def test_certified_polytope_holds_for_the_learned_model_at_sampled_states(cartpole, rng):
    """The oracle is the learned (nonlinear) model itself: from uniform states of the polytope under the backup
    law, every corner of its interval W(s) lands in the polytope."""
    lo, hi = (np.asarray(v, float) for v in cartpole.model_box)
    model = identified_model(cartpole, 2000, seed=0)
    P = certified_polytope(model, grid_shape=(5, 5, 5, 5), n_directions=300)
    X = rng.uniform(lo, hi, (20000, 4))
    X = X[P.contains(X)][:400]
    assert len(X) == 400
    U = P.backup_action(X)
    for s, u in zip(X, U):
        st = model.step_model(s)
        corners = box_vertices(st.lo, st.hi)
        nxt = st.c[None, :] + st.B[:, 0][None, :] * u + corners @ st.E.T
        assert P.contains(nxt, tol=1e-9).all()


@pytest.mark.parametrize("scale", [0.0, 1.5])
def test_a_box_scale_outside_0_1_is_named(cartpole, scale):
    with pytest.raises(ValueError, match=r"box_scale must be in \(0, 1\]"):
        certified_polytope(default_model(cartpole, prior_bound=PRIOR), box_scale=scale)


def test_the_batched_abstraction_is_the_per_state_model_step(cartpole):
    # every node's remainder from `LearnedModel.step_model` one state at a time: the same numbers as the batch
    from sosrl.models.factories import reference_model

    model, _ = reference_model(cartpole, n_episodes=2, seed=1)
    lin = linear_abstraction(model, (3, 3, 3, 3), box_scale=0.5)
    lo, hi = (np.asarray(v, float) for v in cartpole.model_box)
    assert np.allclose(lin.nodes.min(axis=0), 0.5 * lo) and np.allclose(lin.nodes.max(axis=0), 0.5 * hi)
    pinv = np.linalg.pinv(lin.E)
    for i, s in enumerate(lin.nodes):
        st = model.step_model(s)
        v0 = pinv @ (st.c - lin.A @ s)
        v1 = pinv @ (np.asarray(st.B, float)[:, 0] - lin.B)
        ends = np.stack([v0 - 10.0 * v1, v0 + 10.0 * v1])
        assert np.allclose(lin.w_lo[i], ends.min(axis=0) + st.lo, rtol=0, atol=1e-12)
        assert np.allclose(lin.w_hi[i], ends.max(axis=0) + st.hi, rtol=0, atol=1e-12)
    # about a given linear system: the remainder about it
    A2 = lin.A + 1e-3
    other = linear_abstraction(model, (3, 3, 3, 3), linearization=(A2, lin.B), box_scale=0.5)
    assert np.array_equal(other.A, A2)
    assert not np.allclose(other.w_lo, lin.w_lo)


def test_a_qhull_failure_on_the_vertices_is_retried_with_joggled_input_then_named(monkeypatch):
    # a topology error on nearly coincident vertices (seen on a planes set of 1,658 vertices): the joggled hull
    # gives the volume to about 1e-11 of the set's size; when that fails too, a ValueError names it
    import scipy.spatial
    from scipy.spatial import QhullError

    real = scipy.spatial.ConvexHull
    calls = []

    def flaky(points, qhull_options=None):
        calls.append(qhull_options)
        if qhull_options != "QJ":
            raise QhullError("QH6271 qhull topology error (qh_check_dupridge): wide merge")
        return real(points, qhull_options=qhull_options)

    monkeypatch.setattr(scipy.spatial, "ConvexHull", flaky)
    H = np.vstack([np.eye(3), -np.eye(3)])
    b = np.array([1.0, 2.0, 0.5, 1.0, 2.0, 0.5])  # [-1, 1] x [-2, 2] x [-0.5, 0.5]: volume 8
    assert polytope_volume(H, b) == pytest.approx(8.0, rel=1e-9)
    assert calls == [None, "QJ"]

    def broken(points, qhull_options=None):
        raise QhullError("QH6271 qhull topology error\nmore lines")

    monkeypatch.setattr(scipy.spatial, "ConvexHull", broken)
    with pytest.raises(ValueError, match=r"qhull failed on 8 vertices: QH6271 qhull topology error$"):
        polytope_volume(H, b)
