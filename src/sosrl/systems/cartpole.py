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
  one-step condition at rate 1 on its planes is never void there for that model; for the learned model the
  filter certifies each step, and where it cannot the step is counted. It is not a certificate for the true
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
(`model.min_noise_fraction`, MIN_NOISE_FRACTION) and, for DDPG-SOSP, the 4-D grid of the re-synthesis' model
bound `barrier.bound_grid = [11, 11, 11, 11]`.

## Version history
* v0: first version. Since the admissible-planes preset: start box 0.7 x safe-control-gym's (was theirs). Since
  the parameter-box prior: the plant in 40 sub-steps of 1 ms (was one step), four uncertainty directions (were
  the two velocity increments), the prior from the pole's parameter box (was `model.prior_bound` 0.25).

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/SafeCartPole-v0")
>>> obs, info = env.reset(seed=0)
>>> bool(abs(info["state"][2]) <= 0.105)
True
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sosrl.chebyshev import ChebyshevModel
from sosrl.control import dlqr, robust_admissible_set
from sosrl.polynomial import Polynomial, halfplanes
from sosrl.systems.base import (
    ControlAffineSystem,
    DirectionInputs,
    EpisodeMetric,
    NominalPolynomial,
    PhaseProjection,
    ResidualBounds,
)
from sosrl.systems.registry import register_system

#: the admissible-planes preset per parameter set (a few seconds of linear programs each)
_ADMISSIBLE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
#: the prior's sampled range per parameter set (`CartPoleSystem.residual_prior`)
_PRIOR: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
#: the state coordinates, in safe-control-gym's order
STATE_NAMES = ("x", "x_dot", "theta", "theta_dot")
#: safety factor of the dense bound of a dropped (not interpolated) term
DROPPED_TERM_SAFETY = 1.1
#: evaluation points of such a bound
DROPPED_TERM_POINTS = 20001
#: relative size below which an interpolation coefficient of the wrong parity is rounding noise
PARITY_TOL = 1e-10
#: the GPs' polynomial degree of the force's gain (`model.action_mean_degree`): the gains `g_j(theta)` are even in
#: theta and the sub-steps make them depend on theta_dot, which a constant gain (degree 0) cannot follow away from
#: the data
ACTION_MEAN_DEGREE = 2
#: the floor of each GP's noise std as a fraction of its direction's prior scale (`model.min_noise_fraction`): with
#: the absolute floor (a std of 1e-4) one episode near the origin fixed the pole's basis weights so tightly that
#: W missed the true term by up to 0.0054 on random valid states (coverage 0.939 at k_delta 2 for one data seed of
#: 20); with this floor W is unchanged near the data and about three times wider far from it (coverage 1.0)
MIN_NOISE_FRACTION = 0.005
#: the true plant's integrators within a control step (`env.integrator`)
INTEGRATORS = ("semi-implicit", "rk4")


@dataclass(frozen=True)
class CartPoleParams:
    """Physical, nominal and task parameters (all configurable as `env.*` keys).

    gravity, cart_mass, pole_mass, pole_length: g, M, m and L (half the pole's length) of the true plant. dt:
    the step (s). max_force: the force box `[-max_force, max_force]` (N). nominal_pole_mass,
    nominal_pole_length: m and L of the nominal model every filter uses. x_limit, x_dot_limit, theta_limit,
    theta_dot_limit: the constraint box `|s_i| <= limit_i`. x0_bound, x_dot0_bound, theta0_bound,
    theta_dot0_bound: the start box, each coordinate uniform on `[-bound, bound]`. episode_steps: steps per
    episode (truncation). invariant_lqr_r, invariant_w_bar: the admissible-planes preset's LQR action weight
    and the disturbance bound of both velocity increments it is robust to (module docstring).
    """

    gravity: float = 9.8
    cart_mass: float = 1.0
    pole_mass: float = 0.1
    pole_length: float = 0.5  # half the pole's length (safe-control-gym's EFFECTIVE_POLE_LENGTH)
    dt: float = 0.04
    max_force: float = 10.0
    nominal_pole_mass: float = 0.14
    nominal_pole_length: float = 0.7
    x_limit: float = 2.0
    x_dot_limit: float = 2.0
    theta_limit: float = 0.2
    theta_dot_limit: float = 2.0
    x0_bound: float = 0.35  # 0.7 x safe-control-gym's start box: inside the admissible-planes set
    x_dot0_bound: float = 0.35
    theta0_bound: float = 0.105
    theta_dot0_bound: float = 0.35
    episode_steps: int = 125
    #: the stated parameter box of the prior (module docstring): the pole's mass and half-length
    pole_mass_min: float = 0.09
    pole_mass_max: float = 0.15
    pole_length_min: float = 0.45
    pole_length_max: float = 0.75
    invariant_lqr_r: float = 0.3  # the admissible-planes preset: LQR weights Q = I, R = this, of the nominal model
    invariant_w_bar: float = 0.015  # ... and the disturbance bound of both velocity increments it is robust to
    #: the true plant's integration within one control step (module docstring): this many sub-steps of dt / substeps
    #: (40: safe-control-gym's 1 kHz simulation at 25 Hz control; 1: one step per control step, the nominal model's)
    substeps: int = 40
    #: ... each a semi-implicit Euler step (PyBullet's integrator) or a classical Runge-Kutta step ("rk4")
    integrator: str = "semi-implicit"

    def __post_init__(self) -> None:
        for name in (
            "gravity",
            "cart_mass",
            "pole_mass",
            "pole_length",
            "dt",
            "max_force",
            "nominal_pole_mass",
            "nominal_pole_length",
            "x_limit",
            "x_dot_limit",
            "theta_limit",
            "theta_dot_limit",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"env.{name} must be a positive finite number, got {v!r}")
        if self.theta_limit >= np.pi / 2:
            raise ValueError(f"env.theta_limit must be below pi/2 (the pole above the cart), got {self.theta_limit}")
        for start, limit in (
            ("x0_bound", "x_limit"),
            ("x_dot0_bound", "x_dot_limit"),
            ("theta0_bound", "theta_limit"),
            ("theta_dot0_bound", "theta_dot_limit"),
        ):
            v, lim = getattr(self, start), getattr(self, limit)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"env.{start} must be >= 0, got {v!r}")
            if v >= lim:
                raise ValueError(
                    f"env.{start} ({v}) must be below env.{limit} ({lim}): the start box must lie "
                    "inside the constraint set"
                )
        for name in ("invariant_lqr_r", "invariant_w_bar"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0) or (
                name == "invariant_lqr_r" and v == 0
            ):
                raise ValueError(
                    f"env.{name} must be a number {'> 0' if name == 'invariant_lqr_r' else '>= 0'}, got {v!r}"
                )
        if int(self.episode_steps) != self.episode_steps or self.episode_steps < 1:
            raise ValueError(f"env.episode_steps must be a positive integer, got {self.episode_steps!r}")
        for lo, hi in (("pole_mass_min", "pole_mass_max"), ("pole_length_min", "pole_length_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (isinstance(a, (int, float)) and isinstance(b, (int, float)) and np.isfinite(a) and 0 < a <= b):
                raise ValueError(f"env.{lo} ({a!r}) and env.{hi} ({b!r}) must be finite with 0 < {lo} <= {hi}")
        if isinstance(self.substeps, bool) or int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"env.substeps must be a positive integer, got {self.substeps!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"env.integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")

    @property
    def limits(self) -> np.ndarray:
        return np.array([self.x_limit, self.x_dot_limit, self.theta_limit, self.theta_dot_limit])

    @property
    def start_bounds(self) -> np.ndarray:
        return np.array([self.x0_bound, self.x_dot0_bound, self.theta0_bound, self.theta_dot0_bound])


def acceleration_terms(theta, pole_mass: float, pole_length: float, cart_mass: float, gravity: float):
    """`(A1, B1, g1), (A2, B2, g2)` at theta (array): `x_ddot = A1 + B1 theta_dot^2 + g1 F`, likewise theta_ddot."""
    th = np.asarray(theta, float)
    total, ml = cart_mass + pole_mass, pole_mass * pole_length
    c, s = np.cos(th), np.sin(th)
    denom = pole_length * (4.0 / 3.0 - pole_mass * c * c / total)
    a2 = gravity * s / denom
    b2 = -ml * s * c / (total * denom)
    g2 = -c / (total * denom)
    k = ml * c / total
    return (-k * a2, ml * s / total - k * b2, 1.0 / total - k * g2), (a2, b2, g2)


def _cartpole_prior(system: CartPoleSystem) -> tuple[np.ndarray, np.ndarray]:
    """The sampled range (k,), (k,) of the unknown term over the model box, the force box and the parameter box
    (`CartPoleSystem.residual_prior`), cached per parameter set."""
    p = system.params
    key = dataclasses.astuple(p)
    if key in _PRIOR:
        return _PRIOR[key]
    n_pole, n_force, n_param = system.PRIOR_GRID
    lo, hi = system.model_box
    th, thd = np.meshgrid(np.linspace(lo[2], hi[2], n_pole), np.linspace(lo[3], hi[3], n_pole), indexing="ij")
    S = np.zeros((th.size, 4))
    S[:, 2], S[:, 3] = th.ravel(), thd.ravel()
    F = np.linspace(-p.max_force, p.max_force, n_force)
    SS, FF = np.repeat(S, n_force, axis=0), np.tile(F, len(S))
    nominal = np.stack([system.nominal_affine(s)[0] for s in S])
    B = np.stack([system.nominal_affine(s)[1][:, 0] for s in S])
    E = system.uncertainty_directions
    nom = np.repeat(nominal, n_force, axis=0) + np.repeat(B, n_force, axis=0) * FF[:, None]
    E_inv = np.linalg.pinv(E)
    d_lo, d_hi = np.full(E.shape[1], np.inf), np.full(E.shape[1], -np.inf)
    for m in np.linspace(p.pole_mass_min, p.pole_mass_max, n_param):
        for length in np.linspace(p.pole_length_min, p.pole_length_max, n_param):
            S1 = system._step_batch(SS, FF, float(m), float(length), int(p.substeps), p.integrator == "rk4")
            D = (S1 - nom) @ E_inv.T
            d_lo, d_hi = np.minimum(d_lo, D.min(axis=0)), np.maximum(d_hi, D.max(axis=0))
    _PRIOR[key] = (d_lo, d_hi)
    return d_lo, d_hi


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
    def action_low(self) -> np.ndarray:
        return np.array([-self.params.max_force])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.params.max_force])

    # -- plant ---------------------------------------------------------------------------------------
    def _accelerations(self, th, thd, F, pole_mass: float, pole_length: float):
        """Barto's `(x_ddot, theta_ddot)` at pole angles th, rates thd and forces F (arrays)."""
        p = self.params
        total, ml = p.cart_mass + pole_mass, pole_mass * pole_length
        c, s = np.cos(th), np.sin(th)
        temp = (F + ml * thd * thd * s) / total
        thdd = (p.gravity * s - c * temp) / (pole_length * (4.0 / 3.0 - pole_mass * c * c / total))
        return temp - ml * thdd * c / total, thdd

    def _step_batch(
        self, S: np.ndarray, F: np.ndarray, pole_mass: float, pole_length: float, substeps: int = 1, rk4: bool = False
    ) -> np.ndarray:
        """Barto's equations over one control step for states (N, 4) and forces (N,) held over the step: `substeps`
        semi-implicit Euler steps of dt / substeps (velocities first, positions with the new velocities), or
        `substeps` classical Runge-Kutta steps (`rk4`)."""
        h = self.params.dt / substeps
        x, xd, th, thd = (S[:, i].copy() for i in range(4))
        for _ in range(substeps):
            if rk4:
                x, xd, th, thd = self._rk4(x, xd, th, thd, F, h, pole_mass, pole_length)
                continue
            xdd, thdd = self._accelerations(th, thd, F, pole_mass, pole_length)
            xd = xd + h * xdd
            thd = thd + h * thdd
            x = x + h * xd
            th = th + h * thd
        return np.stack([x, xd, th, thd], axis=1)

    def _rk4(self, x, xd, th, thd, F, h: float, pole_mass: float, pole_length: float):
        """One classical Runge-Kutta step of length h of `(x, x_dot, theta, theta_dot)' = (x_dot, x_ddot, theta_dot,
        theta_ddot)`."""

        def f(y):
            xdd, thdd = self._accelerations(y[2], y[3], F, pole_mass, pole_length)
            return (y[1], xdd, y[3], thdd)

        y = (x, xd, th, thd)
        k1 = f(y)
        k2 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k1)))
        k3 = f(tuple(a + 0.5 * h * b for a, b in zip(y, k2)))
        k4 = f(tuple(a + h * b for a, b in zip(y, k3)))
        return tuple(a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4))

    def _true_batch(self, S: np.ndarray, F: np.ndarray) -> np.ndarray:
        p = self.params
        return self._step_batch(S, F, p.pole_mass, p.pole_length, int(p.substeps), p.integrator == "rk4")

    def _force(self, actions, n: int) -> np.ndarray:
        a = np.asarray(actions, float).reshape(n, -1)[:, 0]
        return np.clip(a, -self.params.max_force, self.params.max_force)

    def true_step(self, state, action):
        S = np.asarray(state, float).reshape(1, 4)
        return self._true_batch(S, self._force(action, 1))[0]

    def true_step_batch(self, states, actions):
        S = np.atleast_2d(np.asarray(states, float))
        return self._true_batch(S, self._force(actions, len(S)))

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
        lo, hi = _cartpole_prior(self)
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
        lo, hi = self.model_box
        box_lo = lo if box_lo is None else np.asarray(box_lo, float)
        box_hi = hi if box_hi is None else np.asarray(box_hi, float)
        degree = self.NOMINAL_DEGREE if degree is None else int(degree)
        if degree < 0:
            raise ValueError(f"polynomial degree must be >= 0, got {degree}")
        p = self.params
        t_lo, t_hi = float(box_lo[2]), float(box_hi[2])
        if not (-np.pi / 2 < t_lo < t_hi < np.pi / 2):
            raise ValueError(f"the model box's theta range must lie in (-pi/2, pi/2), got [{t_lo}, {t_hi}]")
        thd_max = float(max(abs(box_lo[3]), abs(box_hi[3])))
        names = self.state_names
        fits, remainder = [], np.zeros(2)
        for j in range(2):

            def part(idx: int, j: int = j):
                return lambda theta: self._nominal_terms(theta)[j][idx]

            a = ChebyshevModel(part(0), t_lo, t_hi, degree=degree)
            g = ChebyshevModel(part(2), t_lo, t_hi, degree=degree)
            if degree >= 2:
                b = ChebyshevModel(part(1), t_lo, t_hi, degree=degree - 2)
                b_coef, xi_b = b.power_coefficients, b.remainder_bound
            else:
                th = np.linspace(t_lo, t_hi, DROPPED_TERM_POINTS)
                b_coef, xi_b = np.zeros(1), DROPPED_TERM_SAFETY * float(np.max(np.abs(part(1)(th))))
            fits.append((a.power_coefficients, b_coef, g.power_coefficients))
            remainder[j] = p.dt * (a.remainder_bound + xi_b * thd_max**2 + g.remainder_bound * p.max_force)

        def theta_terms(coef, scale: float, extra: tuple[int, ...] = (0, 0, 0, 0)) -> dict:
            # A_j, B_j are odd and g_j even in theta: the other parity's interpolation coefficients are rounding
            # noise (below PARITY_TOL of the largest), dropped so that the model keeps its degree
            top = float(np.max(np.abs(coef))) if len(coef) else 0.0
            return {
                (extra[0], extra[1], extra[2] + k, extra[3]): scale * float(c)
                for k, c in enumerate(coef)
                if abs(c) > max(1e-14, PARITY_TOL * top)
            }

        F, G = [], []
        for j, vel, pos in ((0, 1, 0), (1, 3, 2)):
            a_c, b_c, g_c = fits[j]
            v = {tuple(int(i == vel) for i in range(4)): 1.0}
            for key, c in theta_terms(a_c, p.dt).items():
                v[key] = v.get(key, 0.0) + c
            for key, c in theta_terms(b_c, p.dt, (0, 0, 0, 2)).items():
                v[key] = v.get(key, 0.0) + c
            x_pos = {tuple(int(i == pos) for i in range(4)): 1.0}
            for key, c in v.items():
                x_pos[key] = x_pos.get(key, 0.0) + p.dt * c
            F += [Polynomial.from_terms(x_pos, names), Polynomial.from_terms(v, names)]
            G += [
                (Polynomial.from_terms(theta_terms(g_c, p.dt * p.dt), names),),
                (Polynomial.from_terms(theta_terms(g_c, p.dt), names),),
            ]
        remainder = np.r_[remainder, np.zeros(self.uncertainty_dim - 2)]
        return NominalPolynomial(
            tuple(F),
            tuple(G),
            remainder,
            box_lo,
            box_hi,
            {"cheb_degree": degree, "cheb_interval": [t_lo, t_hi], "cheb_remainder_along_e": remainder.tolist()},
        )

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
        (MIN_NOISE_FRACTION) and, for DDPG-SOSP, the 4-D grid of the re-synthesis' model bound (BOUND_GRID) with re-synthesis off by default: the 4-D synthesis for the learned model does not certify a barrier yet (its first step comes
        back infeasible after 3-4 minutes per attempt), so DDPG-SOSP filters with the `admissible-planes` preset
        and counts every step it cannot certify (`--set barrier.resynthesize=true` tries the synthesis)."""
        out = {
            "model.action_mean_degree": ACTION_MEAN_DEGREE,
            "model.min_noise_fraction": MIN_NOISE_FRACTION,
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
        key = dataclasses.astuple(self.params)
        cached = _ADMISSIBLE.get(key)
        if cached is None:
            p = self.params
            cached = _ADMISSIBLE[key] = self.lqr_admissible_set(np.ones(4), p.invariant_lqr_r, p.invariant_w_bar)
        return cached[0].copy(), cached[1].copy()

    def lqr_admissible_set(self, q_diag, r: float, w_bar: float, max_steps: int = 300) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)`, `H s <= b`: the maximal robust output-admissible set of the nominal linearization under the
        LQR law of `Q = diag(q_diag)`, `R = r`, for the constraint box and `|F| <= max_force`, robust to both
        velocity increments in `[-w_bar, w_bar]` (ValueError from `robust_admissible_set` when there is none)."""
        p = self.params
        A, B = self.nominal_linearization()
        K, _ = dlqr(A, B, np.diag(np.asarray(q_diag, float)), np.array([[float(r)]]))
        C = np.vstack([np.diag(1.0 / p.limits), K / p.max_force])
        E = self.uncertainty_directions[:, :2]  # the velocity increments (the preset's disturbance model)
        return robust_admissible_set(A - B @ K, C, E, [float(w_bar)] * 2, max_steps=max_steps)

    def _admissible_preset(self) -> dict:
        H, b = self.admissible_halfplanes()
        p = self.params
        return {
            "name": "admissible-planes",
            "gamma": 1.0,
            "polynomials": [q.to_json() for q in halfplanes(H, b, self.state_names)],
            "certified_for": {
                "note": "fixed preset: the robust admissible set of the nominal model's "
                f"linearization under its LQR law (R = {p.invariant_lqr_r}), robust to "
                f"velocity increments of +-{p.invariant_w_bar}; the filter certifies each "
                "step for the learned model"
            },
        }

    def barrier_presets(self):
        lim = self.params.limits
        ellipsoid = Polynomial.from_terms(
            {
                (0, 0, 0, 0): 1.0,
                **{tuple(2 * int(i == k) for i in range(4)): -1.0 / float(lim[k]) ** 2 for k in range(4)},
            },
            self.state_names,
        )
        return {
            "admissible-planes": self._admissible_preset,
            # safe-control-gym's CBF candidate (safety_filters/cbf/cbf_utils.py, cbf_cartpole): the box's inscribed
            # ellipsoid, 0.308 of the box's volume; not certified for any model
            "scg-ellipsoid": {
                "name": "scg-ellipsoid",
                "gamma": 0.1,
                "polynomials": [ellipsoid.to_json()],
                "certified_for": {"note": "safe-control-gym's ellipsoid CBF candidate; not certified for any model"},
            },
        }
