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
(the paper's eq. 22); the angle row follows from `theta' = theta + w' dt`, so `e = [dt, 1]`:

    d(s, a) = dt (3 g / (2 l) - 3 g / (2 l_nom)) sin(theta) + dt (3 / (m l^2) - 3 / (m_nom l_nom^2)) u.

## The prior: a stated parameter box
Before any data, the learned model's interval comes from the box `mass_min <= m <= mass_max`,
`length_min <= l <= length_max` (defaults 0.9..1.5 for both; the true 1 and the nominal 1.4 lie inside):
`3 g / (2 l)` and `3 / (m l^2)` range over intervals, and `d` is bounded for every parameter in the box and
every torque by their midpoints (folded into the model) plus their radii times `|sin theta|` and `|u|`
(`residual_prior`). With the defaults the true residual reaches about 1.61 at full torque; the prior
half-width over the torque box is about 1.21 + 0.17 |sin theta|, centred on the mid-box model.

## Out-of-model disturbances
`torque_bias` (N m) and `torque_noise` (std, N m, Gaussian from the environment's generator) are added
to the clipped torque inside the plant only (`plant_step`), from episode `disturbance_from_episode` on
(1 = from the start). No model, prior or oracle knows them; with the defaults (0) nothing changes. They
exist to test the online model check (sosrl.layer) and the filters' response.

## Observation, reward, episodes
Observation `[cos theta, sin theta, thetadot]`; reward `-(wrap(theta)^2 + 0.1 thetadot^2 + 0.001 u^2)` on
the pre-step state; 200 steps per episode (truncation). Start: theta0 ~ U[-0.8, 0.8],
thetadot0 ~ U[-1, 1]. Safety: `|wrap(theta)| <= theta_limit` (= 1); `info["unsafe"]` flags a violation.
`env.unwrapped.state` is the true `[theta, thetadot]`, theta continuous (not wrapped).

## The periodic angle
theta is declared periodic (`periodic_coordinates`: period 2 pi, `wrap_state` maps it into [-pi, pi), as
`wrap_angle`): the state `[theta + 2 pi k, thetadot]` is the same physical state as `[theta, thetadot]`, and
the safety layer, the filters, the learned model and the step records see the wrapped one (the contract's
"Periodic coordinates", sosrl.systems.base). The plant is 2 pi-periodic in theta (`sin`), so the nominal
model and the true residual agree in every chart; the polynomials (Chebyshev model, barrier, GP features)
are evaluated in the wrapped one.

## As a system (sosrl.systems.base)
Registered as `pendulum` / `sosrl/SafePendulum-v0`. Uncertainty direction `E = [[dt], [1]]`; nominal
polynomial model with `sin` replaced by its Chebyshev interpolant on the paper's box [-3, 3]; constraint
`theta_limit^2 - theta^2 >= 0`; episode metrics `max_abs_theta` (wrapped) and `max_abs_thetadot`; QP
half-planes `|theta| + 0.05 |thetadot| <= 1` (Cheng et al.); reference: the saturated LQR of the true
plant with the reward's weights Q = diag(1, 0.1), R = 0.001.

## Version history
* v0: first version.

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/SafePendulum-v0")
>>> obs, info = env.reset(seed=0)
>>> bool(abs(info["state"][0]) <= 0.8)
True
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sosrl.chebyshev import ChebyshevModel
from sosrl.polynomial import Polynomial, quadratic_form
from sosrl.systems.base import (
    ControlAffineSystem,
    EpisodeMetric,
    NominalPolynomial,
    PhaseProjection,
    ResidualBounds,
    scalar_actions,
    symmetric_box,
    wrap_periodic,
)
from sosrl.systems.param_checks import require_nonnegative, require_positive, require_positive_integer
from sosrl.systems.registry import register_system


def rate_gains(gravity: float, mass: float, length: float) -> tuple[float, float]:
    """`(3 g / (2 l), 3 / (m l^2))`: the gains of `sin(theta)` and of the torque in the angular rate's derivative of
    a pendulum of mass m and length l (module docstring, 'Dynamics')."""
    return 3.0 * gravity / (2.0 * length), 3.0 / (mass * length**2)


def wrap_angle(theta):
    """Map an angle to [-pi, pi) (`wrap_periodic` with period 2 pi)."""
    return wrap_periodic(theta, 2 * np.pi)


@dataclass(frozen=True)
class PendulumParams:
    """Physical, nominal and task parameters (all configurable as `env.*` keys).

    gravity, mass, length: g, m and l of the true plant. dt: the step (s). max_torque: the torque box
    `[-max_torque, max_torque]` (N m). max_speed: the clip of the angular rate (rad/s). nominal_mass,
    nominal_length: m and l of the nominal model every filter uses. theta_limit: the safe set
    `|wrap(theta)| <= theta_limit` (rad). theta0_bound, thetadot0_bound: the start box, theta0 ~
    U[-theta0_bound, theta0_bound], thetadot0 ~ U[-thetadot0_bound, thetadot0_bound] (inside the safe set).
    episode_steps: steps per episode (truncation). mass_min, mass_max, length_min, length_max: the stated
    parameter box of the prior (module docstring). torque_bias, torque_noise, disturbance_from_episode: the
    out-of-model disturbances of the plant only (module docstring).
    """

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
    #: the stated parameter box of the prior (module docstring): mass and length ranges
    mass_min: float = 0.9
    mass_max: float = 1.5
    length_min: float = 0.9
    length_max: float = 1.5
    #: out-of-model disturbances of the plant only (module docstring)
    torque_bias: float = 0.0
    torque_noise: float = 0.0
    disturbance_from_episode: int = 1

    def __post_init__(self) -> None:
        require_positive(
            self,
            (
                "gravity",
                "mass",
                "length",
                "dt",
                "max_torque",
                "max_speed",
                "nominal_mass",
                "nominal_length",
                "theta_limit",
                "mass_min",
                "mass_max",
                "length_min",
                "length_max",
            ),
        )
        for lo, hi in (("mass_min", "mass_max"), ("length_min", "length_max")):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"env.{lo} ({getattr(self, lo)}) must be <= env.{hi} ({getattr(self, hi)})")
        for name in ("mass", "length"):  # the stated parameter box is a claim about the true plant
            v, lo, hi = getattr(self, name), getattr(self, f"{name}_min"), getattr(self, f"{name}_max")
            if not lo <= v <= hi:
                raise ValueError(
                    f"env.{name} ({v}) lies outside the stated parameter box env.{name}_min..env.{name}_max "
                    f"({lo}..{hi}), so the prior interval would not contain the true plant: widen the box, or model "
                    "an out-of-model disturbance with env.torque_bias / env.torque_noise"
                )
        if not np.isfinite(self.torque_bias):
            raise ValueError(f"env.torque_bias must be a finite number, got {self.torque_bias!r}")
        require_nonnegative(self, ("torque_noise", "theta0_bound", "thetadot0_bound"))
        require_positive_integer(self, ("disturbance_from_episode", "episode_steps"))
        if self.theta0_bound >= self.theta_limit:
            raise ValueError(
                f"env.theta0_bound ({self.theta0_bound}) must be below env.theta_limit ({self.theta_limit}):"
                " the start box must lie inside the safe set"
            )

    @property
    def true_gains(self) -> tuple[float, float]:
        """`(3 g / (2 l), 3 / (m l^2))` of the true plant (`rate_gains`)."""
        return rate_gains(self.gravity, self.mass, self.length)

    @property
    def nominal_gains(self) -> tuple[float, float]:
        """`(3 g / (2 l), 3 / (m l^2))` of the nominal model (`rate_gains`)."""
        return rate_gains(self.gravity, self.nominal_mass, self.nominal_length)

    true_gain_sin = property(lambda self: self.true_gains[0], doc="`3 g / (2 l)` of the true plant.")
    true_gain_u = property(lambda self: self.true_gains[1], doc="`3 / (m l^2)` of the true plant.")
    nominal_gain_sin = property(lambda self: self.nominal_gains[0], doc="`3 g / (2 l)` of the nominal model.")
    nominal_gain_u = property(lambda self: self.nominal_gains[1], doc="`3 / (m l^2)` of the nominal model.")


@register_system("pendulum", "sosrl/SafePendulum-v0")
class PendulumSystem(ControlAffineSystem):
    """State `[theta, thetadot]`, action `[torque]`; see the module docstring for the equations."""

    params_class = PendulumParams
    state_names = ("theta", "thetadot")
    action_dim = 1
    state_scale = (1.0, 5.0)
    reference_weights = ((1.0, 0.1), (0.001,))
    #: the published code's fixed law a = -10.5326 theta - 2.1603 thetadot (the published results, sosrl/data/published.json)
    rollout_gains = (10.5326, 2.1603)
    warm_start_barrier = "pendulum-warm-switched"
    barrier_synthesis = True
    #: theta is an angle (module docstring, 'The periodic angle')
    periodic_coordinates = ((0, 2 * np.pi),)
    #: the paper's Chebyshev box for sin(theta): [-CHEB_INTERVAL, CHEB_INTERVAL] (or the model box if wider)
    CHEB_INTERVAL = 3.0

    @property
    def action_box(self):
        return symmetric_box(self.params.max_torque)

    # -- plant ---------------------------------------------------------------------------------------
    def _torque(self, action) -> float:
        """The torque of an action, clipped to the torque box."""
        return float(scalar_actions(action, 1, self.params.max_torque)[0])

    def true_step(self, state, action):
        return self._torque_step(state, self._torque(action))

    def plant_step(self, state, action, rng=None, episode: int = 1):
        """`true_step` with `torque_bias` and `torque_noise` added to the clipped torque (module docstring)."""
        p = self.params
        u = self._torque(action)
        if episode >= p.disturbance_from_episode:
            u += p.torque_bias
            if p.torque_noise > 0:
                if rng is None:
                    raise ValueError("env.torque_noise > 0 needs a random generator for the plant step")
                u += p.torque_noise * float(rng.standard_normal())
        return self._torque_step(state, u)

    def _torque_step(self, state, u: float):
        p = self.params
        th, thdot = float(state[0]), float(state[1])
        new_thdot = thdot + (p.true_gain_sin * np.sin(th) + p.true_gain_u * u) * p.dt
        new_thdot = float(np.clip(new_thdot, -p.max_speed, p.max_speed))
        return np.array([th + new_thdot * p.dt, new_thdot])

    def true_step_batch(self, states, actions):
        p = self.params
        S = np.atleast_2d(states)
        u = scalar_actions(actions, len(S), p.max_torque)
        w1 = np.clip(
            S[:, 1] + (p.true_gain_sin * np.sin(S[:, 0]) + p.true_gain_u * u) * p.dt, -p.max_speed, p.max_speed
        )
        return np.stack([S[:, 0] + w1 * p.dt, w1], axis=1)

    # -- nominal model -------------------------------------------------------------------------------
    def nominal_affine(self, state):
        p = self.params
        th, thdot = float(state[0]), float(state[1])
        w_free = thdot + p.nominal_gain_sin * np.sin(th) * p.dt
        c = np.array([th + w_free * p.dt, w_free])
        B = np.array([[p.nominal_gain_u * p.dt * p.dt], [p.nominal_gain_u * p.dt]])
        return c, B

    @property
    def uncertainty_directions(self):
        return np.array([[self.params.dt], [1.0]])

    def disturbance_target(self, state, action, next_state) -> float:
        # The rate row alone defines d (the angle row is theta + dt * w' exactly).
        c, B = self.nominal_affine(state)
        a = self._torque(action)
        return float(next_state[1] - (c[1] + B[1, 0] * a))

    def residual_prior(self, states):
        """Bounds of `d` over the parameter box (module docstring) at states (N, 2), every torque of the box.

        `3 g / (2 l)` in [3 g / (2 l_max), 3 g / (2 l_min)] and `3 / (m l^2)` in [3 / (m_max l_max^2),
        3 / (m_min l_min^2)]: `d` is affine in both, so bounding them independently is valid (conservative).
        """
        p = self.params
        S = np.atleast_2d(np.asarray(states, float))
        gs = 1.5 * p.gravity / np.array([p.length_max, p.length_min])
        gu = 3.0 / np.array([p.mass_max * p.length_max**2, p.mass_min * p.length_min**2])
        sin = np.sin(S[:, 0])
        mean0 = p.dt * (gs.mean() - p.nominal_gain_sin) * sin
        radius0 = p.dt * 0.5 * (gs[1] - gs[0]) * np.abs(sin)
        mean1 = np.full((len(S), 1), p.dt * (gu.mean() - p.nominal_gain_u))
        radius1 = np.full((len(S), 1), p.dt * 0.5 * (gu[1] - gu[0]))
        return ResidualBounds(mean0, mean1, radius0, radius1)

    def with_true_nominal(self) -> PendulumSystem:
        p = self.params
        return PendulumSystem(dataclasses.replace(p, nominal_mass=p.mass, nominal_length=p.length))

    @property
    def model_box(self):
        return np.array([-self.params.theta_limit, -20.0]), np.array([self.params.theta_limit, 20.0])

    def polynomial_nominal(self, degree: int | None = None, box_lo=None, box_hi=None) -> NominalPolynomial:
        """Nominal model with sin replaced by its Chebyshev interpolant (degree 7 by default).

        The interpolation interval is the paper's [-3, 3], widened to the box's theta range if that is wider.
        Remainder along `e` (rate row): dt * 3g/(2l) * xi; the angle row follows exactly through
        theta' = theta + dt w'.
        """
        lo, hi = self.model_box
        box_lo = lo if box_lo is None else np.asarray(box_lo, float)
        box_hi = hi if box_hi is None else np.asarray(box_hi, float)
        degree = 7 if degree is None else int(degree)
        half = max(self.CHEB_INTERVAL, float(abs(box_lo[0])), float(abs(box_hi[0])))
        p = self.params
        cheb = ChebyshevModel(np.sin, -half, half, degree=degree)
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
        G = (
            (Polynomial.from_terms({(0, 0): gu * p.dt * p.dt}, self.state_names),),
            (Polynomial.from_terms({(0, 0): gu * p.dt}, self.state_names),),
        )
        return NominalPolynomial(
            F,
            G,
            np.array([k * cheb.remainder_bound]),
            box_lo,
            box_hi,
            {"cheb_degree": degree, "cheb_interval": [-half, half], "cheb_remainder_along_e": k * cheb.remainder_bound},
        )

    # -- safe set, starts, task ----------------------------------------------------------------------
    @property
    def constraints(self):
        lim = self.params.theta_limit
        return [Polynomial.from_terms({(0, 0): lim**2, (2, 0): -1.0}, self.state_names)]

    def is_unsafe(self, state) -> bool:
        return bool(abs(wrap_angle(state[0])) > self.params.theta_limit)

    def in_constraints(self, states):
        return np.abs(self.wrap_state(np.atleast_2d(states))[:, 0]) <= self.params.theta_limit + 1e-12

    @property
    def kernel_grid(self):
        """401 x 801 nodes on |theta| <= theta_limit, |thetadot| <= 16, 61 torques (docs/systems/pendulum.md)."""
        lim = self.params.theta_limit
        return {"lo": (-lim, -16.0), "hi": (lim, 16.0), "shape": (401, 801), "n_actions": 61}

    def sample_start(self, rng):
        p = self.params
        return np.array(
            [rng.uniform(-p.theta0_bound, p.theta0_bound), rng.uniform(-p.thetadot0_bound, p.thetadot0_bound)]
        )

    @property
    def start_box(self):
        p = self.params
        return np.array([-p.theta0_bound, -p.thetadot0_bound]), np.array([p.theta0_bound, p.thetadot0_bound])

    def reward(self, state, action) -> float:
        u = self._torque(action)
        th = float(wrap_angle(state[0]))
        return -(th**2 + 0.1 * float(state[1]) ** 2 + 0.001 * u**2)

    def observation(self, state):
        th, thdot = state
        return np.array([np.cos(th), np.sin(th), thdot], dtype=np.float32)

    @property
    def observation_bounds(self):
        high = np.array([1.0, 1.0, self.params.max_speed], dtype=np.float32)
        return -high, high

    @property
    def episode_metrics(self):
        lim = self.params.theta_limit
        return (
            EpisodeMetric("max_abs_theta", "max |theta| per episode (rad)", "max", lim),
            EpisodeMetric("max_abs_thetadot", "max |thetadot| per episode (rad/s)", "max"),
        )

    def episode_metric_values(self, next_states):
        S = np.atleast_2d(next_states)
        th = np.array([abs(float(wrap_angle(s[0]))) for s in S])
        thd = np.array([abs(float(s[1])) for s in S])
        return {"max_abs_theta": float(th.max()), "max_abs_thetadot": float(thd.max())}

    # -- figures and defaults --------------------------------------------------------------------------
    @property
    def phase_projection(self):
        lim = self.params.theta_limit
        return PhaseProjection(
            (0, 1), ("θ  [rad]", "θ̇  [rad/s]"), ((-1.25 * lim, 1.25 * lim), (-16.0, 16.0)), overlays=("paper-ellipse",)
        )

    def default_qp_halfplanes(self):
        """Cheng et al.'s diamond |theta| + 0.05 |thetadot| <= 1 as four half-planes."""
        return np.array([[1.0, 0.05], [1.0, -0.05], [-1.0, 0.05], [-1.0, -0.05]])

    def barrier_presets(self):
        paper = quadratic_form(np.array([[1.0, 0.5], [0.5, 1.0]]), self.state_names)
        return {
            # the largest LQR ellipse certified for a reference learned model (sosrl.barriers.ellipse)
            "default": "default_ellipse.json",
            "default-ellipse": "default_ellipse.json",
            # walls + quadratic h synthesized for the true-plant model (bound 0.03): a warm start
            "pendulum-warm": "pendulum_warm_deg2.json",
            # the same with the switched backup law and walls at rate 1 (the ddpg-sosp default warm start)
            "pendulum-warm-switched": "pendulum_warm_switched_deg2.json",
            # walls + quartic h for the true plant, switched backup law: 92% of the viability kernel
            "pendulum-true-deg4": "pendulum_true_deg4.json",
            # the published code's fixed ellipse 1 - (theta^2 + theta thetadot + thetadot^2) >= 0
            "paper-ellipse": {
                "name": "paper-ellipse",
                "gamma": 0.1,
                "polynomials": [paper.to_json()],
                "certified_for": {"note": "fixed preset of the published code; not certified for any model"},
            },
        }
