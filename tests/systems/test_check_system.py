"""`sosrl check-system`: every built-in system passes its own contract checks, and each check catches the defect it
is for (a system broken on purpose in one member at a time)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sosrl.cli import main
from sosrl.systems import SYSTEMS, PendulumSystem, make_system
from sosrl.systems.check import check_system


def _verdicts(system, n=60):
    return {line.name: line.passed for line in check_system(system, n=n, seed=1)}


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_every_registered_system_passes(name):
    """The built-ins, the toy and the tutorial (registered by conftest.py)."""
    verdicts = _verdicts(make_system(name))
    assert False not in verdicts.values(), verdicts
    # the cart-pole's plant integrates 40 sub-steps per control step: not affine in the action, told, not failed
    assert verdicts["true step affine in the action"] is (None if name == "cartpole" else True)
    assert verdicts["start box inside the constraint set"]


class _Quadratic(PendulumSystem):
    def true_step(self, state, action):  # a torque that acts with its square, beyond what the prior allows
        s = super().true_step(state, action)
        return s + np.array([0.0, 0.5 * float(np.asarray(action).reshape(-1)[0]) ** 2])


class _WrongFlag(PendulumSystem):
    def is_unsafe(self, state):  # a limit of 0.9 where the constraint polynomial says 1
        return bool(abs(state[0]) > 0.9)


class _WrongPrior(PendulumSystem):
    def residual_prior(self, states):
        pr = super().residual_prior(states)
        return dataclasses.replace(pr, radius0=0.1 * pr.radius0, radius1=0.1 * pr.radius1)


class _WrongNominal(PendulumSystem):
    def nominal_affine(self, state):  # c off by 0.01 rad in the angle row, which no uncertainty direction reaches
        c, B = super().nominal_affine(state)
        return c + np.array([0.01, 0.0]), B


class _StartsOutside(PendulumSystem):
    @property
    def start_box(self):
        return np.array([-1.2, -1.0]), np.array([1.2, 1.0])


@pytest.mark.parametrize(
    ("cls", "failing"),
    [
        (_Quadratic, "prior interval contains the true unknown term"),
        (_WrongFlag, "is_unsafe agrees with the constraint polynomials"),
        (_WrongPrior, "prior interval contains the true unknown term"),
        (_WrongNominal, "nominal polynomial model against nominal_affine"),
        (_StartsOutside, "start box inside the constraint set"),
    ],
)
def test_each_check_catches_its_defect(cls, failing):
    verdicts = _verdicts(cls())
    assert verdicts["true step affine in the action"] is (None if cls is _Quadratic else True)
    assert verdicts[failing] is False
    assert [name for name, ok in verdicts.items() if ok is False] == [failing]  # and only that one


def test_the_command_prints_a_line_per_check_and_refuses_bad_input(capsys, monkeypatch):
    assert main(["check-system", "pendulum", "--n", "40"]) == 0
    out = capsys.readouterr().out
    assert "PASS  true step affine in the action" in out and "6 of 6 checks passed or skipped" in out
    assert main(["check-system", "pendulum", "--n", "40", "--set", "env.theta0_bound=1.2"]) == 2  # a bad parameter
    assert "env.theta0_bound (1.2) must be below env.theta_limit" in capsys.readouterr().err
    assert main(["check-system", "nope"]) == 2
    assert "unknown system 'nope'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="n must be a positive number of samples, got 0"):
        check_system(PendulumSystem(), n=0)
