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

import numpy as np

from sosrl.polynomial import Polynomial
from sosrl.systems import car_following_model, car_following_sets
from sosrl.systems.base import (
    ControlAffineSystem,
    EpisodeMetric,
    PhaseProjection,
    scalar_actions,
    symmetric_box,
)
from sosrl.systems.car_following_model import others_accel
from sosrl.systems.car_following_params import (  # noqa: F401 - re-exported
    _P,
    _T,
    _V,
    AGENT_CAR,
    N_CARS,
    P2,
    P3,
    P4,
    P5,
    PRIOR_RANGES,
    PRIOR_ROUNDING,
    REWARD_GAP_FLOOR,
    STATE_NAMES,
    V3,
    V4,
    V5,
    CarFollowingParams,
)
from sosrl.systems.car_following_reference import CarFollowingPlanner
from sosrl.systems.registry import register_system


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
    def action_box(self):
        return symmetric_box(self.params.max_accel)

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
            # the training reward in hundreds: the gap penalty is 500 / gap per step (docs/systems/car-following.md)
            "agent.reward_scale": 0.01,
        }
        if algo == "ddpg-qp":
            out.update({"model.k_delta": 1.0, "filter.gamma_b": 0.4})
        if algo == "ddpg-sosp":
            out.update({"barrier.resynthesize": False})
        return out

    # -- the cars' controllers (`others_accel`, sosrl.systems.car_following_model) ------------------------
    def _lead_gain(self) -> float:
        return self.params.speed_gain  # Cheng et al.'s nominal model keeps car 1's true controller

    # -- plant ---------------------------------------------------------------------------------------
    def true_step(self, state, action):
        return self.true_step_batch(np.asarray(state, float)[None, :], np.asarray(action, float).reshape(1, -1))[0]

    def true_step_batch(self, states, actions):
        p = self.params
        S = np.atleast_2d(np.asarray(states, float))
        u4 = scalar_actions(actions, len(S), p.max_accel)
        acc = others_accel(p, S, p.speed_gain, p.brake_gain, p.damping)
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
        acc = others_accel(p, S, p.nominal_speed_gain, p.nominal_brake_gain, p.nominal_damping)
        # car 1: Cheng et al.'s nominal model uses its true controller (gain 4), without damping
        lead = others_accel(p, S, self._lead_gain(), p.nominal_brake_gain, p.nominal_damping)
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
    def residual_prior(self, states):
        """Bounds of the unknown term along every direction at states (N, 11), every parameter of the box and every
        action (module docstring; `sosrl.systems.car_following_model.residual_prior`): `ResidualBounds` (N, k)."""
        return car_following_model.residual_prior(self, states)

    def _direction_rows(self) -> list[int]:
        return [P3, V3, P4, V4, P5, V5] + ([P2] if self.params.anticipation_gain > 0 else [])

    @property
    def direction_inputs(self):
        """Cars 3 and 5 (and car 2, the anticipation direction): the gap to the car each brakes on and its own
        speed, with the brake switch at that gap (threshold range `brake_distance_min..max`, car 5
        `rear_brake_distance_min..max`); car 4: its speed. No direction reads time or another car."""
        return car_following_model.direction_inputs(self)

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
        u = float(scalar_actions(action, 1, p.max_accel)[0])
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
        return car_following_sets.cheng_halfplanes(self)

    def default_qp_offsets(self):
        return np.full(8, -self.params.min_gap)

    def headway_halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)` of the two headway half-planes `gap - min_gap - headway_s * closing speed >= 0`:
        `p3 - p4 - 2 - tau (v4 - v3)` and `p4 - p5 - 2 - tau (v5 - v4)`."""
        return car_following_sets.headway_halfplanes(self)

    def anticipation_halfplane(self) -> tuple[np.ndarray, np.ndarray]:
        """`(H, b)` of the plane that keeps car 4 back while car 3 may brake:
        `p3 - p4 - 2 - mu (G - (p2 - p3)) >= 0` (`mu` = `anticipation_gain`, `G` = `anticipation_gap`; why:
        `sosrl.systems.car_following_sets.anticipation_halfplane`)."""
        return car_following_sets.anticipation_halfplane(self)

    #: decay rate of the SOS filter's default preset, `h_i(s+) >= (1 - gamma) h_i(s)`: car 3's brake takes most of
    #: the headway plane's value in one step while the plane is still well positive, and with Cheng et al.'s
    #: 0.4 (at most 40% of the value per step) no action was certifiable at such steps (40 uncertified steps
    #: after episode 1 in 5 seeds x 50 episodes; 0 at 0.8 with the anticipation gain 1.0); 0.8 still keeps
    #: every plane positive, by a fifth of its value
    HEADWAY_GAMMA = 0.8

    def barrier_presets(self):
        return car_following_sets.barrier_presets(self)
