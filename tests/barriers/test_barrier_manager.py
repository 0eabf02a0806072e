"""The barrier manager between episodes: bound headroom, the memo of the bound over C, the fixed point."""

import numpy as np
import pytest

from sosrl.barriers.check import dense_check
from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.models.bounds import residual_bound
from sosrl.models.conversion import polynomial_model
from sosrl.models.factories import reference_model
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems.pendulum import PendulumParams, PendulumSystem

#: the ddpg-sosp preset's synthesis structure, one round per synthesis (seconds, not minutes)
FAST = {
    "degree": 2,
    "controller_degree": 1,
    "regions": 3,
    "wall_gamma": 1.0,
    "update_max_rounds": 1,
    "update_budget_s": 60.0,
    "cache": False,
}


@pytest.fixture(scope="module")
def learned():
    """A learned model of the default pendulum from noisy LQR rollouts of the true plant."""
    system = PendulumSystem(PendulumParams())
    model, _ = reference_model(system, n_episodes=3, seed=0)
    return model


def test_headroom_widens_each_side_by_its_fraction_of_the_half_width():
    poly = nominal_model(PendulumSystem(PendulumParams()), 0.0).with_bound(-0.02, 0.04)
    assert BarrierManager().with_headroom(poly) is poly  # 0: as is
    wide = BarrierManager(bound_headroom=0.5).with_headroom(poly)
    assert (wide.w_lo, wide.w_hi) == pytest.approx((-0.035, 0.055), abs=1e-15)  # pad = 0.5 * 0.06 / 2
    assert wide.info["bound_headroom"] == 0.5 and wide.info["model_bound_hi"] == pytest.approx(0.04)
    assert [f.coefficients.tolist() for f in wide.F] == [f.coefficients.tolist() for f in poly.F]


def test_bound_over_c_is_remembered_for_one_model_and_recomputed_after_it_changes(learned):
    S = np.random.default_rng(0).uniform([-1, -4], [1, 4], (500, 2))
    first = residual_bound(learned, S)
    learned._bound_memo = (learned._bound_memo[0], (-1.0, 1.0))  # a planted answer: is it served?
    assert residual_bound(learned, S) == (-1.0, 1.0)
    assert residual_bound(learned, S[:-1]) != (-1.0, 1.0)  # other states: computed
    learned.clear_cache()
    assert residual_bound(learned, S) == first
    old_margin = learned.margin
    try:
        learned.margin = 0.01  # the model changed: computed again
        lo, hi = residual_bound(learned, S)
        assert (lo, hi) == pytest.approx((first[0] - 0.01, first[1] + 0.01), abs=1e-12)
    finally:
        learned.margin = old_margin
        learned.clear_cache()


def test_headroom_keeps_the_barrier_certified_for_a_slightly_wider_bound(learned):
    system = learned.system
    warm = resolve_barrier(system.warm_start_barrier, system)
    managers = {}
    for h in (0.0, 0.5):
        m = BarrierManager(bound_headroom=h, **FAST)
        m.barrier = warm
        b = m.update(learned)
        assert b is not None and m.has_certified, m.last_reason
        cert = b.certified_for
        assert cert["bound_headroom"] == h
        # the certified interval contains the model's bound over C widened by the headroom (recorded with it)
        lo, hi = cert["bound_lo_on_C"], cert["bound_hi_on_C"]
        assert cert["w_hi"] - cert["w_lo"] >= (1 + h) * (hi - lo) - 1e-12
        assert m.still_certified(learned)
        # and the certificate is a real one: the dense check of the widened model passes
        poly = polynomial_model(learned, *m._box(system), m.cheb_degree).with_bound(cert["w_lo"], cert["w_hi"])
        assert dense_check(b, poly, (21, 41)).passed
        managers[h] = m
    # a refit that moves the bound by a tenth of its width: still covered with headroom, not without it
    old_margin = learned.margin
    try:
        width = managers[0.0].barrier.certified_for["w_hi"] - managers[0.0].barrier.certified_for["w_lo"]
        learned.margin = old_margin + 0.1 * width
        learned.clear_cache()
        assert managers[0.5].still_certified(learned)
        assert not managers[0.0].still_certified(learned)
    finally:
        learned.margin = old_margin
        learned.clear_cache()


def test_a_failed_synthesis_is_told_in_the_users_terms():
    from sosrl.barriers.manager import explain_failure

    msg = explain_failure("re-synthesis failed: decrease1.1: SolutionResult.kInfeasibleConstraints")
    assert msg.startswith("re-synthesis failed: no barrier and controller were found that meet the decrease condition")
    assert msg.endswith("(SOS program decrease1.1: kInfeasibleConstraints)")
    assert explain_failure("re-synthesis failed: input0: kDualInfeasible").startswith(
        "re-synthesis failed: no controller was found whose actions stay inside the action box"
    )
    reason = "initial synthesis failed: no bound fixed point in 3 syntheses"  # names no condition: unchanged
    assert explain_failure(reason) == reason
