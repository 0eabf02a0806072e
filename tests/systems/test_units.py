"""Units-free filters: one system written with its action in newtons, in kilonewtons and scaled to [-1, 1] gets the
same applied actions up to that scale from the QP and the SOS filter, and the QP applies the max-margin action of the
box when no action meets every condition (a system file outside the package, tests/outside/acc_classic.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from sosrl.filters import make_filter
from sosrl.models import LearnedModel
from sosrl.systems.registry import system_spec

OUTSIDE = Path(__file__).parents[1] / "outside"
#: the same decision in two units: actions equal up to the scale, to rounding of a few operations on numbers of
#: the box's size
SCALE_RTOL = 1e-9
N_STATES = 60


@pytest.fixture(scope="module")
def acc_class():
    if str(OUTSIDE) not in sys.path:
        sys.path.append(str(OUTSIDE))
    return system_spec("acc_classic:acc-classic").cls


def _systems(acc_class):
    newton = acc_class({"action_scale": 1.0})
    u_max = newton.u_max
    return {
        "N": (newton, 1.0),
        "kN": (acc_class({"action_scale": 1000.0}), 1000.0),
        "[-1, 1]": (acc_class({"action_scale": u_max}), u_max),
    }


def _cases(system, n=N_STATES, seed=0):
    rng = np.random.default_rng(seed)
    S = np.stack([rng.uniform(12.0, 30.0, n), rng.uniform(0.0, 30.0, n)], axis=1)
    S[:, 1] += system.params.headway_s * S[:, 0]  # inside the headway constraint, within 30 m of its boundary
    A = rng.uniform(-1.2, 1.2, (n, 1))  # proposals as fractions of the box (some outside it)
    return S, A


@pytest.mark.parametrize("kind", ["qp", "sos"])
def test_the_same_decisions_in_newtons_kilonewtons_and_the_unit_box(acc_class, kind):
    systems = _systems(acc_class)
    S, A = _cases(systems["N"][0])
    results = {}
    for unit, (system, scale) in systems.items():
        flt = make_filter(kind, system, LearnedModel(system, prior_bound=0.05))
        u_max = system.u_max
        results[unit] = [flt.certify(s, a * u_max) for s, a in zip(S, A, strict=True)]
        assert system.u_max * scale == pytest.approx(systems["N"][0].u_max, rel=1e-12)
    ref = results["N"]
    n_corrected = sum(r.intervened for r in ref)
    assert 0 < n_corrected < len(ref)  # the cases exercise both decisions
    for unit in ("kN", "[-1, 1]"):
        scale = systems[unit][1]
        for r0, r in zip(ref, results[unit], strict=True):
            assert (r.certified, r.intervened, r.status) == (r0.certified, r0.intervened, r0.status)
            np.testing.assert_allclose(r.action * scale, r0.action, rtol=SCALE_RTOL, atol=SCALE_RTOL * 5000)


def test_the_qp_applies_the_max_margin_action_when_no_action_is_safe(acc_class):
    """At 30 m/s with 0.5 m of headway left no braking force keeps the condition: the box's max-margin action
    (full braking here), checked against a dense grid of the box, for the newton and the unit-box system."""
    for system, _scale in _systems(acc_class).values():
        flt = make_filter("qp", system, LearnedModel(system, prior_bound=0.05))
        s = np.array([30.0, system.params.headway_s * 30.0 + 0.5])
        r = flt.certify(s, np.array([system.u_max]))  # full throttle proposed
        assert not r.certified and r.status == "slack" and r.slack > 0
        alpha, beta = flt.constraints_at(s)
        grid = np.linspace(-system.u_max, system.u_max, 20001)
        margins = np.min(beta[None, :] - grid[:, None] * np.atleast_2d(alpha).reshape(1, -1), axis=1)
        assert float(np.min(beta - alpha * r.action[0])) == pytest.approx(margins.max(), abs=1e-9)
        assert r.action[0] == pytest.approx(-system.u_max, rel=1e-12)  # here: full braking


@pytest.mark.parametrize("scale", [1.0, 1000.0])
def test_the_compensator_bound_is_the_action_box_in_any_units(acc_class, scale):
    """`compensator.max_output` unset: the action box's half-width of the run's own system (newtons or kilonewtons);
    the cart-pole keeps the bound its results were measured with; a given value is taken as it is."""
    from sosrl.experiments.config import make_config
    from sosrl.experiments.runner import build

    cfg = make_config(
        "ddpg-qp", overrides={"env_id": "acc_classic:acc-classic", "env.action_scale": scale, "model.prior_bound": 0.05}
    )
    _env, system, _model, _flt, comp, _layer, _vec = build(cfg)
    assert comp.max_output.tolist() == [system.u_max]  # u_max: 0.3 m g in the file's unit
    assert system.u_max == pytest.approx(0.3 * 1650.0 * 9.81 / scale, rel=1e-9)
    cart = build(make_config("ddpg-qp", overrides={"env_id": "cartpole"}))[4]
    assert cart.max_output == 15.0
    given = build(make_config("ddpg-qp", overrides={"env_id": "pendulum", "compensator.max_output": 2.5}))[4]
    assert given.max_output == 2.5
