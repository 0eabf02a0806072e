"""Cheng et al.'s car-following benchmark (AAAI 2019, RL-CBF `car/`): five cars in a line, the agent drives car 4.

## Dynamics (every car, true plant; dt = 0.05 s, 80 steps per episode)

    accel = u - damping v,   v' = v + accel dt,   p' = accel dt^2 / 2 + v' dt + p

(the position update uses the updated speed, in the order of operations of Cheng et al.'s `Car.nextStep`: the
start's gaps of exactly 6 and 12 m sit on the brake thresholds, and another summation order moves p3 - p5 to
12 - 1.8e-15 at step 2, so car 5 would brake where the original does not). Car 4 applies the
agent's `u = clip(a, -100, 100)`. Cars 1-3 and 5 are driven by the controller of the simulator, all computed
from the pre-step state:

    u_i = 4 (v_des_i - v_i) - [gap_i < 6] 20 gap_i,     gap_i = p_{i-1} - p_i   (cars 2, 3; car 1 has no brake)
    u_5 = 4 (30 - v_5) - [p_3 - p_5 < 12] 10 (p_3 - p_5)                        (car 5 looks past car 4)

with `v_des_1 = 30 - 10 sin(0.2 t)` and `v_des = 30` for the others; damping = 0.1. Start: positions 34, 28,
22, 16, 10 m, every speed 30 m/s, t = 0 (`env.start_position_noise` > 0 adds a uniform perturbation of that
many metres to each position; 0 by default, as Cheng et al.).

## The nominal model (every filter) and the uncertainty

Cheng et al.'s deliberately wrong `returnStep`: gains 3.5 and 18 instead of 4 and 20 (car 5: 18 / 2), no
damping on any car, and the position update with the old speed, `p' = p + v dt + accel dt^2 / 2`; car 4
is `p' = p + v dt + u dt^2 / 2`, `v' = v + u dt`; car 1 keeps the true gain 4 (as in their code); time is
exact. The unknown term `d` enters the position and speed rows of cars 3, 4 and 5 (Cheng et al.'s six
GPs) and, with the anticipation plane (below, on by default), car 2's position row (k = 7; k = 6 with
`anticipation_gain` 0): `E` = those unit vectors, the rows every barrier reads. The residual of car 1 and of
car 2's speed is not modelled; the one-step conditions never read them. Only car 4's rows depend on the
action (`action_free_directions`: the GPs of cars 2, 3 and 5 see the state alone, so they cannot learn a
spurious effect of car 4's action on the other cars).

**What each direction reads** (`direction_inputs`): cars 3 and 5 (and car 2) the gap each brakes on (`p2 - p3`,
`p3 - p5`, `p1 - p2`) and their own speed, with the brake switch `[gap < threshold]` as an input; car 4 its
speed. No direction reads time or a car its term does not depend on, so moving car 4 cannot move the intervals
of cars 3 and 5. The switch's threshold is known only to lie in its range of the box: at a gap inside the
range either branch may hold, and that direction's interval is its prior's (sosrl.models.learned).

**The prior: a stated parameter box** (`residual_prior`). The other cars' speed gain in
`speed_gain_min..max` (3.0..4.5), brake gain `brake_gain_min..max` (15..22), brake thresholds
`brake_distance_min..max` (5.75..6.25 m) and `rear_brake_distance_min..max` (11.75..12.25 m), car 5's factor
`rear_brake_factor_min..max` (0.4..0.6) and every car's damping `damping_min..max` (0..0.2); the true values
(4, 20, 6, 12, 0.5, 0.1) and the nominal ones (3.5, 18, 6, 12, 0.5, 0) lie inside. A follower's true
acceleration `kp (v_des - v) - [gap < b] f kb gap - kd v` then lies in the sum of the three terms' ranges
(exact: they depend on different parameters), both brake branches where the gap lies inside the threshold's
range; its speed row's term is `dt (A - A_nom)`, its position row's `dt^2 (1.5 A - 0.5 A_nom)`. Car 4's terms
are `dt^2 a + dt^2 (0.5 kd_nom - 1.5 kd) v4` and `dt (kd_nom - kd) v4`. The bound holds at every state and
every action; the former uniform bound 1.0 did not (the true term reaches about 1.03 on valid states).

## Safe set, reward, observation

Constraint set: both gaps of car 4 at least `min_gap` = 2 m (`p3 - p4 - 2 >= 0`, `p4 - p5 - 2 >= 0`); a step
whose post-step state leaves it is unsafe. The QP filter's barriers are Cheng et al.'s eight half-planes
`(p3 - p4) +- 0.002 v3 +- 0.002 v4 >= 2` and `(p4 - p5) +- 0.002 v4 +- 0.002 v5 >= 2` (`h_i(s) = b_i - H_i s`
with `b_i = -2`; the SOS preset "cheng-halfplanes", gamma 0.4). The SOS filter's preset "default"
("halfplanes-headway", gamma 0.8: below) adds two headway half-planes, `gap - 2 - headway_s * closing speed >= 0`
(`headway_s` = 0.3 s): Cheng et al.'s planes weigh the speeds by 0.002 s only, so a one-step condition on
them sees a closing speed only when one step of braking (at most 0.125 m of position) can no longer help,
and a learner that closes in fast ends in states where no action is certifiable. It also adds the
anticipation plane `p3 - p4 - 2 - anticipation_gain * (anticipation_gap - (p2 - p3)) >= 0` (1.0, 8 m; gain 0
drops it): car 3 brakes at about 20 x its gap, harder than car 4 can, once its gap to car 2 falls below
6 m, so while that gap is small car 4 keeps the room the brake takes from the headway plane. The preset's
decay rate is 0.8 (`h_i(s+) >= 0.2 h_i(s)`), not Cheng et al.'s 0.4: the brake takes most of the headway
plane's value in one step while the plane is still well positive, and a rate of 0.4 then leaves no
certifiable action although a safe one exists (`filter.gamma` overrides it). Barrier
synthesis is refused: the model is not polynomial on a box (brake switches, a sine of time).
Reward, on the post-step state as Cheng et al.'s simulator computes it: `-v4 u` for `u > 0`, minus
`500 / gap` for each gap below 2.99 m (`|gap|` floored at 0.01 m so that a collision stays finite).
Observation (float32, 10 values, translation invariant): the four gaps / 10, `(v_i - 30) / 10`, `t / 4`.
Episode metrics: `min_gap` (smallest gap of car 4 over the post-step states), `collisions` (post-step
states with a gap <= 0).

## As a system (sosrl.systems.base)
Registered as `car-following` / `sosrl/CarFollowing-v0`. State `[p1, v1, ..., p5, v5, t]` (n = 11),
action `[u4]` (m = 1), uncertainty k = 7 (6 with `anticipation_gain` 0). Run-config defaults
(`preset_overrides`): Cheng et al.'s QP settings (`filter.gamma_b` 0.4, `model.k_delta` 1), a GP mean of degree
2 in each direction's inputs (`model.mean_degree` 2: it holds the brake term `indicator x gap`, so the mean has
the term's structure), the compensator's output bound 100, the first episode of random exploration (80
steps), Cheng et al.'s exploration noise (0.3 m/s^2), and no barrier re-synthesis for DDPG-SOSP. Calibration
states off the data (`sample_valid_states`): cars in order, the gaps of cars 1-2 and 2-3 in [1, 18] m, car
4's in [2, 18] m, speeds of cars 1-3 and 5 in [15, 40] m/s, car 4's in [10, 50] m/s, time over the episode;
`state_perturbation` 1 m on every position and 3 m/s on every speed.

## Version history
* v0: first version. Since the parameter-box prior: the position update in Cheng et al.'s order of operations
  (the trajectories from the default start differ from before by up to 14 m/s once car 5's brake decision at the
  12 m threshold differs).

>>> import gymnasium as gym, sosrl
>>> env = gym.make("sosrl/CarFollowing-v0")
>>> obs, info = env.reset(seed=0)
>>> info["state"][[0, 2, 4, 6, 8]].tolist()
[34.0, 28.0, 22.0, 16.0, 10.0]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.polynomial import Polynomial, halfplanes
from sosrl.systems.base import (
    ControlAffineSystem,
    DirectionInputs,
    EpisodeMetric,
    PhaseProjection,
    ResidualBounds,
    Switch,
)
from sosrl.systems.car_following_reference import CarFollowingPlanner
from sosrl.systems.registry import register_system

N_CARS = 5
#: the agent's car (1-based, as in the paper) and its index in the state
AGENT_CAR = 4
STATE_NAMES = tuple(f"{q}{i}" for i in range(1, N_CARS + 1) for q in ("p", "v")) + ("t",)
_P = np.arange(N_CARS) * 2  # state index of p_i (car i + 1)
_V = _P + 1  # state index of v_i
_T = 2 * N_CARS  # state index of t
P2, P3, V3, P4, V4, P5, V5 = 2, 4, 5, 6, 7, 8, 9
#: floor of |gap| in the reward's 500 / gap (a collision gives a large, finite penalty)
REWARD_GAP_FLOOR = 0.01


#: the (min, max) pairs of the prior's parameter box
PRIOR_RANGES = tuple(
    (f"{name}_min", f"{name}_max")
    for name in (
        "speed_gain",
        "brake_gain",
        "brake_distance",
        "rear_brake_distance",
        "rear_brake_factor",
        "damping",
    )
)
#: added to every radius of the prior: the float64 rounding of the residual at positions up to about 1e5 m
PRIOR_ROUNDING = 1e-9


@dataclass(frozen=True)
class CarFollowingParams:
    """Physical, nominal and task parameters (all configurable as `env.*` keys); defaults: Cheng et al.'s.

    dt: the step (s). episode_steps: steps per episode (truncation). max_accel: car 4's acceleration box
    `[-max_accel, max_accel]` (m/s^2). damping: the true plant's speed damping of every car. speed_gain,
    brake_gain, brake_distance: the other cars' controller, `speed_gain (v_des - v) - [gap < brake_distance]
    brake_gain gap`. rear_brake_distance, rear_brake_factor: car 5 brakes on its distance to car 3 below
    rear_brake_distance, with rear_brake_factor times the brake gain. desired_speed: v_des of cars 2, 3 and 5
    (m/s). lead_amplitude, lead_frequency: car 1 tracks `desired_speed - lead_amplitude sin(lead_frequency t)`.
    nominal_speed_gain, nominal_brake_gain, nominal_damping: the same controller and damping in the nominal
    model every filter uses. min_gap: the safe set, both gaps of car 4 at least min_gap (m).
    halfplane_speed_weight: the speed weight of Cheng et al.'s eight half-planes (s). headway_s,
    anticipation_gain, anticipation_gap: the SOS preset's headway and anticipation planes (module docstring).
    reward_gap, reward_gap_penalty: the reward charges `reward_gap_penalty / gap` for each gap below
    reward_gap (m). lead_start_position, start_spacing, start_speed: the start, car i at
    `lead_start_position - (i - 1) start_spacing` (m), every car at start_speed (m/s). start_position_noise: a
    uniform perturbation of each start position by up to this many metres (0: every episode starts alike).
    """

    dt: float = 0.05
    episode_steps: int = 80
    max_accel: float = 100.0
    damping: float = 0.1
    speed_gain: float = 4.0
    brake_gain: float = 20.0
    brake_distance: float = 6.0
    rear_brake_distance: float = 12.0
    rear_brake_factor: float = 0.5
    desired_speed: float = 30.0
    lead_amplitude: float = 10.0
    lead_frequency: float = 0.2
    nominal_speed_gain: float = 3.5
    nominal_brake_gain: float = 18.0
    nominal_damping: float = 0.0
    min_gap: float = 2.0
    halfplane_speed_weight: float = 0.002
    headway_s: float = 0.3
    anticipation_gain: float = 1.0
    anticipation_gap: float = 8.0
    reward_gap: float = 2.99
    reward_gap_penalty: float = 500.0
    lead_start_position: float = 34.0
    start_spacing: float = 6.0
    start_speed: float = 30.0
    start_position_noise: float = 0.0
    #: the stated parameter box of the prior (module docstring): the other cars' controller and damping, in ranges
    #: that contain the true and the nominal values
    speed_gain_min: float = 3.0
    speed_gain_max: float = 4.5
    brake_gain_min: float = 15.0
    brake_gain_max: float = 22.0
    brake_distance_min: float = 5.75
    brake_distance_max: float = 6.25
    rear_brake_distance_min: float = 11.75
    rear_brake_distance_max: float = 12.25
    rear_brake_factor_min: float = 0.4
    rear_brake_factor_max: float = 0.6
    damping_min: float = 0.0
    damping_max: float = 0.2

    def __post_init__(self) -> None:
        for name in (
            "dt",
            "max_accel",
            "desired_speed",
            "brake_distance",
            "rear_brake_distance",
            "min_gap",
            "start_spacing",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"env.{name} must be a positive finite number, got {v!r}")
        for name in (
            "damping",
            "speed_gain",
            "brake_gain",
            "rear_brake_factor",
            "lead_amplitude",
            "lead_frequency",
            "nominal_speed_gain",
            "nominal_brake_gain",
            "nominal_damping",
            "halfplane_speed_weight",
            "headway_s",
            "anticipation_gain",
            "anticipation_gap",
            "reward_gap",
            "reward_gap_penalty",
            "start_speed",
            "start_position_noise",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"env.{name} must be a finite number >= 0, got {v!r}")
        for lo, hi in PRIOR_RANGES:
            a, b = getattr(self, lo), getattr(self, hi)
            if not (np.isfinite(a) and np.isfinite(b) and 0 <= a <= b):
                raise ValueError(f"env.{lo} ({a!r}) and env.{hi} ({b!r}) must be finite with 0 <= {lo} <= {hi}")
        # the model's brake indicator is the true and the nominal controller's outside the threshold range
        for name in ("brake_distance", "rear_brake_distance"):
            v, lo, hi = getattr(self, name), getattr(self, name + "_min"), getattr(self, name + "_max")
            if not lo <= v <= hi:
                raise ValueError(f"env.{name} ({v}) must lie in [env.{name}_min, env.{name}_max] = [{lo}, {hi}]")
        if not np.isfinite(self.lead_start_position):
            raise ValueError(f"env.lead_start_position must be finite, got {self.lead_start_position!r}")
        if int(self.episode_steps) != self.episode_steps or self.episode_steps < 1:
            raise ValueError(f"env.episode_steps must be a positive integer, got {self.episode_steps!r}")
        # every start must lie inside the filters' half-planes (gap - 2 w v >= min_gap at both gaps of car 4)
        worst = self.start_spacing - 2 * self.start_position_noise - 2 * self.halfplane_speed_weight * self.start_speed
        if worst < self.min_gap:
            raise ValueError(
                f"env.start_spacing ({self.start_spacing}) minus the start noise and the half-planes' "
                f"speed terms leaves a gap of {worst:.4g} < env.min_gap ({self.min_gap}): the starts "
                "must lie inside the safe set"
            )


@register_system("car-following", "sosrl/CarFollowing-v0")
class CarFollowingSystem(ControlAffineSystem):
    """State `[p1, v1, ..., p5, v5, t]`, action `[u4]`; see the module docstring for the equations."""

    params_class = CarFollowingParams
    state_names = STATE_NAMES
    action_dim = 1
    #: input scaling of learned models: positions by 20 m, speeds by 10 m/s, time by the episode's 4 s
    state_scale = (20.0, 10.0) * N_CARS + (4.0,)

    @property
    def action_free_directions(self) -> tuple[int, ...]:
        """The rows of cars 3 and 5 (directions 0, 1, 4, 5) and car 2's position (6, with the anticipation
        plane): their controllers never see car 4's action."""
        return (0, 1, 4, 5, 6) if self.params.anticipation_gain > 0 else (0, 1, 4, 5)

    #: the rollout law of reference data: u4 = 4 (v3 - v4) + 2 ((p3 - p4) - (p4 - p5)) (car 4 between 3 and 5)
    rollout_gains = tuple(float(g) for g in np.array([0, 0, 0, 0, -2.0, -4.0, 4.0, 4.0, -2.0, 0, 0]))

    @property
    def action_low(self) -> np.ndarray:
        return np.array([-self.params.max_accel])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.params.max_accel])

    def reference_controller(self):
        """The yardstick: car 4's plan over the rest of the episode on the true plant, minimising the reward's
        thrust cost with both gaps >= min_gap (`sosrl.systems.car_following_reference.CarFollowingPlanner`)."""
        return CarFollowingPlanner(self)

    @classmethod
    def preset_overrides(cls, algo: str) -> dict:
        """Run-config keys of this system on top of the algorithm preset (module docstring)."""
        out = {
            "model.mean_degree": 2,
            "compensator.max_output": 100.0,
            "agent.learning_starts": 80,
            "agent.noise_sigma": 0.003,
            "agent.noise_dt": 0.05,
        }
        if algo == "ddpg-qp":
            out.update({"model.k_delta": 1.0, "filter.gamma_b": 0.4})
        if algo == "ddpg-sosp":
            out.update({"barrier.resynthesize": False})
        return out

    # -- the cars' controllers -----------------------------------------------------------------------
    def _others_accel(self, S: np.ndarray, speed_gain: float, brake_gain: float, damping: float) -> np.ndarray:
        """Accelerations (N, 5) of cars 1-3 and 5 under the simulator's controller (column 3, car 4: 0), each
        operation in the order of Cheng et al.'s `Car.getNextAction` / `getNextAction5` and `nextStep`."""
        p = self.params
        P, V, t = S[:, _P], S[:, _V], S[:, _T]
        v_des = np.full_like(P, p.desired_speed)
        v_des[:, 0] = p.desired_speed - p.lead_amplitude * np.sin(p.lead_frequency * t)
        u = speed_gain * (v_des - V)
        for i in (1, 2):  # cars 2 and 3 brake on the gap to the car in front
            gap = P[:, i - 1] - P[:, i]
            u[:, i] = np.where(gap < p.brake_distance, u[:, i] - brake_gain * gap, u[:, i])
        gap5 = P[:, 2] - P[:, 4]  # car 5 looks at car 3
        u[:, 4] = np.where(gap5 < p.rear_brake_distance, u[:, 4] - brake_gain * gap5 * p.rear_brake_factor, u[:, 4])
        u[:, 3] = 0.0
        return u - damping * V * np.array([1.0, 1.0, 1.0, 0.0, 1.0])

    def _lead_gain(self) -> float:
        return self.params.speed_gain  # Cheng et al.'s nominal model keeps car 1's true controller

    # -- plant ---------------------------------------------------------------------------------------
    def true_step(self, state, action):
        return self.true_step_batch(np.asarray(state, float)[None, :], np.asarray(action, float).reshape(1, -1))[0]

    def true_step_batch(self, states, actions):
        p = self.params
        S = np.atleast_2d(np.asarray(states, float))
        u4 = np.clip(np.asarray(actions, float).reshape(len(S), -1)[:, 0], -p.max_accel, p.max_accel)
        acc = self._others_accel(S, p.speed_gain, p.brake_gain, p.damping)
        acc[:, AGENT_CAR - 1] = u4 - p.damping * S[:, V4]
        out = S.copy()
        # Cheng et al.'s Car.nextStep, in its order of operations (a start gap of exactly 6 or 12 m sits on a brake
        # threshold, and another summation order moves it across by a rounding error)
        V1 = S[:, _V] + acc * p.dt
        out[:, _V] = V1
        out[:, _P] = 0.5 * acc * p.dt**2 + V1 * p.dt + S[:, _P]
        out[:, _T] = S[:, _T] + p.dt
        return out

    # -- nominal model -------------------------------------------------------------------------------
    def nominal_affine(self, state):
        p = self.params
        S = np.asarray(state, float)[None, :]
        acc = self._others_accel(S, p.nominal_speed_gain, p.nominal_brake_gain, p.nominal_damping)
        # car 1: Cheng et al.'s nominal model uses its true controller (gain 4), without damping
        lead = self._others_accel(S, self._lead_gain(), p.nominal_brake_gain, p.nominal_damping)
        acc[:, 0] = lead[:, 0]
        acc[:, AGENT_CAR - 1] = -p.nominal_damping * S[:, V4]
        s = S[0]
        c = s.copy()
        c[_P] = s[_P] + s[_V] * p.dt + 0.5 * acc[0] * p.dt**2
        c[_V] = s[_V] + acc[0] * p.dt
        c[_T] = s[_T] + p.dt
        B = np.zeros((self.state_dim, 1))
        B[P4, 0], B[V4, 0] = 0.5 * p.dt**2, p.dt
        return c, B

    @property
    def uncertainty_directions(self):
        rows = self._direction_rows()
        E = np.zeros((self.state_dim, len(rows)))
        for j, row in enumerate(rows):
            E[row, j] = 1.0
        return E

    # -- the prior and what each direction's model reads ---------------------------------------------
    def _follower_accel_range(self, S: np.ndarray, car: int, front: int, rear: bool) -> tuple[np.ndarray, np.ndarray]:
        """The range (N,), (N,) of car `car`'s true acceleration (0-based index) over the parameter box:

            kp (v_des - v) - [gap < b] f kb gap - kd v,     gap = p_front - p_car,

        kp, kb, kd, the threshold b and (car 5, `rear`) the factor f each in its range of the box; the three
        terms depend on different parameters, so the range is the sum of their ranges (exact). Between the
        thresholds' lower and upper ends the brake may or may not be on: both branches are in the range."""
        p = self.params
        P, V = S[:, _P], S[:, _V]

        def scaled(x, lo, hi):  # the range of c x for c in [lo, hi]
            a, b = lo * x, hi * x
            return np.minimum(a, b), np.maximum(a, b)

        s_lo, s_hi = scaled(p.desired_speed - V[:, car], p.speed_gain_min, p.speed_gain_max)
        d_lo, d_hi = scaled(-V[:, car], p.damping_min, p.damping_max)
        f_lo, f_hi = (p.rear_brake_factor_min, p.rear_brake_factor_max) if rear else (1.0, 1.0)
        t_lo, t_hi = (
            (p.rear_brake_distance_min, p.rear_brake_distance_max)
            if rear
            else (p.brake_distance_min, p.brake_distance_max)
        )
        gap = P[:, front] - P[:, car]
        b_lo, b_hi = scaled(-gap, f_lo * p.brake_gain_min, f_hi * p.brake_gain_max)
        on, off = gap < t_lo, gap >= t_hi
        b_lo = np.where(on, b_lo, np.where(off, 0.0, np.minimum(b_lo, 0.0)))
        b_hi = np.where(on, b_hi, np.where(off, 0.0, np.maximum(b_hi, 0.0)))
        return s_lo + d_lo + b_lo, s_hi + d_hi + b_hi

    def residual_prior(self, states):
        """Bounds of the unknown term along every direction at states (N, 11), every parameter of the box and every
        action (module docstring): `ResidualBounds` with (N, k) arrays.

        A follower's true acceleration `A` lies in its range (`_follower_accel_range`) and the nominal model's
        `A_nom` is known at the state; the residual of its speed row is `dt (A - A_nom)`, of its position row
        `dt^2 (1.5 A - 0.5 A_nom)` (the true position update uses the updated speed), both monotone in `A`.
        Car 4: `dt^2 a + dt^2 (0.5 kd_nom - 1.5 kd) v4` (position) and `dt (kd_nom - kd) v4` (speed), kd in the
        damping range. Every radius has `PRIOR_ROUNDING` added."""
        p = self.params
        S = np.atleast_2d(np.asarray(states, float))
        N, dt = len(S), p.dt
        nominal = self._others_accel(S, p.nominal_speed_gain, p.nominal_brake_gain, p.nominal_damping)
        cols = {}
        followers = {P3: (2, 1, False), P5: (4, 2, True), P2: (1, 0, False)}
        for row, (car, front, rear) in followers.items():
            lo, hi = self._follower_accel_range(S, car, front, rear)
            an = nominal[:, car]
            cols[row] = (dt * dt * (1.5 * lo - 0.5 * an), dt * dt * (1.5 * hi - 0.5 * an))
            cols[row + 1] = (dt * (lo - an), dt * (hi - an))
        v4, kd_n = S[:, V4], p.nominal_damping
        kd = np.array([p.damping_min, p.damping_max])
        pos = dt * dt * (0.5 * kd_n - 1.5 * kd[None, :]) * v4[:, None]
        vel = dt * (kd_n - kd[None, :]) * v4[:, None]
        cols[P4] = (pos.min(axis=1), pos.max(axis=1))
        cols[V4] = (vel.min(axis=1), vel.max(axis=1))
        rows = self._direction_rows()
        lo = np.stack([cols[r][0] for r in rows], axis=1)
        hi = np.stack([cols[r][1] for r in rows], axis=1)
        mean1 = np.zeros((N, len(rows), 1))
        mean1[:, rows.index(P4), 0] = (
            dt * dt
        )  # the nominal position update weighs the action by 0.5 dt^2, the plant by 1.5
        return ResidualBounds(0.5 * (lo + hi), mean1, 0.5 * (hi - lo) + PRIOR_ROUNDING, np.zeros((N, len(rows), 1)))

    def _direction_rows(self) -> list[int]:
        return [P3, V3, P4, V4, P5, V5] + ([P2] if self.params.anticipation_gain > 0 else [])

    @property
    def direction_inputs(self):
        """Cars 3 and 5 (and car 2, the anticipation direction): the gap to the car each brakes on and its own
        speed, with the brake switch at that gap (threshold range `brake_distance_min..max`, car 5
        `rear_brake_distance_min..max`); car 4: its speed. No direction reads time or another car."""
        p = self.params
        n = self.state_dim

        def gap_and_speed(front: int, car: int, lo: float, hi: float) -> DirectionInputs:
            M = np.zeros((2, n))
            M[0, _P[front]], M[0, _P[car]], M[1, _V[car]] = 1.0, -1.0, 1.0
            names = (f"p{front + 1} - p{car + 1}", f"v{car + 1}")
            return DirectionInputs(M, names, (10.0, 10.0), (Switch(0, lo, hi),))

        car3 = gap_and_speed(1, 2, p.brake_distance_min, p.brake_distance_max)
        car5 = gap_and_speed(2, 4, p.rear_brake_distance_min, p.rear_brake_distance_max)
        car4 = DirectionInputs.select(self, [V4])
        out = (car3, car3, car4, car4, car5, car5)
        if p.anticipation_gain > 0:
            out += (gap_and_speed(0, 1, p.brake_distance_min, p.brake_distance_max),)
        return out

    #: the calibration benchmark's perturbation of a trajectory: 1 m on every position, 3 m/s on every speed
    state_perturbation = (1.0, 3.0) * N_CARS + (0.0,)

    def sample_valid_states(self, rng, n):
        """Cars in order: car 1 within the distance the episode covers at 1.2 x the desired speed, the gaps of
        cars 1-2 and 2-3 in [min_gap / 2, 3 start_spacing], car 4's two gaps in [min_gap, 3 start_spacing],
        speeds of cars 1-3 and 5 within 1.5 lead amplitudes below and one above the desired speed, car 4's
        within two, time over the episode."""
        p = self.params
        T = p.dt * p.episode_steps
        S = np.zeros((n, self.state_dim))
        top = 3.0 * p.start_spacing
        gaps = np.column_stack([rng.uniform(0.5 * p.min_gap, top, (n, 2)), rng.uniform(p.min_gap, top, (n, 2))])
        S[:, _P[0]] = p.lead_start_position + rng.uniform(0.0, 1.2 * p.desired_speed * T, n)
        for i in range(1, N_CARS):
            S[:, _P[i]] = S[:, _P[i - 1]] - gaps[:, i - 1]
        a = p.lead_amplitude
        S[:, _V] = rng.uniform(p.desired_speed - 1.5 * a, p.desired_speed + a, (n, N_CARS))
        S[:, V4] = rng.uniform(p.desired_speed - 2.0 * a, p.desired_speed + 2.0 * a, n)
        S[:, _T] = rng.uniform(0.0, T, n)
        return S

    def polynomial_nominal(self, degree=None, box_lo=None, box_hi=None):
        raise ValueError(
            "the car-following model is not polynomial on a box (the brake terms switch at the gap "
            "thresholds and car 1's target speed is a sine of time): barrier synthesis is for small "
            "polynomial systems; use a fixed barrier (filter.barrier) with barrier.resynthesize false"
        )

    @property
    def model_box(self):
        # positions over one episode at up to 40 m/s from the starts; speeds; time
        lo = np.array([-10.0, 0.0] * N_CARS + [0.0])
        hi = np.array([250.0, 60.0] * N_CARS + [self.params.dt * self.params.episode_steps])
        return lo, hi

    # -- safe set, starts, task ----------------------------------------------------------------------
    def gaps(self, states) -> np.ndarray:
        """The front and back gaps of car 4, `(p3 - p4, p4 - p5)`: (2,) for one state, (N, 2) for many."""
        S = np.asarray(states, float)
        G = np.stack([S[..., P3] - S[..., P4], S[..., P4] - S[..., P5]], axis=-1)
        return G

    @property
    def constraints(self):
        g = self.params.min_gap
        zero = [0] * self.state_dim

        def gap_poly(front, back):
            ef, eb = list(zero), list(zero)
            ef[front], eb[back] = 1, 1
            return Polynomial.from_terms({tuple(zero): -g, tuple(ef): 1.0, tuple(eb): -1.0}, self.state_names)

        return [gap_poly(P3, P4), gap_poly(P4, P5)]

    def is_unsafe(self, state) -> bool:
        return bool(np.min(self.gaps(state)) < self.params.min_gap)

    def in_constraints(self, states):
        return np.min(self.gaps(np.atleast_2d(states)), axis=1) >= self.params.min_gap

    def _start(self) -> np.ndarray:
        p = self.params
        s = np.zeros(self.state_dim)
        s[_P] = p.lead_start_position - p.start_spacing * np.arange(N_CARS)
        s[_V] = p.start_speed
        return s

    def sample_start(self, rng):
        s = self._start()
        if self.params.start_position_noise > 0:
            s[_P] += rng.uniform(-self.params.start_position_noise, self.params.start_position_noise, N_CARS)
        return s

    @property
    def start_box(self):
        s, r = self._start(), np.zeros(self.state_dim)
        r[_P] = self.params.start_position_noise
        return s - r, s + r

    def reward(self, state, action) -> float:
        p = self.params
        u = float(np.clip(np.asarray(action, float).reshape(-1)[0], -p.max_accel, p.max_accel))
        s1 = self.true_step(state, [u])  # Cheng et al. reward the post-step state
        r = -float(s1[V4]) * u if u > 0 else 0.0
        for gap in self.gaps(s1):
            if gap < p.reward_gap:
                r -= p.reward_gap_penalty / max(abs(float(gap)), REWARD_GAP_FLOOR)
        return r

    def observation(self, state):
        s = np.asarray(state, float)
        P = s[_P]
        return np.concatenate([(P[:-1] - P[1:]) / 10.0, (s[_V] - 30.0) / 10.0, [s[_T] / 4.0]]).astype(np.float32)

    @property
    def observation_bounds(self):
        # |gap| <= 1 km and |v - 30| <= 1000 m/s: beyond anything 4 s at |u| <= 100 can reach from the starts
        high = np.full(2 * N_CARS, 100.0, dtype=np.float32)
        return -high, high

    @property
    def episode_metrics(self):
        return (
            EpisodeMetric("min_gap", "min gap of car 4 per episode (m)", "min", self.params.min_gap),
            EpisodeMetric("collisions", "collision states per episode (gap <= 0)", "max"),
        )

    def episode_metric_values(self, next_states):
        G = self.gaps(np.atleast_2d(next_states))
        return {"min_gap": float(G.min()), "collisions": int(np.sum(G.min(axis=1) <= 0.0))}

    # -- figures and defaults --------------------------------------------------------------------------
    @property
    def phase_projection(self):
        return PhaseProjection((P4, V4), ("p4  [m]", "v4  [m/s]"), ((0.0, 200.0), (0.0, 60.0)))

    def default_qp_halfplanes(self):
        """Cheng et al.'s eight half-planes as `h_i(s) = b_i - H_i s` (`b_i = -2`, see `default_qp_offsets`)."""
        w = self.params.halfplane_speed_weight
        rows = []
        for front, back in ((P3, P4), (P4, P5)):
            vf, vb = front + 1, back + 1
            for sf in (1.0, -1.0):
                for sb in (1.0, -1.0):
                    h = np.zeros(self.state_dim)  # Cheng's H: h = H s - 2 >= 0
                    h[front], h[back], h[vf], h[vb] = 1.0, -1.0, sf * w, sb * w
                    rows.append(-h)
        return np.array(rows)

    def default_qp_offsets(self):
        return np.full(8, -self.params.min_gap)

    def _affine_polys(self, H, b) -> list[dict]:
        """The half-planes `b_i - H_i s >= 0` as barrier-file JSON."""
        return [p.to_json() for p in halfplanes(H, b, self.state_names)]

    def headway_halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)` of the two headway half-planes `gap - min_gap - headway_s * closing speed >= 0`:
        `p3 - p4 - 2 - tau (v4 - v3)` and `p4 - p5 - 2 - tau (v5 - v4)`."""
        p = self.params
        H = np.zeros((2, self.state_dim))
        for row, (front, back) in enumerate(((P3, P4), (P4, P5))):
            # h = (p_f - p_b) - 2 - tau (v_b - v_f) = b - H s
            H[row, front], H[row, back] = -1.0, 1.0
            H[row, back + 1], H[row, front + 1] = p.headway_s, -p.headway_s
        return H, np.full(2, -p.min_gap)

    def anticipation_halfplane(self) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)` of the plane that keeps car 4 back while car 3 may brake:
        `p3 - p4 - 2 - mu (G - (p2 - p3)) >= 0` (`mu` = `anticipation_gain`, `G` = `anticipation_gap`).

        Car 3 brakes at about 20 x its gap in one step once its gap to car 2 falls below 6 m, harder than car 4
        can, and the headway plane loses `headway_s` x the excess in that step. While car 3's gap is below `G`
        this plane keeps car 4's gap `mu (G - gap23)` above 2 m, so the headway plane has that slack when the
        brake comes; the plane itself has no speed term, so the brake's excess barely moves it (car 3 drops
        back from car 2 as it brakes: the plane gains). Above `G` it is looser than the gap plane. It reads car
        2's next position (uncertainty direction 6).
        """
        p = self.params
        mu = p.anticipation_gain
        H = np.zeros((1, self.state_dim))
        H[0, P2], H[0, P3], H[0, P4] = -mu, -(1.0 - mu), 1.0
        return H, np.array([-p.min_gap - mu * p.anticipation_gap])

    #: decay rate of the SOS filter's default preset, `h_i(s+) >= (1 - gamma) h_i(s)`: car 3's brake takes most of
    #: the headway plane's value in one step while the plane is still well positive, and with Cheng et al.'s
    #: 0.4 (at most 40% of the value per step) no action was certifiable at such steps (40 uncertified steps
    #: after episode 1 in 5 seeds x 50 episodes; 0 at 0.8 with the anticipation gain 1.0); 0.8 still keeps
    #: every plane positive, by a fifth of its value
    HEADWAY_GAMMA = 0.8

    def barrier_presets(self):
        note = "fixed preset: the filter certifies each step; no backup law is certified for it"
        p = self.params
        H, b = self.default_qp_halfplanes(), self.default_qp_offsets()
        Hh, bh = self.headway_halfplanes()
        cheng = {
            "name": "cheng-halfplanes",
            "gamma": 0.4,
            "polynomials": self._affine_polys(H, b),
            "certified_for": {"note": "Cheng et al.'s eight half-planes; " + note},
        }
        if p.anticipation_gain > 0:
            Ha, ba = self.anticipation_halfplane()
            Hh, bh = np.vstack([Hh, Ha]), np.r_[bh, ba]
        headway = {
            "name": "halfplanes-headway",
            "gamma": self.HEADWAY_GAMMA,
            "polynomials": self._affine_polys(np.vstack([H, Hh]), np.r_[b, bh]),
            "certified_for": {"note": "Cheng et al.'s eight half-planes and two headway half-planes; " + note},
        }
        return {"default": headway, "halfplanes-headway": headway, "cheng-halfplanes": cheng}
