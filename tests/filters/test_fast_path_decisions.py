"""The filters' fast per-step path (`filter.fast_path`, sosrl.filters.base) against today's reference path.

Both run in this process on the same states, so their answers must agree bit for bit: actions, certified flags,
statuses, margins, barrier values and the recorded intervals. The states include steps just inside the boundary of
the certified set with outward proposals, where the constraints bind and a last-bit change of the interval would
move the action.
"""

import math

import numpy as np
import pytest
from filter_states import learned_pendulum, mixed_states

from sosrl.filters import make_filter
from sosrl.filters.base import FAST_PATH
from sosrl.models.factories import reference_model
from sosrl.systems import make_system


@pytest.fixture(scope="module")
def learned():
    return learned_pendulum()


def _same(x, y) -> bool:
    """Equal bit for bit as numbers (NaN equal to NaN), recursively through lists and dicts."""
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (list, tuple, np.ndarray)):
        a, b = np.asarray(x), np.asarray(y)
        if a.dtype.kind in "fc" and b.dtype.kind in "fc":
            return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))
        return a.shape == b.shape and bool(np.all(a == b))
    if isinstance(x, float) and isinstance(y, float):
        return x == y or (math.isnan(x) and math.isnan(y))
    return x == y


def _compare(fast, old, S, A) -> dict:
    """Run both filters on every state (the interval cache cleared before each call); the statuses seen."""
    statuses: dict[str, int] = {}
    for s, a in zip(S, A):
        fast.model.clear_cache()
        r_new = fast.certify(s, a)
        old.model.clear_cache()
        r_old = old.certify(s, a)
        for name in ("action", "certified", "recovering", "status", "margin", "barrier_value", "intervened"):
            assert _same(getattr(r_new, name), getattr(r_old, name)), (name, s, a, r_new, r_old)
        for name in ("fallback", "solver_failure", "slack", "extra"):
            assert _same(getattr(r_new, name), getattr(r_old, name)), (name, s, a)
        statuses[r_new.status] = statuses.get(r_new.status, 0) + 1
    return statuses


def test_the_fast_path_is_the_default_and_validated(learned):
    system, model, _ = learned
    assert FAST_PATH is True
    assert make_filter("qp", system, model).fast_path is True
    assert make_filter("sos", system, model, fast_path=False).fast_path is False
    with pytest.raises(ValueError, match=r"filter\.fast_path must be true or false"):
        make_filter("qp", system, model, fast_path="yes")


@pytest.mark.parametrize(
    "kind,opts",
    [
        ("qp", {}),
        ("qp", {"certify_k_delta": 2.5}),  # the "weak" check with a second, wider interval
        ("qp", {"infeasible": "slack"}),
        ("sos", {}),
        ("sos", {"barrier": "pendulum-warm-switched"}),  # walls and a quadratic: several polynomials
        ("sos", {"nearest": "search"}),
    ],
)
def test_fast_and_reference_paths_decide_the_same(learned, kind, opts):
    system, model, _ = learned
    fast = make_filter(kind, system, model, fast_path=True, **opts)
    old = make_filter(kind, system, model, fast_path=False, **opts)
    sos = make_filter("sos", system, model, barrier=opts.get("barrier", "default"))
    S, A = mixed_states(system, model, sos.barrier, 150, seed=5)
    statuses = _compare(fast, old, S, A)
    # the states exercise corrections, not only accepted proposals
    corrected = {"nearest", "slack", "weak", "seed", "infeasible"} & set(statuses)
    assert corrected, statuses


def test_fast_gp_prediction_is_the_reference_prediction(learned):
    _, model, data = learned
    gp = model.gp
    S = data["states"][:200]
    batch = gp.affine_predict_fast(S)
    for i, s in enumerate(S):
        ref = gp.affine_predict(s)
        one = gp.affine_predict_fast(s)
        for name in ("m0", "m1", "r0", "r1", "Q"):
            assert np.array_equal(getattr(ref, name), getattr(one, name)), name
            assert np.array_equal(getattr(ref, name)[0], getattr(batch, name)[i]), (name, i)


@pytest.mark.parametrize("kind", ["qp", "sos"])
def test_fast_and_reference_paths_decide_the_same_with_several_directions(kind):
    system = make_system("car-following")
    model, data = reference_model(system, n_episodes=1, seed=0)
    fast = make_filter(kind, system, model, fast_path=True)
    old = make_filter(kind, system, model, fast_path=False)
    rng = np.random.default_rng(13)
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    # states of a rollout and of the whole model box (most of them outside the certified set)
    S = np.vstack([data["states"][rng.choice(len(data["states"]), 40)], rng.uniform(lo, hi, size=(40, len(lo)))])
    A = rng.uniform(1.5 * system.action_low, 1.5 * system.action_high, size=(80, system.action_dim))
    statuses = _compare(fast, old, S, A)
    assert len(statuses) > 1, statuses
