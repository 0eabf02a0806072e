"""The car-following benchmark's state layout and parameters, the `env.*` keys of `car-following`, with their checks
(the system is sosrl.systems.car_following)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.systems.param_checks import require_nonnegative, require_positive, require_positive_integer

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
        require_positive(
            self,
            (
                "dt",
                "max_accel",
                "desired_speed",
                "brake_distance",
                "rear_brake_distance",
                "min_gap",
                "start_spacing",
            ),
        )
        require_nonnegative(
            self,
            (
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
            ),
        )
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
        require_positive_integer(self, ("episode_steps",))
        # every start must lie inside the filters' half-planes (gap - 2 w v >= min_gap at both gaps of car 4)
        worst = self.start_spacing - 2 * self.start_position_noise - 2 * self.halfplane_speed_weight * self.start_speed
        if worst < self.min_gap:
            raise ValueError(
                f"env.start_spacing ({self.start_spacing}) minus the start noise and the half-planes' "
                f"speed terms leaves a gap of {worst:.4g} < env.min_gap ({self.min_gap}): the starts "
                "must lie inside the safe set"
            )
