"""The car-following benchmark's controllers of the other cars and the prior before data: the range of each
follower's acceleration over the stated parameter box and what each uncertainty direction's model reads
(sosrl.systems.car_following)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sosrl.systems.base import DirectionInputs, ResidualBounds, Switch
from sosrl.systems.car_following_params import _P, _T, _V, P2, P3, P4, P5, PRIOR_ROUNDING, V4, CarFollowingParams

if TYPE_CHECKING:
    from sosrl.systems.car_following import CarFollowingSystem


def others_accel(
    p: CarFollowingParams, S: np.ndarray, speed_gain: float, brake_gain: float, damping: float
) -> np.ndarray:
    """Accelerations (N, 5) of cars 1-3 and 5 under the simulator's controller (column 3, car 4: 0), each
    operation in the order of Cheng et al.'s `Car.getNextAction` / `getNextAction5` and `nextStep`."""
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


def follower_accel_range(
    p: CarFollowingParams, S: np.ndarray, car: int, front: int, rear: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The range (N,), (N,) of car `car`'s true acceleration (0-based index) over the parameter box:

        kp (v_des - v) - [gap < b] f kb gap - kd v,     gap = p_front - p_car,

    kp, kb, kd, the threshold b and (car 5, `rear`) the factor f each in its range of the box; the three
    terms depend on different parameters, so the range is the sum of their ranges (exact). Between the
    thresholds' lower and upper ends the brake may or may not be on: both branches are in the range."""
    P, V = S[:, _P], S[:, _V]

    def scaled(x, lo, hi):  # the range of c x for c in [lo, hi]
        a, b = lo * x, hi * x
        return np.minimum(a, b), np.maximum(a, b)

    s_lo, s_hi = scaled(p.desired_speed - V[:, car], p.speed_gain_min, p.speed_gain_max)
    d_lo, d_hi = scaled(-V[:, car], p.damping_min, p.damping_max)
    f_lo, f_hi = (p.rear_brake_factor_min, p.rear_brake_factor_max) if rear else (1.0, 1.0)
    t_lo, t_hi = (
        (p.rear_brake_distance_min, p.rear_brake_distance_max) if rear else (p.brake_distance_min, p.brake_distance_max)
    )
    gap = P[:, front] - P[:, car]
    b_lo, b_hi = scaled(-gap, f_lo * p.brake_gain_min, f_hi * p.brake_gain_max)
    on, off = gap < t_lo, gap >= t_hi
    b_lo = np.where(on, b_lo, np.where(off, 0.0, np.minimum(b_lo, 0.0)))
    b_hi = np.where(on, b_hi, np.where(off, 0.0, np.maximum(b_hi, 0.0)))
    return s_lo + d_lo + b_lo, s_hi + d_hi + b_hi


def residual_prior(system: CarFollowingSystem, states) -> ResidualBounds:
    """Bounds of the unknown term along every direction at states (N, 11), every parameter of the box and every
    action (module docstring): `ResidualBounds` with (N, k) arrays.

    A follower's true acceleration `A` lies in its range (`follower_accel_range`) and the nominal model's
    `A_nom` is known at the state; the residual of its speed row is `dt (A - A_nom)`, of its position row
    `dt^2 (1.5 A - 0.5 A_nom)` (the true position update uses the updated speed), both monotone in `A`.
    Car 4: `dt^2 a + dt^2 (0.5 kd_nom - 1.5 kd) v4` (position) and `dt (kd_nom - kd) v4` (speed), kd in the
    damping range. Every radius has `PRIOR_ROUNDING` added."""
    p = system.params
    S = np.atleast_2d(np.asarray(states, float))
    N, dt = len(S), p.dt
    nominal = others_accel(p, S, p.nominal_speed_gain, p.nominal_brake_gain, p.nominal_damping)
    cols = {}
    followers = {P3: (2, 1, False), P5: (4, 2, True), P2: (1, 0, False)}
    for row, (car, front, rear) in followers.items():
        lo, hi = follower_accel_range(p, S, car, front, rear)
        an = nominal[:, car]
        cols[row] = (dt * dt * (1.5 * lo - 0.5 * an), dt * dt * (1.5 * hi - 0.5 * an))
        cols[row + 1] = (dt * (lo - an), dt * (hi - an))
    v4, kd_n = S[:, V4], p.nominal_damping
    kd = np.array([p.damping_min, p.damping_max])
    pos = dt * dt * (0.5 * kd_n - 1.5 * kd[None, :]) * v4[:, None]
    vel = dt * (kd_n - kd[None, :]) * v4[:, None]
    cols[P4] = (pos.min(axis=1), pos.max(axis=1))
    cols[V4] = (vel.min(axis=1), vel.max(axis=1))
    rows = system._direction_rows()
    lo = np.stack([cols[r][0] for r in rows], axis=1)
    hi = np.stack([cols[r][1] for r in rows], axis=1)
    mean1 = np.zeros((N, len(rows), 1))
    mean1[:, rows.index(P4), 0] = dt * dt  # the nominal position update weighs the action by 0.5 dt^2, the plant by 1.5
    return ResidualBounds(0.5 * (lo + hi), mean1, 0.5 * (hi - lo) + PRIOR_ROUNDING, np.zeros((N, len(rows), 1)))


def direction_inputs(system: CarFollowingSystem) -> tuple[DirectionInputs, ...]:
    """Cars 3 and 5 (and car 2, the anticipation direction): the gap to the car each brakes on and its own
    speed, with the brake switch at that gap (threshold range `brake_distance_min..max`, car 5
    `rear_brake_distance_min..max`); car 4: its speed. No direction reads time or another car."""
    p = system.params
    n = system.state_dim

    def gap_and_speed(front: int, car: int, lo: float, hi: float) -> DirectionInputs:
        M = np.zeros((2, n))
        M[0, _P[front]], M[0, _P[car]], M[1, _V[car]] = 1.0, -1.0, 1.0
        names = (f"p{front + 1} - p{car + 1}", f"v{car + 1}")
        return DirectionInputs(M, names, (10.0, 10.0), (Switch(0, lo, hi),))

    car3 = gap_and_speed(1, 2, p.brake_distance_min, p.brake_distance_max)
    car5 = gap_and_speed(2, 4, p.rear_brake_distance_min, p.rear_brake_distance_max)
    car4 = DirectionInputs.select(system, [V4])
    out: tuple[DirectionInputs, ...] = (car3, car3, car4, car4, car5, car5)
    if p.anticipation_gain > 0:
        out += (gap_and_speed(0, 1, p.brake_distance_min, p.brake_distance_max),)
    return out
