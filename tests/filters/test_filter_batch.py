"""`filter_batch(states, proposals)` (sosrl.filters.base, 'Batches') gives every state's `certify` answer.

The batch and the one-by-one calls run in this process on the same states, so they must agree bit for bit:
actions, certified and recovering flags, statuses, margins and barrier values. The states include steps just
inside the boundary of the certified set with outward proposals (binding constraints).
"""

import numpy as np
import pytest
from filter_states import learned_pendulum, mixed_states

from sosrl.filters import BatchResult, make_filter
from sosrl.filters.qp_batch import vectorized
from sosrl.models.factories import default_model, reference_model
from sosrl.systems import make_system
from sosrl.systems.pendulum import PendulumSystem


@pytest.fixture(scope="module")
def learned():
    return learned_pendulum()[:2]


def _assert_same(batch: BatchResult, flt, S, A) -> dict:
    """Each state's `certify` answer against the batch's row; the statuses seen."""
    statuses: dict[str, int] = {}
    for i, (s, a) in enumerate(zip(S, A)):
        r = flt.certify(s, a)
        assert np.array_equal(batch.actions[i], r.action), (i, s, a, batch.actions[i], r.action)
        assert batch.certified[i] == r.certified and batch.recovering[i] == r.recovering, i
        assert batch.statuses[i] == r.status and batch.intervened[i] == r.intervened, (i, batch.statuses[i], r.status)
        assert batch.margins[i] == r.margin or (np.isnan(batch.margins[i]) and np.isnan(r.margin)), i
        assert batch.barrier_values[i] == r.barrier_value, i
        statuses[r.status] = statuses.get(r.status, 0) + 1
    return statuses


@pytest.mark.parametrize(
    "kind,opts",
    [
        ("qp", {}),
        ("qp", {"certify_k_delta": 2.5}),
        ("qp", {"infeasible": "slack"}),
        ("qp", {"fast_path": False}),
        ("sos", {}),
        ("sos", {"barrier": "pendulum-warm-switched"}),
        ("none", {}),
    ],
)
def test_batch_gives_every_states_certify_answer(learned, kind, opts):
    system, model = learned
    flt = make_filter(kind, system, model, **opts)
    sos = make_filter("sos", system, model, barrier=opts.get("barrier", "default"))
    S, A = mixed_states(system, model, sos.barrier, 150, seed=7)
    batch = flt.filter_batch(S, A)
    assert batch.actions.shape == (300, 1) and len(batch.statuses) == 300
    statuses = _assert_same(batch, flt, S, A)
    if kind == "qp" and not opts:  # the vectorized closed form, its max-margin rows and recovering steps
        assert {"optimal", "slack", "recovering"} <= set(statuses), statuses
    if kind != "none":
        assert {"nearest", "optimal", "slack", "weak", "recovering"} & set(statuses), statuses
        assert len(statuses) > 1, statuses  # corrections and accepted proposals alike


def test_the_qp_closed_form_is_vectorized_with_the_defaults(learned):
    system, model = learned
    assert vectorized(make_filter("qp", system, model))
    assert not vectorized(make_filter("qp", system, model, certify_k_delta=2.5))
    assert not vectorized(make_filter("qp", system, model, fast_path=False))


def test_batch_with_the_prior_model_and_shifted_states():
    system = PendulumSystem()
    model = default_model(system)  # no data: the parameter-box prior
    flt = make_filter("qp", system, model)
    rng = np.random.default_rng(3)
    S = rng.uniform([-1.2, -6.0], [1.2, 6.0], size=(60, 2))
    A = rng.uniform(-20.0, 20.0, size=(60, 1))
    S = S + np.array([2 * np.pi, 0.0])  # a whole period off: wrapped by both
    _assert_same(flt.filter_batch(S, A), flt, S, A)


@pytest.mark.parametrize("name", ["car-following", pytest.param("cartpole", marks=pytest.mark.slow)])
def test_batch_on_systems_with_several_uncertainty_directions(name):
    system = make_system(name)
    model, data = reference_model(system, n_episodes=1, seed=0)
    rng = np.random.default_rng(11)
    idx = rng.choice(len(data["states"]), size=40, replace=False)
    S = data["states"][idx]
    half = 0.5 * (np.asarray(system.action_high) - np.asarray(system.action_low))
    A = data["actions"][idx] + 0.5 * half * rng.standard_normal((40, system.action_dim))
    for kind in ("qp", "sos"):
        flt = make_filter(kind, system, model)
        _assert_same(flt.filter_batch(S, A), flt, S, A)


def test_bad_batch_input_is_refused_by_name(learned):
    system, model = learned
    flt = make_filter("qp", system, model)
    with pytest.raises(ValueError, match=r"states must be \(N, 2\)"):
        flt.filter_batch(np.zeros((3, 3)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"proposals must be \(3, 1\)"):
        flt.filter_batch(np.zeros((3, 2)), np.zeros((2, 1)))
    S = np.zeros((3, 2))
    S[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"non-finite states at rows \[1\]"):
        flt.filter_batch(S, np.zeros((3, 1)))
    empty = flt.filter_batch(np.zeros((0, 2)), np.zeros((0, 1)))
    assert empty.actions.shape == (0, 1) and empty.statuses == []


class _PlainModel:
    """A model through the filters' plain interface only (`step_model(state, a_nom)`), no batch of its own."""

    def __init__(self, model):
        self.inner, self.k_delta = model, model.k_delta

    def step_model(self, state, a_nom=None, k_delta=None):
        return self.inner.step_model(state, a_nom, k_delta=k_delta)

    def clear_cache(self):
        self.inner.clear_cache()


@pytest.mark.parametrize("kind", ["qp", "sos"])
def test_batch_and_fast_path_with_a_model_of_the_plain_interface(learned, kind):
    system, model = learned
    plain = make_filter(kind, system, _PlainModel(model))
    ref = make_filter(kind, system, model, fast_path=False)
    S, A = mixed_states(system, model, make_filter("sos", system, model).barrier, 40, seed=17)
    batch = plain.filter_batch(S, A)
    _assert_same(batch, ref, S, A)
    assert not vectorized(plain)
