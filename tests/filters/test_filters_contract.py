"""Contract tests over the filter registry: every registered filter obeys the filter contract (docs/method.md)."""

import numpy as np
import pytest

from sosrl.filters import FILTERS, FilterResult, make_filter
from sosrl.models import LearnedModel
from sosrl.systems import PendulumSystem


@pytest.fixture(params=sorted(FILTERS))
def flt(request):
    sysm = PendulumSystem()
    return make_filter(request.param, sysm, LearnedModel(sysm, prior_bound=0.05))


def test_returns_admissible_actions(flt, rng):
    for _ in range(40):
        s = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-2, 2)])
        a = np.array([rng.uniform(-40, 40)])
        r = flt.certify(s, a)
        assert isinstance(r, FilterResult)
        assert -15 <= r.action[0] <= 15
        assert np.array_equal(r.proposed, a)
        np.testing.assert_allclose(r.correction, r.action - a)
        assert r.solve_time_s >= 0 and isinstance(r.status, str) and r.status
        if r.certified:
            assert r.margin >= -1e-7


def test_leaves_a_safe_action_unchanged(flt):
    s = np.array([0.0, 0.0])
    r = flt.certify(s, np.array([0.0]))  # at rest upright with no torque: safe for any barrier here
    assert r.action[0] == 0.0 and not r.intervened


@pytest.mark.parametrize("bad", [np.array([np.nan]), np.array([np.inf])])
def test_refuses_non_finite_input(flt, bad):
    with pytest.raises(ValueError, match="non-finite"):
        flt.certify(np.array([0.1, 0.1]), bad)
    with pytest.raises(ValueError, match="non-finite"):
        flt.certify(np.array([np.nan, 0.1]), np.array([0.0]))


def test_unknown_filter_name():
    with pytest.raises(ValueError, match="unknown filter"):
        make_filter("nope", PendulumSystem(), None)
