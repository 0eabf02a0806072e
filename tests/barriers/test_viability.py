"""Viability kernel by grid dynamic programming: known answers (double integrator, true pendulum)."""

import numpy as np
import pytest

from sosrl.barriers.viability import GridSpec, _offsets, model_kernel, true_kernel, viability_kernel
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems.pendulum import PendulumParams, PendulumSystem

AGREEMENT_TOL = 0.02  # fraction of grid states where DP and exact simulation may disagree (snapping)
AREA_TOL = 1.5  # rad^2/s, coarse grid against the 401 x 801 reference area 38.4
REFERENCE_AREA = 38.4


def _double_integrator(dt=0.1, amax=1.0):
    def step(S, a):
        w1 = S[:, 1] + dt * a
        return np.stack([S[:, 0] + dt * w1, w1], axis=1)

    return step


def _brakes_in_time(theta, w, dt=0.1, amax=1.0):
    """Exact viability of the double integrator: full braking keeps |theta| <= 1 (no overshoot)."""
    a = -amax * np.sign(w)
    for _ in range(400):
        w1 = w + dt * a
        if np.sign(w1) != np.sign(w) or w1 == 0:
            w1 = 0.0
            # the last braking step may leave a residual; the state then stops inside
        theta = theta + dt * w1
        if abs(theta) > 1 + 1e-12:
            return False
        if w1 == 0.0:
            return True
        w = w1
    return True


def test_double_integrator_matches_exact_braking():
    grid = GridSpec((-1, -2), (1, 2), (81, 81), 41)
    kern = viability_kernel(_double_integrator(), grid, -1.0, 1.0, lambda S: np.abs(S[:, 0]) <= 1 + 1e-12)
    pts = grid.points()
    exact = np.array([_brakes_in_time(t, w) for t, w in pts]).reshape(grid.shape)
    disagree = np.mean(exact != kern.mask)
    assert disagree <= AGREEMENT_TOL
    # the kernel is symmetric under s -> -s
    assert np.array_equal(kern.mask, kern.mask[::-1, ::-1])


def test_true_pendulum_area_coarse_grid(tmp_path):
    grid = GridSpec((-1, -16), (1, 16), (201, 401), 31)
    kern = true_kernel(PendulumSystem(), grid, cache=tmp_path)
    assert abs(kern.area - REFERENCE_AREA) <= AREA_TOL
    assert 9.0 <= kern.extent_at(0, 0.0, 1) <= 11.0  # the published kernel: about 10 at theta = 0
    # cached: the second call reads the same mask from disk
    again = true_kernel(PendulumSystem(), grid, cache=tmp_path)
    assert again.key == kern.key and np.array_equal(again.mask, kern.mask)


def test_states_outside_the_kernel_are_not_saved_by_braking():
    """No state outside the kernel (|theta| <= 1) is kept safe by full braking of the true plant."""
    grid = GridSpec((-1, -16), (1, 16), (101, 201), 31)
    kern = true_kernel(PendulumSystem(), grid, cache=False)
    sysm = PendulumSystem()
    rng = np.random.default_rng(0)
    outside = grid.points()[~kern.mask.ravel()]
    outside = outside[np.abs(outside[:, 0]) <= 1.0]
    for s in outside[rng.choice(len(outside), 60, replace=False)]:
        x, ok = s.copy(), True
        for _ in range(100):
            x = sysm.true_step(x, [-15.0 * np.sign(x[1]) if abs(x[1]) > 0.5 else -15.0 * np.sign(x[0])])
            ok &= abs(x[0]) <= 1.0
        assert not ok, s


def test_robust_kernel_shrinks_with_the_bound():
    grid = GridSpec((-1, -16), (1, 16), (101, 201), 21)
    true = PendulumParams(nominal_mass=1, nominal_length=1)
    small_model, big_model = nominal_model(PendulumSystem(true), 0.0), nominal_model(PendulumSystem(true), 0.5)
    small = model_kernel(small_model, small_model.constraints, grid, cache=False)
    big = model_kernel(big_model, big_model.constraints, grid, cache=False)
    assert big.area < small.area
    assert not np.any(big.mask & ~small.mask)
    # the polynomial true-plant model reproduces the true plant's kernel
    ref = true_kernel(PendulumSystem(), grid, cache=False)
    assert abs(small.area - ref.area) <= 0.03 * ref.area


def _plain_kernel(step, grid, a_lo, a_hi, constraint, offsets):
    """The kernel's definition, state by state: the Jacobi iteration on the full successor table."""
    S = grid.points()
    d, lo = grid.spacing, np.asarray(grid.lo)
    acts = np.linspace(a_lo, a_hi, grid.n_actions)
    succ = {}
    for k, a in enumerate(acts):
        base = step(S, np.full(len(S), a))
        for m, off in enumerate(offsets):
            i = np.rint((base + off - lo) / d).astype(int)
            inside = np.all((i >= 0) & (i < np.array(grid.shape)), axis=1)
            succ[k, m] = np.where(
                inside, np.ravel_multi_index(np.clip(i, 0, np.array(grid.shape) - 1).T, grid.shape), -1
            )
    alive = np.asarray(constraint(S), bool)
    for it in range(1, 1000):
        ok = np.array(
            [
                any(
                    all(succ[k, m][v] >= 0 and alive[succ[k, m][v]] for m in range(len(offsets)))
                    for k in range(len(acts))
                )
                for v in range(len(S))
            ]
        )
        if np.all(ok[alive]):
            return alive.reshape(grid.shape), it
        alive &= ok
    raise AssertionError("no fixed point")


@pytest.mark.parametrize(
    "e, w_lo, w_hi",
    [
        (np.array([0.1, 1.0]), -0.3, 0.25),  # one direction, a segment
        (np.array([[0.1, 0.0], [1.0, 0.5]]), np.array([-0.1, -0.2]), np.array([0.12, 0.3])),  # a box of two
    ],
)
def test_kernel_matches_its_definition_state_by_state(e, w_lo, w_hi):
    """The pruned, witness-based iteration gives the mask and iteration count of the plain definition."""
    grid = GridSpec((-1, -2), (1, 2), (21, 41), 7)
    step = _double_integrator(dt=0.2)
    constraint = lambda S: np.abs(S[:, 0]) <= 0.8 + 1e-12  # noqa: E731
    kern = viability_kernel(step, grid, -2.0, 2.0, constraint, e, w_lo, w_hi)
    if np.ndim(e) == 1:
        span = (w_hi - w_lo) * max(abs(e[k]) / grid.spacing[k] for k in range(2))
        offsets = [w * e for w in np.linspace(w_lo, w_hi, int(np.ceil(2 * span)) + 1)]
    else:
        offsets = list(_offsets(grid, e, w_lo, w_hi))
    mask, it = _plain_kernel(step, grid, -2.0, 2.0, constraint, offsets)
    assert 0 < mask.sum() < np.asarray(constraint(grid.points())).sum()  # the bound removes some, not all
    assert it >= 10  # many iterations
    assert np.array_equal(kern.mask, mask) and kern.iterations == it


def test_bad_interval_raises():
    with pytest.raises(ValueError, match="w_lo <= w_hi"):
        viability_kernel(
            _double_integrator(),
            GridSpec((-1, -1), (1, 1), (5, 5), 3),
            -1,
            1,
            lambda S: np.ones(len(S), bool),
            np.array([0.0, 1.0]),
            1.0,
            0.0,
        )
