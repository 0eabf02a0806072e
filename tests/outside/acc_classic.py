"""Adaptive cruise control (Ames et al., CDC 2014) written against the full system contract, outside the package.

A follower car of mass m drives behind a lead car at constant speed v0: state `[v, z]` (speed m/s, headway m), the
force `u` in newtons, |u| <= 0.3 m g:

    v+ = v + dt (u - (f0 + f1 v + f2 v^2)) / m,    z+ = z + dt (v0 - v)

Safe set: the time headway `z - 1.8 v >= 0`. The nominal model has another mass and rolling resistance; the mismatch
enters the speed row. This file spells out every member of the contract, as a user's file does before the derived
defaults; the tests drive it through the CLI, the pool, Ray and `make_safe_env` from outside the package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import sosrl
from sosrl.polynomial import Polynomial
from sosrl.systems import ControlAffineSystem, EpisodeMetric, NominalPolynomial, PhaseProjection

NAMES = ("v", "z")
G_ACCEL = 9.81


@dataclass(frozen=True)
class AccParams:
    dt: float = 0.1
    episode_steps: int = 60
    mass: float = 1650.0
    f0: float = 0.1
    f1: float = 5.0
    f2: float = 0.25
    nominal_mass: float = 1500.0
    nominal_f1: float = 4.0
    lead_speed: float = 13.89
    desired_speed: float = 24.0
    headway_s: float = 1.8
    force_fraction: float = 0.3  # |u| <= force_fraction m g
    action_scale: float = 1.0  # the action's unit: 1 N (1000: kN)


@sosrl.register_system("acc-classic", "acc/AccClassic-v0")
class AccClassic(ControlAffineSystem):
    """Adaptive cruise control in SI units (see the module docstring)."""

    params_class = AccParams
    state_names = NAMES
    state_scale = (10.0, 50.0)

    @property
    def u_max(self) -> float:
        p = self.params
        return p.force_fraction * p.mass * G_ACCEL / p.action_scale

    @property
    def action_low(self):
        return np.array([-self.u_max])

    @property
    def action_high(self):
        return np.array([self.u_max])

    def _force(self, action) -> float:
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -self.u_max, self.u_max))
        return a * self.params.action_scale

    def true_step(self, state, action):
        p = self.params
        v, z = float(state[0]), float(state[1])
        drag = p.f0 + p.f1 * v + p.f2 * v * v
        return np.array([v + p.dt * (self._force(action) - drag) / p.mass, z + p.dt * (p.lead_speed - v)])

    def nominal_affine(self, state):
        p = self.params
        v, z = float(state[0]), float(state[1])
        drag = p.f0 + p.nominal_f1 * v + p.f2 * v * v
        c = np.array([v - p.dt * drag / p.nominal_mass, z + p.dt * (p.lead_speed - v)])
        return c, np.array([[p.dt * p.action_scale / p.nominal_mass], [0.0]])

    @property
    def uncertainty_directions(self):
        return np.array([[1.0], [0.0]])

    def polynomial_nominal(self, degree=None, box_lo=None, box_hi=None):
        p = self.params
        lo, hi = self.model_box
        k = p.dt / p.nominal_mass
        F = (
            Polynomial.from_terms({(0, 0): -k * p.f0, (1, 0): 1.0 - k * p.nominal_f1, (2, 0): -k * p.f2}, NAMES),
            Polynomial.from_terms({(0, 0): p.dt * p.lead_speed, (1, 0): -p.dt, (0, 1): 1.0}, NAMES),
        )
        G = ((Polynomial.from_terms({(0, 0): k * p.action_scale}, NAMES),), (Polynomial.from_terms({}, NAMES),))
        return NominalPolynomial(F, G, np.zeros(1), lo if box_lo is None else box_lo, hi if box_hi is None else box_hi)

    @property
    def model_box(self):
        return np.array([0.0, 0.0]), np.array([40.0, 150.0])

    @property
    def constraints(self):
        return [Polynomial.from_terms({(0, 1): 1.0, (1, 0): -self.params.headway_s}, NAMES)]

    def is_unsafe(self, state):
        return bool(float(state[1]) - self.params.headway_s * float(state[0]) < 0.0)

    def sample_start(self, rng):
        return np.array([rng.uniform(18.0, 22.0), rng.uniform(60.0, 90.0)])

    @property
    def start_box(self):
        return np.array([18.0, 60.0]), np.array([22.0, 90.0])

    def reward(self, state, action):
        u = self._force(action) / (self.u_max * self.params.action_scale)
        return -(((float(state[0]) - self.params.desired_speed) / 10.0) ** 2) - 0.01 * u * u

    def observation(self, state):
        return np.array([state[0] / 10.0, state[1] / 50.0], np.float32)

    @property
    def observation_bounds(self):
        return np.array([-10.0, -10.0]), np.array([10.0, 10.0])

    @property
    def episode_metrics(self):
        return (EpisodeMetric("min_headway", "min z - 1.8 v per episode (m)", "min", 0.0),)

    def episode_metric_values(self, next_states):
        S = np.asarray(next_states)
        return {"min_headway": float(np.min(S[:, 1] - self.params.headway_s * S[:, 0]))}

    @property
    def phase_projection(self):
        return PhaseProjection((0, 1), ("v (m/s)", "z (m)"), ((0.0, 40.0), (0.0, 150.0)))

    def default_qp_halfplanes(self):
        return np.array([[self.params.headway_s, -1.0]])

    def default_qp_offsets(self):
        return np.zeros(1)

    def barrier_presets(self):
        h = self.constraints[0]
        return {"default": {"name": "acc-headway", "gamma": 0.2, "polynomials": [h.to_json()]}}
