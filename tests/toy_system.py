"""A toy system for the tests: a double integrator in one file, registered as `toy-double-integrator`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import sosrl
from sosrl.control import dlqr
from sosrl.polynomial import Polynomial, quadratic_form
from sosrl.systems import ControlAffineSystem, EpisodeMetric, NominalPolynomial, PhaseProjection

DT = 0.1
TRUE_GAIN, NOMINAL_GAIN = 1.0, 0.8  # the model mismatch the GP learns: d = (1.0 - 0.8) a dt


def _lqr_ellipse():
    """1 - s^T P s / r: the LQR ellipse of the double integrator, small enough that |K s| <= 0.5 on it."""
    A, B = np.array([[1.0, DT], [0.0, 1.0]]), np.array([[DT * DT], [DT]])
    K, P = dlqr(A, B, np.diag([1.0, 0.1]), np.array([[0.1]]))
    r = 0.25 / (K @ np.linalg.inv(P) @ K.T).item()
    return quadratic_form(P / r, ("x", "v"))


@dataclass(frozen=True)
class ToyParams:
    x_limit: float = 1.0
    max_accel: float = 1.0
    start_bound: float = 0.05
    episode_steps: int = 40


@sosrl.register_system("toy-double-integrator", "sosrl/ToyDoubleIntegrator-v0")
class ToyDoubleIntegrator(ControlAffineSystem):
    """x+ = x + dt v+, v+ = v + dt g a (true g = 1, nominal 0.8), |x| <= 1, |a| <= 1."""

    params_class = ToyParams
    state_names = ("x", "v")
    state_scale = (1.0, 1.0)

    @property
    def action_low(self):
        return np.array([-self.params.max_accel])

    @property
    def action_high(self):
        return np.array([self.params.max_accel])

    def _step(self, state, action, gain):
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -self.params.max_accel, self.params.max_accel))
        v1 = float(state[1]) + DT * gain * a
        return np.array([float(state[0]) + DT * v1, v1])

    def true_step(self, state, action):
        return self._step(state, action, TRUE_GAIN)

    def nominal_affine(self, state):
        c = np.array([state[0] + DT * state[1], state[1]])
        return c, np.array([[DT * DT * NOMINAL_GAIN], [DT * NOMINAL_GAIN]])

    @property
    def uncertainty_directions(self):
        return np.array([[DT], [1.0]])

    def polynomial_nominal(self, degree=None, box_lo=None, box_hi=None):
        lo, hi = self.model_box
        F = (
            Polynomial.from_terms({(1, 0): 1.0, (0, 1): DT}, self.state_names),
            Polynomial.from_terms({(0, 1): 1.0}, self.state_names),
        )
        G = (
            (Polynomial.from_terms({(0, 0): DT * DT * NOMINAL_GAIN}, self.state_names),),
            (Polynomial.from_terms({(0, 0): DT * NOMINAL_GAIN}, self.state_names),),
        )
        return NominalPolynomial(F, G, np.zeros(1), lo if box_lo is None else box_lo, hi if box_hi is None else box_hi)

    @property
    def model_box(self):
        return np.array([-1.0, -2.0]), np.array([1.0, 2.0])

    @property
    def constraints(self):
        return [Polynomial.from_terms({(0, 0): self.params.x_limit**2, (2, 0): -1.0}, self.state_names)]

    def is_unsafe(self, state):
        return bool(abs(state[0]) > self.params.x_limit)

    def sample_start(self, rng):
        b = self.params.start_bound
        return rng.uniform(-b, b, size=2)

    @property
    def start_box(self):
        b = self.params.start_bound
        return np.array([-b, -b]), np.array([b, b])

    def reward(self, state, action):
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -1.0, 1.0))
        return -(float(state[0]) ** 2 + 0.1 * float(state[1]) ** 2 + 0.01 * a * a)

    def observation(self, state):
        return np.asarray(state, np.float32)

    @property
    def observation_bounds(self):
        return np.array([-10.0, -10.0]), np.array([10.0, 10.0])

    @property
    def episode_metrics(self):
        return (EpisodeMetric("max_abs_x", "max |x| per episode", "max", self.params.x_limit),)

    def episode_metric_values(self, next_states):
        return {"max_abs_x": float(np.max(np.abs(np.asarray(next_states)[:, 0])))}

    @property
    def phase_projection(self):
        return PhaseProjection((0, 1), ("x", "v"), ((-1.2, 1.2), (-2.0, 2.0)))

    def default_qp_halfplanes(self):
        return np.array([[1.0, 0.3], [1.0, -0.3], [-1.0, 0.3], [-1.0, -0.3]])

    def barrier_presets(self):
        return {"default": {"name": "toy-lqr-ellipse", "gamma": 0.1, "polynomials": [_lqr_ellipse().to_json()]}}
