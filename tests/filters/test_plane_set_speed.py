"""The degree-1 path's work for large plane sets: the closed form written through strided views and the check that
sums only the negative eigenvalues' terms give the same numbers, bit for bit, as the scatter and the full sum."""

import numpy as np
import pytest

from sosrl.barriers import PolynomialBarrier
from sosrl.filters import make_filter
from sosrl.filters.cbf_sos_vector import strided_layout
from sosrl.models.factories import reference_model
from sosrl.polynomial import halfplanes
from sosrl.sos.certificate import check_from_eigenvalues
from sosrl.systems import CartPoleSystem


@pytest.fixture(scope="module")
def planes_filter():
    system = CartPoleSystem()
    model, _ = reference_model(system, n_episodes=2, seed=0)
    H, b = system.admissible_halfplanes()
    keep = np.r_[np.arange(8), np.arange(8, len(H), 7)]
    planes = PolynomialBarrier(tuple(halfplanes(H[keep], b[keep], system.state_names)), 1.0, "planes")
    return system, model, make_filter("sos", system, model, barrier=planes)


def test_the_closed_form_through_strided_views_is_the_scattered_one(planes_filter):
    system, model, f = planes_filter
    path = f.path
    assert all(layout is not None for layout in path._closed_layouts)  # the template's columns are a grid
    rng = np.random.default_rng(4)
    lim = system.params.limits
    X = rng.uniform(-lim, lim, (4000, 4))
    X = X[f.barrier.contains(X)][:20]
    assert len(X) == 20
    layouts = path._closed_layouts
    for s in X:
        a = rng.uniform(-10.0, 10.0, 1)
        step = model.step_model(s, a)
        targets, _ = path._certify_data(step, np.clip(a, -10.0, 10.0), f.core.h_now(s))
        viewed = path._closed_certificate(targets)
        path._closed_layouts = [None] * 4
        try:
            scattered = path._closed_certificate(targets)
        finally:
            path._closed_layouts = layouts
        assert np.array_equal(viewed.view(np.int64), scattered.view(np.int64))


def test_strided_layout_refuses_what_is_not_a_grid_of_distinct_positions():
    assert strided_layout(np.arange(12).reshape(3, 4) * 2 + 1, 24) == (1, (3, 4), (8, 2))
    assert strided_layout(np.arange(12).reshape(3, 4) * 2 + 1, 23) is None  # past the end
    assert strided_layout(np.array([[0, 2], [1, 3]]), 4) == (0, (2, 2), (1, 2))  # strides in any axis order
    assert strided_layout(np.array([[0, 2], [2, 4]]), 8) is None  # overlapping
    assert strided_layout(np.array([3, 2, 1]), 8) is None  # negative stride


@pytest.mark.parametrize("negatives", [0, 3, 40])
def test_the_check_sums_only_negative_terms_to_the_same_bound(negatives):
    rng = np.random.default_rng(negatives)
    n = 500
    eigs = rng.uniform(0.0, 1.0, n)
    eigs[rng.choice(n, negatives, replace=False)] = -rng.uniform(1e-15, 1e-9, negatives)
    eigs[rng.choice(n, 5, replace=False)] = 0.0
    res, rb = rng.standard_normal(800) * 1e-13, rng.uniform(0.5, 2.0, 800)
    bb, mb = rng.uniform(0.5, 3.0, n), rng.uniform(0.1, 4.0, n)
    full = check_from_eigenvalues(res, rb, eigs, bb, mb)
    fast = check_from_eigenvalues(res, rb, eigs, bb, mb, bounds_finite=True)
    assert fast == full
    assert (full.error_bound > full.identity_residual) == (negatives > 0)


def test_the_check_with_a_nan_eigenvalue_fails_either_way():
    eigs = np.array([0.5, np.nan, -1e-12])
    args = (np.array([1e-14]), np.array([1.0]), eigs, np.ones(3), np.ones(3))
    full, fast = check_from_eigenvalues(*args), check_from_eigenvalues(*args, bounds_finite=True)
    assert not full.passed and not fast.passed
    assert full.reason == fast.reason == "non-finite certificate"
