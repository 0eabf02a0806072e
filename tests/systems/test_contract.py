"""The narrow system contract: seven required members, everything else derived, on the tutorial system (examples/acc.py,
registered by conftest.py) and on systems missing a required member."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TUTORIAL

from sosrl.barriers.presets import resolve_barrier
from sosrl.polynomial import Polynomial
from sosrl.systems import ControlAffineSystem, make_system
from sosrl.systems.base import REQUIRED_MEMBERS, NotAvailable


@pytest.fixture
def acc():
    return make_system(TUTORIAL)


def test_the_tutorial_defines_only_required_members_and_declared_extras(acc):
    cls = type(acc)
    defined = {k for k in vars(cls) if not k.startswith("_")} - {"params_class", "state_names", "name"}
    # the required members (the nominal model as its polynomial form) and three stated extras
    assert defined == {"true_step", "polynomial_nominal", "constraints", "start_box", "action_box", "reward"} | {
        "uncertainty_directions",
        "residual_prior",
        "model_box",
    }
    assert len(REQUIRED_MEMBERS) == 7


def test_derived_members_follow_from_the_required_ones(acc):
    lo, hi = acc.action_box
    np.testing.assert_array_equal(acc.action_low, lo)
    np.testing.assert_array_equal(acc.action_high, hi)
    assert acc.action_dim == 1 and acc.state_dim == 2 and acc.episode_steps == 100
    # is_unsafe from the constraint z - 1.8 v >= 0
    assert not acc.is_unsafe(np.array([20.0, 36.0])) and acc.is_unsafe(np.array([20.0, 35.9]))
    np.testing.assert_array_equal(acc.in_constraints(np.array([[20.0, 36.0], [20.0, 35.9]])), [True, False])
    # the affine nominal step from the polynomial one: at v = 20 the nominal speed row has drag 0.1 + 4*20 + 0.25*400
    p = acc.params
    c, B = acc.nominal_affine(np.array([20.0, 70.0]))
    k = p.dt / p.nominal_mass
    np.testing.assert_allclose(c, [20.0 - k * (0.1 + 80.0 + 100.0), 70.0 + p.dt * (p.lead_speed - 20.0)], rtol=1e-12)
    np.testing.assert_allclose(B, [[k], [0.0]], rtol=1e-12)
    # the QP's half-plane from the linear constraint: h = b - H s with H = [1.8, -1], b = 0
    np.testing.assert_allclose(acc.default_qp_halfplanes(), [[1.8, -1.0]])
    np.testing.assert_allclose(acc.default_qp_offsets(), [0.0])
    # the SOS filter's default barrier: the constraint itself, at the slow default rate
    b = resolve_barrier(acc.default_barrier, acc)
    assert b.value(np.array([[20.0, 40.0]]))[0] == pytest.approx(4.0) and acc.constraint_barrier_rate == 0.1
    # the observation maps the model box to [-1, 1]; the metric is the smallest constraint value
    np.testing.assert_allclose(acc.observation(np.array([40.0, 0.0])), [1.0, -1.0])
    assert acc.episode_metric_values(np.array([[20.0, 40.0], [20.0, 37.0]])) == {"min_constraint": pytest.approx(1.0)}
    starts = np.array([acc.sample_start(np.random.default_rng(i)) for i in range(50)])
    assert np.all((starts >= acc.start_box[0]) & (starts <= acc.start_box[1]))
    # no re-synthesis by default: the tutorial does not claim that its synthesis certifies sets
    assert not acc.barrier_synthesis


def test_optional_capabilities_are_not_available_by_one_exception(acc):
    for call in (lambda: acc.kernel_grid, acc.with_true_nominal, acc.reference_controller):
        with pytest.raises(NotAvailable, match="system 'acc'"):
            call()
    assert issubclass(NotAvailable, NotImplementedError) and issubclass(NotAvailable, ValueError)


class _Base(ControlAffineSystem):
    state_names = ("x",)

    @property
    def constraints(self):
        return [Polynomial.from_terms({(0,): 1.0, (2,): -1.0}, ("x",))]  # 1 - x^2: not linear

    @property
    def start_box(self):
        return np.array([-0.1]), np.array([0.1])

    def true_step(self, state, action):
        return np.asarray(state, float) + 0.1 * np.asarray(action, float)

    def reward(self, state, action):
        return 0.0


def test_a_missing_required_member_is_named():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class P:
        episode_steps: int = 10

    class NoNominal(_Base):
        params_class = P

        @property
        def action_box(self):
            return np.array([-1.0]), np.array([1.0])

    class NoBox(_Base):
        params_class = P

        def nominal_affine(self, state):
            return np.asarray(state, float), np.array([[0.1]])

    class Complete(NoBox):
        @property
        def action_box(self):
            return np.array([-1.0]), np.array([1.0])

    @dataclass(frozen=True)
    class NoSteps:
        dt: float = 0.1

    class NoStepsSystem(Complete):
        params_class = NoSteps

    with pytest.raises(
        TypeError, match="NoNominal defines no nominal model: define polynomial_nominal or nominal_affine"
    ):
        NoNominal()
    with pytest.raises(TypeError, match="NoBox defines no action box"):
        NoBox()
    with pytest.raises(TypeError, match=r"NoSteps of system .* needs an episode_steps field"):
        NoStepsSystem()
    sysm = Complete()
    assert sysm.state_dim == 1 and sysm.uncertainty_directions.tolist() == [[1.0]]  # every state row by default
    with pytest.raises(NotAvailable, match=r"constraint 0 has degree 2.*define default_qp_halfplanes"):
        sysm.default_qp_halfplanes()
    with pytest.raises(NotAvailable, match="states its nominal model only at known states"):
        sysm.polynomial_nominal()
