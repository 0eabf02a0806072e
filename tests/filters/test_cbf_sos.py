"""The SOS filter: contract (admissible, unchanged when safe, infeasibility reported), faults, config, barriers."""

import json

import numpy as np
import pytest
from filter_states import learned_pendulum

from sosrl.barriers import load_preset
from sosrl.barriers.ellipse import default_barrier
from sosrl.barriers.oracle import exact_safe_actions, worst_case_margin
from sosrl.filters import FILTERS, make_filter
from sosrl.filters.cbf_sos import CbfSosFilter
from sosrl.models.learned import LearnedModel
from sosrl.polynomial import Polynomial
from sosrl.sos import FAULT_KINDS
from sosrl.systems.pendulum import PendulumSystem

#: actions agree to this (the filter's action_margin is 1e-6)
ACTION_TOL = 1e-5
#: the seed's worst-case margin is within this of the best margin on a fine grid
SEED_MARGIN_TOL = 1e-3


@pytest.fixture(scope="module")
def learned():
    return learned_pendulum(seed=5)[:2]


@pytest.fixture()
def sos(learned):
    system, model = learned
    return make_filter("sos", system, model, barrier="default")


SAFE_STATE = np.array([0.2, 0.3])  # inside the default ellipse, many safe actions
HOPELESS_STATE = np.array([1.0, 9.0])  # far outside: no torque keeps the barrier condition


def test_registered():
    assert FILTERS["sos"] is CbfSosFilter


def test_admissible_actions(sos):
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = rng.uniform([-1.2, -8], [1.2, 8])
        r = sos.certify(s, [rng.uniform(-100, 100)])
        assert r.action.shape == (1,) and np.all(np.isfinite(r.action))
        assert -15.0 <= r.action[0] <= 15.0
        assert np.isfinite(r.barrier_value) and r.solve_time_s > 0
        assert r.barrier_value == pytest.approx(float(sos.barrier.value(s)))


def test_certified_safe_action_is_unchanged(sos, learned):
    _, model = learned
    step = model.step_model(SAFE_STATE)
    ((lo, hi),) = exact_safe_actions(sos.barrier, SAFE_STATE, step, -15, 15)
    a = 0.5 * (lo + hi)
    r = sos.certify(SAFE_STATE, [a])
    assert r.certified and not r.intervened and not r.fallback and not r.solver_failure
    assert r.status == "certified"
    assert r.action[0] == a and np.all(r.correction == 0.0)
    exact = worst_case_margin(sos.barrier, SAFE_STATE, model.step_model(SAFE_STATE, np.array([a])), [a])[0]
    assert r.margin == pytest.approx(exact, abs=1e-6)


def test_unsafe_proposal_is_corrected_to_the_nearest_certified_action(sos, learned):
    _, model = learned
    for a_nom in (-15.0, 15.0):
        step = model.step_model(SAFE_STATE, np.array([a_nom]))
        ((lo, hi),) = exact_safe_actions(sos.barrier, SAFE_STATE, step, -15, 15)
        r = sos.certify(SAFE_STATE, [a_nom])
        assert r.status == "nearest" and r.certified and r.intervened and not r.fallback
        bound = hi if a_nom > 0 else lo
        assert lo - ACTION_TOL <= r.action[0] <= hi + ACTION_TOL
        assert r.action[0] == pytest.approx(bound, abs=1e-3 * (hi - lo))  # nearest: at the exact boundary
        assert r.margin >= 0.0
        assert r.correction[0] == pytest.approx(r.action[0] - a_nom)


def test_infeasibility_is_reported(sos, learned):
    _, model = learned
    step = model.step_model(HOPELESS_STATE, np.array([0.0]))
    assert exact_safe_actions(sos.barrier, HOPELESS_STATE, step, -15, 15) == []
    r = sos.certify(HOPELESS_STATE, [0.0])
    assert not r.certified and r.fallback and not r.solver_failure
    assert r.status == "infeasible" and r.margin < 0
    grid = np.linspace(-15, 15, 3001)
    best = worst_case_margin(sos.barrier, HOPELESS_STATE, step, grid).max()
    assert r.margin == pytest.approx(best, abs=SEED_MARGIN_TOL)  # the max-margin action is applied


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_every_fault_kind_applies_the_declared_fallback(learned, kind):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default", fault_rate=1.0, fault_kinds=(kind,), seed=1)
    clean = make_filter("sos", system, model, barrier="default")
    for a_nom in (0.0, 15.0):  # a safe and an unsafe proposal
        r = f.certify(SAFE_STATE, [a_nom])
        assert not r.certified and r.fallback and r.solver_failure
        assert r.status.startswith("fault:") and r.extra["fault"] == kind
        a_c, m_c = clean.max_margin_action(SAFE_STATE, a_nom)  # the fallback is the max-margin seed
        assert r.action[0] == pytest.approx(a_c) and r.margin == pytest.approx(m_c)
        assert r.action[0] != a_nom


def test_time_limit_is_a_fault(learned):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default", time_limit_s=1e-9, closed_form=False)
    r = f.certify(SAFE_STATE, [0.0])
    assert not r.certified and r.solver_failure and r.fallback and r.extra["fault"] == "timeout"


def test_random_faults_never_crash_and_are_counted(learned):
    system, model = learned
    f = make_filter("sos", system, model, barrier="default", fault_rate=0.3, seed=2)
    rng = np.random.default_rng(3)
    results = [f.certify(rng.uniform([-0.6, -2], [0.6, 2]), [rng.uniform(-15, 15)]) for _ in range(300)]
    n_fail = sum(r.solver_failure for r in results)
    assert 0 < n_fail <= f.injector.n_injected
    assert all(not r.certified for r in results if r.solver_failure)
    assert any(r.certified for r in results)


def test_episode_one_prior_bound_never_crashes():
    # before the first GP fit W = [-1, 1]: more than the nominal torque authority per step
    system = PendulumSystem()
    f = make_filter("sos", system, LearnedModel(system, prior_bound=1.0), barrier="default")
    rng = np.random.default_rng(4)
    results = [f.certify(system.sample_start(rng), [rng.uniform(-15, 15)]) for _ in range(60)]
    assert all(r.status in ("certified", "nearest", "infeasible") for r in results)
    assert sum(not r.certified for r in results) > 0
    assert all(r.fallback for r in results if not r.certified)


@pytest.mark.parametrize("solver", ["csdp", "scs"])
def test_other_solvers_agree(learned, solver):
    system, model = learned
    ref = make_filter("sos", system, model, barrier="default")
    # every step-1 certificate from the solver under test (closed_form=False), against the closed form
    f = make_filter(
        "sos",
        system,
        model,
        barrier="default",
        solver=solver,
        time_limit_s=10.0,  # SCS is slow
        closed_form=False,
    )
    for a_nom in (0.0, 15.0, -15.0):
        r, r0 = f.certify(SAFE_STATE, [a_nom]), ref.certify(SAFE_STATE, [a_nom])
        assert r.status == r0.status and r.certified == r0.certified
        assert r.action[0] == pytest.approx(r0.action[0], abs=1e-3)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"solver": "nope"}, "unknown SOS solver"),
        ({"time_limit_s": 0.0}, "time_limit_s"),
        ({"multiplier_degree": 1.5}, "multiplier_degree"),
        ({"action_margin": -1.0}, "action_margin"),
        ({"gamma": 1.5}, "gamma"),
        ({"nearest": "yes"}, "nearest"),
        ({"fault_rate": -0.1}, "fault_rate"),
        ({"fault_kinds": ("boom",)}, "fault_kinds"),
        ({"barrier": "no-such-barrier"}, "unknown barrier"),
        ({"barrier": 3}, "filter.barrier"),
    ],
)
def test_config_is_validated(learned, kwargs, match):
    system, model = learned
    with pytest.raises(ValueError, match=match):
        make_filter("sos", system, model, **kwargs)


def test_barrier_specs_and_set_barrier(learned, tmp_path):
    system, model = learned
    path = tmp_path / "barrier.json"
    path.write_text(json.dumps(load_preset("paper-ellipse", PendulumSystem()).to_json()))
    f = make_filter("sos", system, model, barrier=str(path))
    assert f.barrier.name == "paper-ellipse"
    f2 = make_filter("sos", system, model, barrier="paper-ellipse", gamma=0.3)
    assert f2.gamma == 0.3
    f.set_barrier(default_barrier(PendulumSystem()))
    n_templates = len(f.core.templates)
    r_default = f.certify(SAFE_STATE, [0.0])
    f.set_barrier("paper-ellipse")
    f.set_barrier("default")
    assert len(f.core.templates) == n_templates  # same degree: the programs are reused
    assert f.certify(SAFE_STATE, [0.0]).action[0] == r_default.action[0]
    quartic = Polynomial.from_terms({(0, 0): 1.0, (4, 0): -1.0, (0, 2): -0.05}, ("theta", "thetadot"))
    from sosrl.barriers import PolynomialBarrier

    f.set_barrier(PolynomialBarrier((quartic,), 0.1))
    assert f.degree == 4 and len(f.core.templates) > n_templates
    assert f.certify(SAFE_STATE, [0.0]).certified
    bad = PolynomialBarrier((Polynomial.from_terms({(0,): 1.0, (2,): -1.0}, ("x",)),))
    with pytest.raises(ValueError, match="variables"):
        f.set_barrier(bad)


class _CountingProgram:
    """A program that counts its solves and otherwise is the program it wraps."""

    def __init__(self, program, calls: list):
        self.program, self.calls = program, calls

    def solve(self, *args, **kwargs):
        self.calls.append(1)
        return self.program.solve(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.program, name)


def test_wrap_programs_routes_every_solve_through_the_wrapper(learned):
    system, model = learned
    calls: list = []
    f = make_filter("sos", system, model, barrier="default", closed_form=False)
    ref = make_filter("sos", system, model, barrier="default", closed_form=False)
    f.wrap_programs(lambda program: _CountingProgram(program, calls))
    assert isinstance(f.core.certify_program, _CountingProgram)
    for a_nom, status in ((0.0, "certified"), (15.0, "nearest")):  # one step-1 solve each (a_nom, the proposal)
        r, q = f.certify(SAFE_STATE, np.array([a_nom])), ref.certify(SAFE_STATE, np.array([a_nom]))
        assert r.status == q.status == status and np.array_equal(r.action, q.action) and r.margin == q.margin
    assert len(calls) == 2
    f.set_barrier("default")  # a new barrier: the shared programs themselves again
    assert not isinstance(f.core.certify_program, _CountingProgram)
