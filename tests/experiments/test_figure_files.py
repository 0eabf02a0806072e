"""The figures' input files (sosrl.formats.figures): exact round trips, clear errors, and the phase portrait's data
against the barrier, the constraint and the QP polytope evaluated independently."""

from __future__ import annotations

import numpy as np
import pytest

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.experiments.figure_data import system_figure_inputs
from sosrl.experiments.phase_data import GRID, phase_data
from sosrl.formats.figures import FigureInputs, PhaseData, StepSignals
from sosrl.polynomial import quadratic_form
from sosrl.systems import CarFollowingSystem, PendulumSystem

#: a polynomial evaluated on the whole grid and at one state agree to rounding (summation order)
EVAL_TOL = 1e-12
#: theta^2 + 0.1 thetadot^2 <= 1: an ellipse inside the pendulum's plot limits, with no backup controller
ELLIPSE = PolynomialBarrier((quadratic_form(np.diag([1.0, 0.1]), ("theta", "thetadot")),), name="ellipse")


def test_figure_inputs_round_trip_exactly(tmp_path):
    inputs = system_figure_inputs(CarFollowingSystem())
    inputs = FigureInputs(**{**vars(inputs), "runs": {"ddpg": ((0, "runs/ddpg/seed_0"),)}, "phase_notes": ("x",)})
    inputs.save(tmp_path)
    assert FigureInputs.load(tmp_path) == inputs
    pend = system_figure_inputs(PendulumSystem())
    assert pend.published and pend.trace_state == ("theta", "theta (rad)", 1.0) and pend.action_label == "torque"
    assert [f.name for f in pend.episode_figures] == ["max_theta", "max_thetadot", "return"]
    assert not inputs.published and inputs.trace_state is None and inputs.label("ddpg-qp") == "DDPG-QP"


def test_phase_data_is_the_barrier_the_constraint_and_the_polytope_on_the_grid(tmp_path):
    system = PendulumSystem()
    data = phase_data(system, barriers=[ELLIPSE], labels=["C"], title="t")
    (xlo, xhi), (ylo, yhi) = system.phase_projection.limits
    assert (len(data.x), len(data.y)) == GRID and (data.x[0], data.x[-1], data.y[0], data.y[-1]) == (xlo, xhi, ylo, yhi)
    assert data.kernel is None and data.trajectories is None  # no kernel given, no backup controller stored
    (label, h), c = data.barriers[0], data.constraints[0]
    assert label == "C" and h.shape == (GRID[1], GRID[0])
    for i, j in ((0, 0), (400, 250), (123, 456), (800, 500)):
        s = np.array([data.x[j], data.y[i]])
        assert h[i, j] == pytest.approx(ELLIPSE.value(s[None])[0], rel=EVAL_TOL, abs=EVAL_TOL)
        assert c[i, j] == pytest.approx(1.0 - s[0] ** 2, rel=EVAL_TOL, abs=EVAL_TOL)  # the constraint |theta| <= 1
        assert data.qp[i, j] == pytest.approx(1.0 - abs(s[0]) - 0.05 * abs(s[1]), abs=EVAL_TOL)  # the diamond
    path = data.save(tmp_path / "phase.npz")
    back = PhaseData.load(path)
    assert back.title == "t" and back.labels == data.labels and back.kernel is None and back.trajectories is None
    assert back.barriers[0][0] == "C" and np.array_equal(back.barriers[0][1], h)
    assert np.array_equal(back.qp, data.qp) and np.array_equal(back.constraints[0], c)
    (tmp_path / "bad.npz").write_bytes(b"nothing")
    with pytest.raises(ValueError, match=r"bad\.npz is not a phase-portrait file"):
        PhaseData.load(tmp_path / "bad.npz")


def test_step_signals_round_trip_and_name_what_is_missing(tmp_path):
    signals = StepSignals({"runs/ddpg/seed_0": {1.0: {"min_gap": np.array([3.0, 2.5])}, 2.0: {"min_gap": np.ones(1)}}})
    back = StepSignals.load(signals.save(tmp_path / "s.npz"))
    assert np.array_equal(back.of("runs/ddpg/seed_0", 1.0)["min_gap"], [3.0, 2.5])
    assert list(back.runs["runs/ddpg/seed_0"]) == [1.0, 2.0]
    with pytest.raises(KeyError, match="no step metrics of runs/ddpg/seed_0 episode 3"):
        back.of("runs/ddpg/seed_0", 3.0)
