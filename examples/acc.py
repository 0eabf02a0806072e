"""Adaptive cruise control (Ames et al., CDC 2014) as an outside system: the tutorial of docs/own-system.md.

A follower car behind a lead car at constant speed: state `[v, z]` (speed m/s, gap m), force `u` in newtons,
`|u| <= 0.3 m g`; `v+ = v + dt (u - f0 - f1 v - f2 v^2) / m`, `z+ = z + dt (v_lead - v)`; safe: `z - 1.8 v >= 0`.
The nominal model's mass and rolling resistance are wrong; the parameter box below contains the truth.

    sosrl check-system acc:acc                                  # from this folder
    sosrl train --system acc:acc --algo ddpg-sosp --episodes 20 --out runs/acc
"""

from dataclasses import dataclass

import numpy as np

import sosrl
from sosrl.polynomial import Polynomial
from sosrl.systems import ControlAffineSystem, NominalPolynomial, ResidualBounds

NAMES = ("v", "z")


@dataclass(frozen=True)
class AccParams:
    dt: float = 0.1
    episode_steps: int = 100
    mass: float = 1650.0  # the true plant
    f1: float = 5.0
    nominal_mass: float = 1500.0  # what the model believes
    nominal_f1: float = 4.0
    mass_range: tuple = (1400.0, 1900.0)  # the stated parameter box, containing both
    f1_range: tuple = (3.0, 6.0)
    f0: float = 0.1
    f2: float = 0.25
    lead_speed: float = 13.89
    desired_speed: float = 24.0
    headway_s: float = 1.8


@sosrl.register_system("acc", "acc/Acc-v0")
class Acc(ControlAffineSystem):
    params_class = AccParams
    state_names = NAMES
    uncertainty_directions = np.array([[1.0], [0.0]])  # the unknown term enters the speed row

    @property
    def action_box(self):
        u_max = 0.3 * self.params.mass_range[0] * 9.81
        return np.array([-u_max]), np.array([u_max])

    def _step(self, state, action, mass, f1):
        p, (v, z) = self.params, (float(state[0]), float(state[1]))
        u = float(np.clip(np.asarray(action, float).reshape(-1)[0], *(b[0] for b in self.action_box)))
        return np.array([v + p.dt * (u - p.f0 - f1 * v - p.f2 * v * v) / mass, z + p.dt * (p.lead_speed - v)])

    def true_step(self, state, action):
        return self._step(state, action, self.params.mass, self.params.f1)

    def polynomial_nominal(self, degree=None, box_lo=None, box_hi=None):
        p, (lo, hi) = self.params, self.model_box
        k = p.dt / p.nominal_mass
        speed = {(0, 0): -k * p.f0, (1, 0): 1.0 - k * p.nominal_f1, (2, 0): -k * p.f2}
        F = (
            Polynomial.from_terms(speed, NAMES),
            Polynomial.from_terms({(0, 0): p.dt * p.lead_speed, (1, 0): -p.dt, (0, 1): 1.0}, NAMES),
        )
        G = ((Polynomial.from_terms({(0, 0): k}, NAMES),), (Polynomial.from_terms({}, NAMES),))
        return NominalPolynomial(F, G, np.zeros(1), lo if box_lo is None else box_lo, hi if box_hi is None else box_hi)

    def residual_prior(self, states):
        """d = dt ((u - drag(f1)) / m - (u - drag_nominal) / m_nominal) over the box: interval arithmetic in 1/m and f1."""
        p, v = self.params, np.atleast_2d(states)[:, 0]
        inv = 1.0 / np.array(p.mass_range[::-1])  # [1/m_max, 1/m_min]
        drag = p.f0 + np.outer(v, p.f1_range) + p.f2 * v[:, None] ** 2  # (N, 2): the smallest and largest drag
        corners = -drag[:, :, None] * inv[None, None, :]  # -drag / m at the box's four corners
        lo0, hi0 = corners.min(axis=(1, 2)), corners.max(axis=(1, 2))
        nom0 = -(p.f0 + p.nominal_f1 * v + p.f2 * v * v) / p.nominal_mass
        mean0, radius0 = p.dt * (0.5 * (lo0 + hi0) - nom0), p.dt * 0.5 * (hi0 - lo0)
        mean1 = np.full((len(v), 1), p.dt * (inv.mean() - 1.0 / p.nominal_mass))
        return ResidualBounds(mean0, mean1, radius0, np.full((len(v), 1), p.dt * 0.5 * (inv[1] - inv[0])))

    @property
    def model_box(self):
        return np.array([0.0, 0.0]), np.array([40.0, 150.0])

    @property
    def constraints(self):
        return [Polynomial.from_terms({(0, 1): 1.0, (1, 0): -self.params.headway_s}, NAMES)]

    @property
    def start_box(self):
        return np.array([18.0, 60.0]), np.array([22.0, 90.0])

    def reward(self, state, action):
        u = float(np.asarray(action).reshape(-1)[0]) / self.action_box[1][0]
        return -(((float(state[0]) - self.params.desired_speed) / 10.0) ** 2) - 0.01 * min(u * u, 1.0)
