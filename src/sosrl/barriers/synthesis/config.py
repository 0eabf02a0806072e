"""What defines one barrier synthesis (`SynthesisConfig`) and what it returns (`SynthesisResult`, `RoundRecord`)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.polynomial import Polynomial
from sosrl.sos.solvers import FALLBACK_ORDER

#: the solvers a synthesis may start with (the others of the list are its fallbacks)
SOLVERS = FALLBACK_ORDER
#: time limit of each fallback solve after the first solver fails numerically (`solve_with_fallback`): a
#: program that fails gets at most this long more, then counts as not certified (the round keeps its last set)
FALLBACK_TIME_S = 10.0
#: forms of the backup law: the closed-loop increment along the one uncertainty direction, or the action
BACKUP_LAWS = ("auto", "increment", "action")
#: how the uncertainty box enters the certificate: lifted increments, or the box's vertices (see problem.py)
UNCERTAINTY_FORMS = ("auto", "lift", "vertices")
#: the degrees of a barrier's free polynomial (even: the decrease condition's leading term must be SOS)
BARRIER_DEGREES = (2, 4, 6, 8)


def check_barrier_degree(degree, what: str = "barrier degree") -> None:
    """The rule of a barrier polynomial's degree, for every place that takes one: an even integer in 2..8
    (`BARRIER_DEGREES`). ValueError naming `what` otherwise."""
    if isinstance(degree, bool) or not isinstance(degree, numbers.Real) or degree not in BARRIER_DEGREES:
        raise ValueError(f"{what} must be even in [2, 8], got {degree!r}")


@dataclass(frozen=True)
class RoundRecord:
    """One alternation round: the certified area (volume) after it, what was tried, how long it took."""

    round: int
    area: float
    certified: bool
    step: str
    solver: str
    margin: float
    time_s: float
    note: str = ""


@dataclass(frozen=True)
class SynthesisResult:
    """A certified barrier (None if even the initial set failed), its area, the rounds and the controller.

    `area` is the area of C for two states, its volume for more. `barrier.certified_for` holds the model
    hash, the uncertainty bound, the action bound, gamma, solver. `controller` is the backup law
    `kappa(s) = numerator(s) / denominator(s)` as (numerator, denominator) polynomials (denominator 1 when
    the action itself is the synthesized polynomial).
    """

    barrier: PolynomialBarrier | None
    area: float
    rounds: int
    history: tuple[RoundRecord, ...]
    controller: tuple[Polynomial, Polynomial] | None
    time_s: float
    certified: bool
    reason: str = ""

    @property
    def increment(self) -> Polynomial | None:
        """The closed-loop increment z(s) of an increment-form backup law (None otherwise)."""
        if self.barrier is None or "backup_increment" not in self.barrier.metadata:
            return None
        return Polynomial.from_json(self.barrier.metadata["backup_increment"])


@dataclass(frozen=True)
class SynthesisConfig:
    """Everything that defines one synthesis (also the cache key, with the model's hash).

    Options that depend on the number of states n default to None, resolved by `scale_for` / `lqr_for`;
    the two-state values are the ones tuned on the pendulum: `coordinate_scale` (the program works in
    x = s / scale): (1, 10) for two states, else the constraints' bound of each coordinate they bound and half
    the model box's half-width for the others; `lqr_weights` (state weights then the action weight of the
    initial LQR, in the original units): (1, 0.05, 0.002) for two states, else `1 / scale_k^2` for the states
    and `10 / a_max^2` for the action (the identity in scaled coordinates, a ten times dearer action). `grid_n` (the model kernel's
    grid that tells the h-step where to grow) is used for two states; for more, the h-step grows towards the
    `volume_samples` quasi-random states of the wall-bounded box that also estimate the volume.
    """

    degree: int = 6
    controller_degree: int = 3
    gamma: float = 0.1
    budget_s: float = 180.0
    max_rounds: int = 60
    walls: bool = True
    multiplier_degree: int = 2  # of L_ji, M_j (in (s, t)) for the free h
    input_multiplier_degree: int = 4  # of N_i, P_ki, R_i (in s) for the free h
    min_halfwidth: float = 0.005  # the bound is widened to at least this half-width (numerics)
    refit_every: int = 2
    eps_cap: float = 1e-3
    tol_growth: float = 2e-3  # stop when the area grows less than this fraction over 3 rounds
    solver: str = "clarabel"
    grid_n: tuple[int, int] = (101, 161)
    coordinate_scale: tuple[float, ...] | None = None  # None: resolved (see the class docstring)
    band: float = 0.3  # h-step pushes h up at kernel states this close to C (scaled units)
    mean_weight: float = 0.01
    wall_gamma: float | None = None  # decay rate of the walls' condition (None: gamma); 1 = stay inside
    regions: int = 1  # 1: one polynomial backup law; 3: switched (saturated-LQR regions)
    region_split: tuple[float, float] = (0.8, 1.2)  # |kappa_lqr| / a_max thresholds of the 3 regions
    backup_law: str = "auto"  # increment (one uncertainty direction) | action | auto
    lift_degree: int = 1  # action form: increment terms above this degree widen the interval
    lqr_weights: tuple[float, ...] | None = None  # None: resolved (see the class docstring)
    volume_samples: int = 32768  # more than two states: quasi-random states of the box (volume, targets)
    uncertainty: str = "auto"  # lift | vertices (action form, quadratic h) | auto (vertices where it can)

    def __post_init__(self) -> None:
        check_barrier_degree(self.degree)
        if not 1 <= self.controller_degree <= 5:
            raise ValueError(f"controller degree must be in [1, 5], got {self.controller_degree}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not self.budget_s > 0:
            raise ValueError(f"budget must be > 0 seconds, got {self.budget_s}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}: choose from {', '.join(SOLVERS)}")
        if self.wall_gamma is not None and not 0 < self.wall_gamma <= 1:
            raise ValueError(f"wall_gamma must be in (0, 1], got {self.wall_gamma}")
        if self.regions not in (1, 3):
            raise ValueError(f"regions must be 1 or 3, got {self.regions}")
        lo, hi = self.region_split
        if not 0 < lo < hi:
            raise ValueError(f"region_split must be 0 < low < high, got {self.region_split}")
        if self.backup_law not in BACKUP_LAWS:
            raise ValueError(f"backup_law must be one of {', '.join(BACKUP_LAWS)}, got {self.backup_law!r}")
        if not 1 <= self.lift_degree <= 4:
            raise ValueError(f"lift_degree must be in [1, 4], got {self.lift_degree}")
        if self.uncertainty not in UNCERTAINTY_FORMS:
            raise ValueError(f"uncertainty must be one of {', '.join(UNCERTAINTY_FORMS)}, got {self.uncertainty!r}")
        if self.volume_samples < 1024:
            raise ValueError(f"volume_samples must be >= 1024, got {self.volume_samples}")
        if self.coordinate_scale is not None and not all(np.isfinite(v) and v > 0 for v in self.coordinate_scale):
            raise ValueError(f"coordinate_scale must be positive numbers, got {self.coordinate_scale}")
        if self.lqr_weights is not None and not all(np.isfinite(v) and v > 0 for v in self.lqr_weights):
            raise ValueError(f"lqr_weights must be positive numbers, got {self.lqr_weights}")

    def law(self, k: int) -> str:
        """The backup law's form for k uncertainty directions (auto: increment for one, action for more)."""
        if self.backup_law == "auto":
            return "increment" if k == 1 else "action"
        if self.backup_law == "increment" and k != 1:
            raise ValueError(f"backup_law 'increment' needs one uncertainty direction, the model has {k}")
        return self.backup_law

    def uncertainty_form(self, k: int) -> str:
        """How the uncertainty enters (auto: the vertices for the action form with a quadratic h, else lifted)."""
        law = self.law(k)
        if self.uncertainty == "auto":
            return "vertices" if law == "action" and self.degree == 2 else "lift"
        if self.uncertainty == "vertices" and (law != "action" or self.degree != 2):
            raise ValueError(
                "uncertainty 'vertices' needs the action form of the backup law and a quadratic h "
                f"(got backup law {law!r}, degree {self.degree})"
            )
        return self.uncertainty

    def scale_for(self, n: int, wall_bounds: dict[int, float], box_lo, box_hi) -> np.ndarray:
        """The coordinate scale (n,) (see the class docstring)."""
        if self.coordinate_scale is not None:
            if len(self.coordinate_scale) != n:
                raise ValueError(f"coordinate_scale has {len(self.coordinate_scale)} entries for {n} states")
            return np.asarray(self.coordinate_scale, float)
        if n == 2:
            return np.array([1.0, 10.0])
        half = 0.5 * (np.asarray(box_hi, float) - np.asarray(box_lo, float))
        return np.array([float(wall_bounds[k]) if k in wall_bounds else 0.5 * float(half[k]) for k in range(n)])

    def lqr_for(self, n: int, scale: np.ndarray, a_max: float) -> tuple[np.ndarray, np.ndarray]:
        """`(Q (n, n), R (1, 1))` of the initial LQR (see the class docstring)."""
        if self.lqr_weights is not None:
            if len(self.lqr_weights) != n + 1:
                raise ValueError(
                    f"lqr_weights needs {n + 1} numbers (states, then the action), got {len(self.lqr_weights)}"
                )
            return np.diag(self.lqr_weights[:n]), np.array([[self.lqr_weights[n]]])
        if n == 2:
            return np.diag([1.0, 0.05]), np.array([[0.002]])
        return np.diag(1.0 / np.asarray(scale, float) ** 2), np.array([[10.0 / a_max**2]])
