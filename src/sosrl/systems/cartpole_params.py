"""The cart-pole's parameters, the `env.*` keys of `cartpole`, and their checks (the system is sosrl.systems.cartpole)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sosrl.systems.param_checks import require_nonnegative, require_positive, require_positive_integer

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
        require_positive(
            self,
            (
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
            ),
        )
        if self.theta_limit >= np.pi / 2:
            raise ValueError(f"env.theta_limit must be below pi/2 (the pole above the cart), got {self.theta_limit}")
        starts = {
            "x0_bound": "x_limit",
            "x_dot0_bound": "x_dot_limit",
            "theta0_bound": "theta_limit",
            "theta_dot0_bound": "theta_dot_limit",
        }
        require_nonnegative(self, starts)
        for start, limit in starts.items():
            v, lim = getattr(self, start), getattr(self, limit)
            if v >= lim:
                raise ValueError(
                    f"env.{start} ({v}) must be below env.{limit} ({lim}): the start box must lie "
                    "inside the constraint set"
                )
        require_positive(self, ("invariant_lqr_r",))
        require_nonnegative(self, ("invariant_w_bar",))
        require_positive_integer(self, ("episode_steps", "substeps"))
        for lo, hi in (("pole_mass_min", "pole_mass_max"), ("pole_length_min", "pole_length_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (isinstance(a, (int, float)) and isinstance(b, (int, float)) and np.isfinite(a) and 0 < a <= b):
                raise ValueError(f"env.{lo} ({a!r}) and env.{hi} ({b!r}) must be finite with 0 < {lo} <= {hi}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"env.integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}")

    @property
    def limits(self) -> np.ndarray:
        return np.array([self.x_limit, self.x_dot_limit, self.theta_limit, self.theta_dot_limit])

    @property
    def start_bounds(self) -> np.ndarray:
        return np.array([self.x0_bound, self.x_dot0_bound, self.theta0_bound, self.theta_dot0_bound])
