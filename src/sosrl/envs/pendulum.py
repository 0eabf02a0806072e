"""The paper's swing-up pendulum with model mismatch (Huang, Li, Han 2022, Sec. V; Cheng et al. 2019).

## Dynamics (Gymnasium `Pendulum-v1`, semi-implicit Euler, theta = 0 upright)

    u      = clip(a, -max_torque, max_torque)
    w'     = clip(w + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, -max_speed, max_speed)
    theta' = theta + w' dt

| | true plant | nominal model (every filter) |
|---|---|---|
| mass m, length l | 1, 1 | 1.4, 1.4 |
| `3 g / (2 l)` | 15 | 10.714 |
| `3 / (m l^2)` | 3 | 1.0933 |

g = 10, dt = 0.05, max_torque = 15, max_speed = 60. The unknown term `d` enters the angular-rate row
(the paper's eq. 22); the angle row follows from `theta' = theta + w' dt`, so `e = [dt, 1]`.

## Observation, reward, episodes
Observation `[cos theta, sin theta, thetadot]`; reward `-(wrap(theta)^2 + 0.1 thetadot^2 + 0.001 u^2)` on
the pre-step state; 200 steps per episode (truncation). Start: theta0 ~ U[-0.8, 0.8],
thetadot0 ~ U[-1, 1]. Safety: `|wrap(theta)| <= theta_limit` (= 1); `info["unsafe"]` flags a violation.
`env.unwrapped.state` is the true `[theta, thetadot]`.

## Version history
* v0: first version.

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/SafePendulum-v0")
>>> obs, info = env.reset(seed=0)
>>> bool(abs(info["state"][0]) <= 0.8)
True
"""
from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sosrl.control import SaturatedLinearPolicy, dlqr
from sosrl.envs.base import ControlAffineSystem
from sosrl.polynomial import Polynomial


def wrap_angle(theta):
    """Map an angle to [-pi, pi)."""
    return ((np.asarray(theta) + np.pi) % (2 * np.pi)) - np.pi


@dataclass(frozen=True)
class PendulumParams:
    """Physical, nominal and task parameters (all configurable)."""

    gravity: float = 10.0
    mass: float = 1.0
    length: float = 1.0
    dt: float = 0.05
    max_torque: float = 15.0
    max_speed: float = 60.0
    nominal_mass: float = 1.4
    nominal_length: float = 1.4
    theta_limit: float = 1.0
    theta0_bound: float = 0.8
    thetadot0_bound: float = 1.0
    episode_steps: int = 200

    def __post_init__(self) -> None:
        for name in ("gravity", "mass", "length", "dt", "max_torque", "max_speed", "nominal_mass",
                     "nominal_length", "theta_limit"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"env.{name} must be a positive finite number, got {v!r}")
        for name in ("theta0_bound", "thetadot0_bound"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"env.{name} must be >= 0, got {v!r}")
        if self.theta0_bound >= self.theta_limit:
            raise ValueError(
                f"env.theta0_bound ({self.theta0_bound}) must be below env.theta_limit ({self.theta_limit}):"
                " the start box must lie inside the safe set")
        if int(self.episode_steps) != self.episode_steps or self.episode_steps < 1:
            raise ValueError(f"env.episode_steps must be a positive integer, got {self.episode_steps!r}")

    @property
    def true_gain_sin(self) -> float:
        return 3.0 * self.gravity / (2.0 * self.length)

    @property
    def true_gain_u(self) -> float:
        return 3.0 / (self.mass * self.length**2)

    @property
    def nominal_gain_sin(self) -> float:
        return 3.0 * self.gravity / (2.0 * self.nominal_length)

    @property
    def nominal_gain_u(self) -> float:
        return 3.0 / (self.nominal_mass * self.nominal_length**2)


class PendulumSystem(ControlAffineSystem):
    """State `[theta, thetadot]`, action `[torque]`; see the module docstring for the equations."""

    state_names = ("theta", "thetadot")
    action_dim = 1
    state_scale = (1.0, 5.0)

    def __init__(self, params: PendulumParams | None = None):
        self.params = params or PendulumParams()

    @property
    def action_low(self) -> np.ndarray:
        return np.array([-self.params.max_torque])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.params.max_torque])

    def true_step(self, state, action):
        p = self.params
        th, thdot = float(state[0]), float(state[1])
        u = float(np.clip(np.asarray(action, float).reshape(-1)[0], -p.max_torque, p.max_torque))
        new_thdot = thdot + (p.true_gain_sin * np.sin(th) + p.true_gain_u * u) * p.dt
        new_thdot = float(np.clip(new_thdot, -p.max_speed, p.max_speed))
        return np.array([th + new_thdot * p.dt, new_thdot])

    def nominal_affine(self, state):
        p = self.params
        th, thdot = float(state[0]), float(state[1])
        w_free = thdot + p.nominal_gain_sin * np.sin(th) * p.dt
        c = np.array([th + w_free * p.dt, w_free])
        B = np.array([[p.nominal_gain_u * p.dt * p.dt], [p.nominal_gain_u * p.dt]])
        return c, B

    @property
    def disturbance_direction(self):
        return np.array([self.params.dt, 1.0])

    def disturbance_target(self, state, action, next_state) -> float:
        # The rate row alone defines d (the angle row is theta + dt * w' exactly).
        c, B = self.nominal_affine(state)
        a = float(np.clip(np.asarray(action, float).reshape(-1)[0], -self.params.max_torque, self.params.max_torque))
        return float(next_state[1] - (c[1] + B[1, 0] * a))

    @property
    def constraints(self):
        lim = self.params.theta_limit
        return [Polynomial.from_terms({(0, 0): lim**2, (2, 0): -1.0}, self.state_names)]

    def is_unsafe(self, state) -> bool:
        return bool(abs(wrap_angle(state[0])) > self.params.theta_limit)

    def sample_start(self, rng):
        p = self.params
        return np.array([rng.uniform(-p.theta0_bound, p.theta0_bound),
                         rng.uniform(-p.thetadot0_bound, p.thetadot0_bound)])

    @property
    def start_box(self):
        p = self.params
        return np.array([-p.theta0_bound, -p.thetadot0_bound]), np.array([p.theta0_bound, p.thetadot0_bound])

    def polynomial_nominal(self, cheb_degree: int = 7, cheb_box: float = 3.0):
        """Nominal model with sin replaced by its Chebyshev interpolant on [-cheb_box, cheb_box].

        Returns (F, G, remainder): polynomial F (2,), G (2, 1), and the bound on the error along `e`
        (rate row: dt * 3g/(2l) * xi; the angle row follows exactly through theta' = theta + dt w').
        """
        from sosrl.models.chebyshev import ChebyshevModel

        p = self.params
        cheb = ChebyshevModel(np.sin, -cheb_box, cheb_box, degree=cheb_degree)
        pc = cheb.power_coefficients
        k = p.nominal_gain_sin * p.dt
        rate = {(0, 1): 1.0}
        for j, cj in enumerate(pc):
            if abs(cj) > 1e-14:
                rate[(j, 0)] = rate.get((j, 0), 0.0) + k * cj
        angle = {(1, 0): 1.0}
        for key, v in rate.items():
            angle[key] = angle.get(key, 0.0) + p.dt * v
        F = (Polynomial.from_terms(angle, self.state_names), Polynomial.from_terms(rate, self.state_names))
        gu = p.nominal_gain_u
        G = ((Polynomial.from_terms({(0, 0): gu * p.dt * p.dt}, self.state_names),),
             (Polynomial.from_terms({(0, 0): gu * p.dt}, self.state_names),))
        return F, G, k * cheb.remainder_bound

    #: the reward's weights: reward = -(wrap(theta)^2 + 0.1 thetadot^2 + 0.001 u^2) = -(x' Q x + u' R u)
    REWARD_Q = ((1.0, 0.0), (0.0, 0.1))
    REWARD_R = ((0.001,),)

    def linearization(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the true plant's step (the env's semi-implicit Euler) at the upright, `theta = w = u = 0`.

            w'     = w + (k_sin theta + k_u u) dt      (sin theta ~ theta; no clip is active there)
            theta' = theta + w' dt
        """
        p = self.params
        k_sin, k_u, dt = p.true_gain_sin, p.true_gain_u, p.dt
        A = np.array([[1.0 + k_sin * dt * dt, dt], [k_sin * dt, 1.0]])
        B = np.array([[k_u * dt * dt], [k_u * dt]])
        return A, B

    def reference_controller(self):
        """The saturated LQR law of the true plant: `u = clip(-K s, -max_torque, max_torque)`.

        K from the discrete Riccati equation on `linearization()` with the reward's own weights
        (REWARD_Q, REWARD_R), so it is the optimum of the task's cost near the upright; about
        [19.69, 5.26] for the paper's pendulum. Returns a `sosrl.control.SaturatedLinearPolicy`.
        """
        A, B = self.linearization()
        K, _ = dlqr(A, B, np.array(self.REWARD_Q), np.array(self.REWARD_R))
        return SaturatedLinearPolicy(K, self.action_low, self.action_high, name="saturated LQR of the true plant")

    def reward(self, state, action) -> float:
        u = float(np.clip(np.asarray(action, float).reshape(-1)[0], -self.params.max_torque, self.params.max_torque))
        th = float(wrap_angle(state[0]))
        return -(th**2 + 0.1 * float(state[1]) ** 2 + 0.001 * u**2)


class SafePendulumEnv(gym.Env):
    """Gymnasium environment for :class:`PendulumSystem` (documentation in the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, params: PendulumParams | dict | None = None, **kwargs):
        if isinstance(params, dict):
            params = PendulumParams(**params)
        if kwargs:
            params = PendulumParams(**{**(params.__dict__ if params else {}), **kwargs})
        self.system = PendulumSystem(params)
        p = self.system.params
        self.action_space = spaces.Box(-p.max_torque, p.max_torque, shape=(1,), dtype=np.float32)
        high = np.array([1.0, 1.0, p.max_speed], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.state = np.zeros(2)
        self._steps = 0

    @property
    def params(self) -> PendulumParams:
        return self.system.params

    def _obs(self):
        th, thdot = self.state
        return np.array([np.cos(th), np.sin(th), thdot], dtype=np.float32)

    def _info(self):
        return {"state": self.state.copy(), "unsafe": self.system.is_unsafe(self.state)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and "state" in options:
            self.state = np.asarray(options["state"], float).reshape(2).copy()
        else:
            self.state = self.system.sample_start(self.np_random)
        self._steps = 0
        return self._obs(), self._info()

    def step(self, action):
        a = np.asarray(action, dtype=float).reshape(-1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"SafePendulum: non-finite action {a!r}")
        reward = self.system.reward(self.state, a)
        self.state = self.system.true_step(self.state, a)
        self._steps += 1
        truncated = self._steps >= self.params.episode_steps
        return self._obs(), float(reward), False, truncated, self._info()
