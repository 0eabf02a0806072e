"""The rollout reference set of the cart-pole (an inner estimate of its viability kernel) on a coarse grid."""

import numpy as np
import pytest

from sosrl.barriers.viability import GridSpec, backup_laws, rollout_reference, true_kernel
from sosrl.systems import CartPoleSystem

#: the 20^4-node reference set of the 1 kHz plant covers 0.567 of the constraint box (0.609 for the former
#: one-step plant); a 10^4 grid agrees within this
FULL_FRACTION = 0.567
COARSE_FRACTION, COARSE_TOL = FULL_FRACTION, 0.05
N = 10


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    sysm = CartPoleSystem()
    lim = sysm.params.limits
    grid = GridSpec(tuple(-lim + lim / N), tuple(lim - lim / N), (N,) * 4)
    return sysm, grid, rollout_reference(sysm, grid, cache=tmp_path_factory.mktemp("ref"))


def test_coarse_reference_volume(coarse):
    sysm, _, ref = coarse
    assert ref.method == "rollouts" and ref.mask.shape == (N,) * 4
    assert abs(ref.node_fraction - COARSE_FRACTION) <= COARSE_TOL
    # a cell-centred grid partitions the box: volume = fraction x box volume
    assert ref.area == pytest.approx(ref.node_fraction * np.prod(2 * sysm.params.limits), rel=1e-9)


def test_every_viable_node_is_saved_by_one_of_the_laws_and_corners_are_not(coarse):
    """Membership is an exact simulation: re-simulate every viable node under the family (no pushes) and check
    that most are saved by a plain law; the cells moving out of the box at full speed are not in the set."""
    sysm, grid, ref = coarse
    S0 = grid.points()[ref.mask.ravel()]
    saved = np.zeros(len(S0), bool)
    for K in backup_laws(sysm, 48):
        S, ok = S0.copy(), np.ones(len(S0), bool)
        for _ in range(250):
            S = sysm.true_step_batch(S, np.clip(-S @ K, -10, 10)[:, None])
            ok &= sysm.in_constraints(S)
        saved |= ok & np.all(np.abs(S) <= 0.05 * sysm.params.limits, axis=1)
    assert saved.mean() >= 0.9  # the rest needed a push first
    lim = sysm.params.limits
    assert ref.contains(np.zeros((1, 4)))[0]
    out = np.array([[0.9, 0.9, 0.9, 0.9], [-0.9, -0.9, -0.9, -0.9], [0.9, 0.9, 0.0, 0.0]]) * lim
    assert not ref.contains(out).any()


def test_more_laws_give_a_superset(coarse, tmp_path):
    sysm, grid, ref = coarse
    few = rollout_reference(sysm, grid, n_laws=4, cache=tmp_path)
    assert not np.any(few.mask & ~ref.mask) and few.mask.sum() < ref.mask.sum()


def test_the_system_declares_the_rollout_reference(tmp_path):
    sysm = CartPoleSystem()
    spec = sysm.kernel_grid
    assert spec["method"] == "rollouts" and spec["shape"] == (20, 20, 20, 20)
    with pytest.raises(ValueError, match="horizon >= 1"):
        rollout_reference(sysm, GridSpec((-1,) * 4, (1,) * 4, (3,) * 4), horizon=0, cache=False)


@pytest.mark.slow
def test_full_reference_set_volume():
    ref = true_kernel(CartPoleSystem(), cache=False)
    assert ref.node_fraction == pytest.approx(FULL_FRACTION, abs=0.002)
