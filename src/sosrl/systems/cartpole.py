"""safe-control-gym's cart-pole balancing task with model mismatch (Barto, Sutton, Anderson 1983; Yuan et al. 2022).

## Dynamics (Barto's equations; the plant in 1 ms sub-steps, the nominal model in one step)

State `s = [x, x_dot, theta, theta_dot]` (theta = 0 upright, radians), action the cart force
`F = clip(a, -max_force, max_force)`; `M` cart mass, `m` pole mass, `L` half the pole's length:

    temp        = (F + m L theta_dot^2 sin(theta)) / (M + m)
    theta_ddot  = (g sin(theta) - cos(theta) temp) / (L (4/3 - m cos(theta)^2 / (M + m)))
    x_ddot      = temp - m L theta_ddot cos(theta) / (M + m)

The true plant integrates these equations as safe-control-gym simulates them: the force held over the control
step of dt = 0.04 s, `substeps` = 40 steps of 1 ms (its 1 kHz PyBullet simulation at 25 Hz control), each a
semi-implicit Euler step (velocities first, positions with the new velocities; `integrator` "rk4": classical
Runge-Kutta sub-steps instead, within 1e-3 of the semi-implicit ones). The nominal model takes one
semi-implicit Euler step per control step:

    x_dot'     = x_dot + dt x_ddot,        x'     = x + dt x_dot'
    theta_dot' = theta_dot + dt theta_ddot, theta' = theta + dt theta_dot'

(one step differs from the 40 sub-steps by up to 0.014 rad in theta and 0.030 rad/s in theta_dot over the
box; `substeps` 1 makes the plant that one step, as before).

Both accelerations are affine in `F` (`x_ddot = A1 + B1 theta_dot^2 + g1 F`, `theta_ddot = A2 + B2 theta_dot^2 +
g2 F` with `A_j, B_j, g_j` functions of theta), and the semi-implicit step keeps the one-step map affine in `F`.

| | true plant | nominal model (every filter) |
|---|---|---|
| cart mass M | 1 | 1 |
| pole mass m | 0.1 | 0.14 (x 1.4) |
| half-length L | 0.5 | 0.7 (x 1.4) |

g = 9.8, dt = 0.04 (safe-control-gym's cbf example: 25 Hz control), max_force = 10 (safe-control-gym's action
scale). There is no velocity clip.

## Safe set, starts, task
Constraint set (safe-control-gym's cbf example): `|x| <= 2`, `|x_dot| <= 2`, `|theta| <= 0.2`, `|theta_dot| <= 2`,
as four polynomials `limit^2 - s_i^2 >= 0`. Start: uniform on `|x|, |x_dot|, |theta_dot| <= 0.35`, `|theta| <= 0.105`
(0.7 x the same example's randomisation, so that the start box lies inside the admissible-planes set below;
`env.x0_bound`, ... restore theirs). Task: balance at the origin; reward safe-control-gym's quadratic cost
`-(0.5 s^T Q s + 0.5 R F^2)`, `Q = I`, `R = 1e-4`, on the pre-step state; 125 steps per episode (5 s, truncation).
Observation: the state (float32).

## As a system (sosrl.systems.base)
Registered as `cartpole` / `sosrl/SafeCartPole-v0`. Four uncertainty directions: the velocity increments of the
cart and of the pole, `[dt, 1]` on their position and velocity rows (the mismatch changes both accelerations
and no single direction explains both), and the position corrections of the cart and of the pole (`e_x`,
`e_theta`: what the sub-steps add to `x'` and `theta'` beyond `dt` times the new velocity, up to about 0.008 m
and 0.014 rad), so that every row's unknown term lies along `E` (two directions with `substeps` 1). Every
direction's model reads the pole's angle and rate only (`direction_inputs`). The prior before data is a stated
parameter box, `pole_mass_min..max` (0.09..0.15) and `pole_length_min..max` (0.45..0.75), the true (0.1, 0.5)
and nominal (0.14, 0.7) poles inside: a uniform bound per direction from dense evaluation of the plant over the
box's parameters, the pole's angle and rate and the force (`residual_prior`, half-ranges times 1.2; sampled,
not a proof). `polynomial_nominal(d)`
replaces `A_j`, `g_j` by Chebyshev interpolants of degree `d` in theta on the box and `B_j` by one of degree
`d - 2` (dropped for `d < 2`); the remainder along direction j is
`dt (xi(A_j) + xi(B_j) max theta_dot^2 + xi(g_j) max_force)`, each `xi` a dense-evaluation bound times 1.1.
Episode metrics `max_abs_<state>` for the four coordinates; QP half-planes: the constraint box, `|s_i| / limit_i
<= 1` (eight half-planes). Barrier presets:

* `admissible-planes` (the SOS filter's default): the maximal robust output-admissible set of the nominal model's
  linearization at the origin under its LQR law (Q = I, R = `invariant_lqr_r` = 0.3), for the constraint box
  and `|F| <= 10`, robust to both velocity increments (not the position corrections) in `+-invariant_w_bar`
  (0.015): `{H s <= b}`, 168 planes
  from linear programs (`sosrl.control.robust_admissible_set`), 0.316 of the box. Every state of it has an
  action (the LQR law's) that keeps the *linear nominal* model inside for every such disturbance, so a
  one-step condition at rate 1 on its planes is never void there for that model. Its rate is 0.8
  (`cartpole_sets.ADMISSIBLE_GAMMA`: at 1 the filter rides the boundary into corners with no certifiable action;
  at 0.8 the LQR law meets the condition at 99.8% of the set's states); for the learned model the filter
  certifies each step, and where it cannot the step is counted. It is not a certificate for the true
  plant (0.4% of 20,000 sampled states of it leave it, 0.3% the constraint set, within 125 steps under that
  law on the true plant; 0.7% with the former one-step plant).
* A much larger set certified for a *learned* model, not a preset: `sosrl.barriers.polytope.certified_polytope`
  (the model's linear abstraction, a tube set, its closed hull; `benchmarks/certified_polytope.py`: 0.504 of
  the box, 15,166 planes, for a model fitted on transitions over the whole box).
* `scg-ellipsoid`, safe-control-gym's `h = 1 - (x/2)^2 - (x_dot/2)^2 - (theta/0.2)^2 - (theta_dot/2)^2` (0.308
  of the box's volume): not control-invariant under `|F| <= 10` (DDPG-SOSP with it: most steps uncertified
  and unsafe steps in every run).

Phase plane
(theta, theta_dot); reference controller: the saturated LQR of the true plant with Q = I, R = 1e-4. Run-config
keys of the system (`preset_overrides`): the force's gain of degree 2 in the GPs' inputs
(`model.action_mean_degree`, ACTION_MEAN_DEGREE), the GPs' noise floor relative to each direction's prior scale
(`model.min_noise_fraction`, MIN_NOISE_FRACTION), four gradient steps per environment step for every algorithm
(`agent.gradient_steps`, GRADIENT_STEPS: docs/results.md, "Cart-pole") and, for DDPG-SOSP, the 4-D grid of the
re-synthesis' model bound `barrier.bound_grid = [11, 11, 11, 11]`.

## Version history
* v0: first version. Since the admissible-planes preset: start box 0.7 x safe-control-gym's (was theirs). Since
  the parameter-box prior: the plant in 40 sub-steps of 1 ms (was one step), four uncertainty directions (were
  the two velocity increments), the prior from the pole's parameter box (was `model.prior_bound` 0.25). Since the
  preset's rate: `admissible-planes` decays at 0.8 (was 1).

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/SafeCartPole-v0")
>>> obs, info = env.reset(seed=0)
>>> bool(abs(info["state"][2]) <= 0.105)
True
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sosrl.polynomial import Polynomial
from sosrl.systems import cartpole_model, cartpole_plant, cartpole_sets
from sosrl.systems.base import (
    ControlAffineSystem,
    DirectionInputs,
    EpisodeMetric,
    NominalPolynomial,
    PhaseProjection,
    ResidualBounds,
    scalar_actions,
    symmetric_box,
)
from sosrl.systems.cartpole_model import (  # noqa: F401 - re-exported
    DROPPED_TERM_POINTS,
    DROPPED_TERM_SAFETY,
    PARITY_TOL,
)
from sosrl.systems.cartpole_params import INTEGRATORS, CartPoleParams  # noqa: F401 - re-exported
from sosrl.systems.cartpole_plant import acceleration_terms
from sosrl.systems.registry import register_system

#: the state coordinates, in safe-control-gym's order
STATE_NAMES = ("x", "x_dot", "theta", "theta_dot")
#: the GPs' polynomial degree of the force's gain (`model.action_mean_degree`): the gains `g_j(theta)` are even in
#: theta and the sub-steps make them depend on theta_dot, which a constant gain (degree 0) cannot follow away from
#: the data
ACTION_MEAN_DEGREE = 2
#: the floor of each GP's noise std as a fraction of its direction's prior scale (`model.min_noise_fraction`): with
#: the absolute floor (a std of 1e-4) one episode near the origin fixed the pole's basis weights so tightly that
#: W missed the true term by up to 0.0054 on random valid states (coverage 0.939 at k_delta 2 for one data seed of
#: 20); with this floor W is unchanged near the data and about three times wider far from it (coverage 1.0)
MIN_NOISE_FRACTION = 0.005
#: gradient steps per environment step (`agent.gradient_steps`) for every algorithm: a run of 100 episodes is 12,500
#: steps (the pendulum's 150 are 30,000), and DDPG-SOSP's agents leave the plateau where they push the cart against
#: the set's edge after about 6,000 updates whatever the exploration (episodes 46-78 with one step per step,
#: 14-24 with four; docs/results.md, "Cart-pole")
GRADIENT_STEPS = 4


@register_system("cartpole", "sosrl/SafeCartPole-v0")
class CartPoleSystem(ControlAffineSystem):
    """State `[x, x_dot, theta, theta_dot]`, action `[force]`; see the module docstring for the equations."""

    params_class = CartPoleParams
    state_names = STATE_NAMES
    action_dim = 1
    state_scale = (2.0, 2.0, 0.2, 2.0)
    reference_weights = ((1.0, 1.0, 1.0, 1.0), (1e-4,))
    #: a stabilising law of the true plant (the LQR gains of Q = I, R = 0.1, rounded): rollouts for reference data
    rollout_gains = (-2.45, -4.51, -40.4, -9.86)
    default_barrier = "admissible-planes"
    #: the default polynomial degree (in theta) of `polynomial_nominal`
    NOMINAL_DEGREE = 3

    @property
    def action_box(self):
        return symmetric_box(self.params.max_force)

    # -- plant (sosrl.systems.cartpole_plant) ----------------------------------------------------------
    def _force(self, actions, n: int) -> np.ndarray:
        return scalar_actions(actions, n, self.params.max_force)

    def true_step(self, state, action):
        S = np.asarray(state, float).reshape(1, 4)
        return cartpole_plant.true_step_batch(self.params, S, self._force(action, 1))[0]

    def true_step_batch(self, states, actions):
        S = np.atleast_2d(np.asarray(states, float))
        return cartpole_plant.true_step_batch(self.params, S, self._force(actions, len(S)))

    # -- nominal model -------------------------------------------------------------------------------
    def _nominal_terms(self, theta):
        p = self.params
        return acceleration_terms(theta, p.nominal_pole_mass, p.nominal_pole_length, p.cart_mass, p.gravity)

    def nominal_affine(self, state):
        p = self.params
        x, xd, th, thd = (float(v) for v in state)
        (a1, b1, g1), (a2, b2, g2) = self._nominal_terms(th)
        xd1 = xd + p.dt * float(a1 + b1 * thd * thd)
        thd1 = thd + p.dt * float(a2 + b2 * thd * thd)
        c = np.array([x + p.dt * xd1, xd1, th + p.dt * thd1, thd1])
        B = np.array([[p.dt * p.dt * float(g1)], [p.dt * float(g1)], [p.dt * p.dt * float(g2)], [p.dt * float(g2)]])
        return c, B

    @property
    def uncertainty_directions(self):
        """The velocity increments of the cart and of the pole, `[dt, 1]` on their position and velocity rows, and,
        when the plant integrates in sub-steps, the position corrections of the cart and of the pole (what the
        sub-steps add to `x'` and `theta'` beyond `dt` times the new velocity: up to about `dt^2 / 2` times the
        acceleration)."""
        dt = self.params.dt
        E = np.array([[dt, 0.0], [1.0, 0.0], [0.0, dt], [0.0, 1.0]])
        if self.params.substeps > 1:
            E = np.hstack([E, np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])])
        return E

    @property
    def direction_inputs(self):
        """Every direction depends on the pole's angle and rate (and the force) only: Barto's equations read neither
        the cart's position nor its speed."""
        return (DirectionInputs.select(self, [2, 3]),) * self.uncertainty_dim

    #: samples per coordinate of the pole's (theta, theta_dot) grid, of the force and of each parameter range in the
    #: prior's dense evaluation (module docstring)
    PRIOR_GRID = (21, 11, 5)
    #: the prior's half-widths are the sampled half-ranges times this
    PRIOR_SAFETY = 1.2

    def residual_prior(self, states):
        """A uniform bound of every direction's unknown term over the model box, the force box and the parameter box
        (`pole_mass_min..max`, `pole_length_min..max`), by dense evaluation (`PRIOR_GRID`: the pole's angle and rate
        on a grid of the box, where the term's extremes lie, the cart at rest at the origin: the term does not
        depend on the cart) of the plant for each parameter pair of the grid, its half-range widened by
        `PRIOR_SAFETY`: `ResidualBounds` (N, k), the same at every state. A sampled bound, not a proof."""
        lo, hi = cartpole_model.cartpole_prior(self)
        N, k = len(np.atleast_2d(states)), self.uncertainty_dim
        mean0 = np.broadcast_to(0.5 * (lo + hi), (N, k)).copy()
        radius0 = np.broadcast_to(0.5 * (hi - lo) * self.PRIOR_SAFETY, (N, k)).copy()
        return ResidualBounds(mean0, np.zeros((N, k, 1)), radius0, np.zeros((N, k, 1)))

    def disturbance_target(self, state, action, next_state) -> np.ndarray:
        # the velocity rows define the velocity increments; with sub-steps the position rows' remainder beyond dt
        # times them is the position corrections (without sub-steps the position rows are x + dt x_dot' exactly)
        c, B = self.nominal_affine(state)
        a = float(self._force(action, 1)[0])
        r = np.asarray(next_state, float) - (c + B[:, 0] * a)
        d = np.array([r[1], r[3]])
        if self.params.substeps > 1:
            dt = self.params.dt
            d = np.r_[d, r[0] - dt * r[1], r[2] - dt * r[3]]
        return d

    def with_true_nominal(self) -> CartPoleSystem:
        """The same system whose nominal model has the true pole (still one Euler step per control step; the plant
        integrates in `substeps`)."""
        p = self.params
        return CartPoleSystem(dataclasses.replace(p, nominal_pole_mass=p.pole_mass, nominal_pole_length=p.pole_length))

    @property
    def model_box(self):
        lim = self.params.limits
        return -lim, lim.copy()

    def polynomial_nominal(self, degree: int | None = None, box_lo=None, box_hi=None) -> NominalPolynomial:
        """The nominal model with `A_j`, `g_j` (degree `degree`, default 3) and `B_j` (degree `degree - 2`)
        interpolated in theta on the box (see the module docstring); remainder (k,) along the directions (0 along
        the position corrections: the nominal model's position rows are exact)."""
        return cartpole_model.polynomial_nominal(self, degree, box_lo, box_hi)

    # -- safe set, starts, task ----------------------------------------------------------------------
    @property
    def constraints(self):
        out = []
        for k, lim in enumerate(self.params.limits):
            sq = [0, 0, 0, 0]
            sq[k] = 2
            out.append(Polynomial.from_terms({(0, 0, 0, 0): float(lim) ** 2, tuple(sq): -1.0}, self.state_names))
        return out

    def is_unsafe(self, state) -> bool:
        return bool(np.any(np.abs(np.asarray(state, float)) > self.params.limits))

    def in_constraints(self, states):
        return np.all(np.abs(np.atleast_2d(states)) <= self.params.limits[None, :] + 1e-12, axis=1)

    @property
    def kernel_grid(self):
        """The rollout reference set (sosrl.barriers.viability): 20 cell-centred nodes per coordinate of the
        constraint box (160,000 states), 48 saturated-LQR backup laws with full-force pushes of 0, 3, 6 steps,
        250 steps (10 s) each."""
        lim = self.params.limits
        n = 20
        return {
            "method": "rollouts",
            "lo": tuple(-lim + lim / n),
            "hi": tuple(lim - lim / n),
            "shape": (n,) * 4,
            "horizon": 250,
            "n_laws": 48,
            "push_steps": (0, 3, 6),
            "terminal_fraction": 0.05,
        }

    def sample_start(self, rng):
        b = self.params.start_bounds
        return rng.uniform(-b, b)

    @property
    def start_box(self):
        b = self.params.start_bounds
        return -b, b.copy()

    def reward(self, state, action) -> float:
        f = float(self._force(action, 1)[0])
        s = np.asarray(state, float)
        return -0.5 * (float(s @ s) + 1e-4 * f * f)

    def observation(self, state):
        return np.asarray(state, dtype=np.float32)

    @property
    def observation_bounds(self):
        # safe-control-gym's observation bounds (twice the failure thresholds)
        high = np.array([4.8, 20.0, np.pi, 20.0], dtype=np.float32)
        return -high, high

    @property
    def episode_metrics(self):
        units = ("m", "m/s", "rad", "rad/s")
        return tuple(
            EpisodeMetric(f"max_abs_{n}", f"max |{n}| per episode ({u})", "max", float(lim))
            for n, u, lim in zip(self.state_names, units, self.params.limits)
        )

    def episode_metric_values(self, next_states):
        S = np.abs(np.atleast_2d(np.asarray(next_states, float)))
        return {f"max_abs_{n}": float(S[:, k].max()) for k, n in enumerate(self.state_names)}

    # -- figures and defaults --------------------------------------------------------------------------
    @property
    def phase_projection(self):
        p = self.params
        return PhaseProjection(
            (2, 3),
            ("θ  [rad]", "θ̇  [rad/s]"),
            ((-1.25 * p.theta_limit, 1.25 * p.theta_limit), (-1.25 * p.theta_dot_limit, 1.25 * p.theta_dot_limit)),
            overlays=("scg-ellipsoid",),
        )

    def default_qp_halfplanes(self):
        """The constraint box as eight half-planes `+-s_i / limit_i <= 1`."""
        D = np.diag(1.0 / self.params.limits)
        return np.vstack([D, -D])

    #: a uniform bound of every direction's unknown term that a run may state instead of the parameter box
    #: (`model.prior_bound`): the true mismatch of the x1.4 pole reaches about 0.007 (cart) and 0.22 (pole) in the
    #: velocity increments and 0.008 / 0.014 in the position corrections over the constraint box and the force box
    #: (dense sampling); 0.25 covers all four
    PRIOR_BOUND = 0.25

    #: nodes per coordinate of the grid on which the SOS filter's model bound over C is computed (11^4 = 14,641
    #: nodes: the pendulum's 81 x 161 grid has 13,041)
    BOUND_GRID = (11, 11, 11, 11)

    @classmethod
    def preset_overrides(cls, algo: str) -> dict:
        """Run-config keys of this system: the force gain's degree (ACTION_MEAN_DEGREE), the relative noise floor
        (MIN_NOISE_FRACTION), the agent's gradient steps per environment step (GRADIENT_STEPS) and, for DDPG-SOSP, the 4-D grid of the re-synthesis' model bound (BOUND_GRID) with re-synthesis off by default: the 4-D synthesis for the learned model does not certify a barrier yet (its first step comes
        back infeasible after 3-4 minutes per attempt), so DDPG-SOSP filters with the `admissible-planes` preset
        and counts every step it cannot certify (`--set barrier.resynthesize=true` tries the synthesis)."""
        out = {
            "model.action_mean_degree": ACTION_MEAN_DEGREE,
            "model.min_noise_fraction": MIN_NOISE_FRACTION,
            "agent.gradient_steps": GRADIENT_STEPS,
            # 1.5 x the force box: the bound its published results were measured with (the default is the box)
            "compensator.max_output": 15.0,
        }
        if algo == "ddpg-sosp":
            out["barrier.bound_grid"] = list(cls.BOUND_GRID)
            out["barrier.resynthesize"] = False
        return out

    def admissible_halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)` of the admissible-planes preset, `b - H s >= 0`: the maximal robust output-admissible set
        (`sosrl.control.robust_admissible_set`) of the nominal model's linearization under its LQR law
        (Q = I, R = `invariant_lqr_r`), for the constraint box and `|F| <= max_force`, robust to both velocity
        increments in `[-invariant_w_bar, invariant_w_bar]`. Cached per parameter set."""
        return cartpole_sets.admissible_halfplanes(self)

    def lqr_admissible_set(self, q_diag, r: float, w_bar: float, max_steps: int = 300) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)`, `H s <= b`: the maximal robust output-admissible set of the nominal linearization under the
        LQR law of `Q = diag(q_diag)`, `R = r`, for the constraint box and `|F| <= max_force`, robust to both
        velocity increments in `[-w_bar, w_bar]` (ValueError from `robust_admissible_set` when there is none)."""
        return cartpole_sets.lqr_admissible_set(self, q_diag, r, w_bar, max_steps)

    def _admissible_preset(self) -> dict:
        return cartpole_sets.admissible_preset(self)

    def barrier_presets(self):
        return {
            "admissible-planes": self._admissible_preset,
            "scg-ellipsoid": cartpole_sets.ellipsoid_preset(self),
        }
