"""The learned one-step model every filter queries: nominal system + GP of `d`, as an honest interval model.

At a known state `s`, `s+ = c(s) + B(s) a + e w`. The model's mean of `d` is affine in the action,
`m0(s) + m1(s) a` (the GP with explicit basis functions of sosrl.models.gp, or the prior's centre), and is
folded into `c` and `B` exactly; `w` is what is left, in

    W(s) = [-half(s), half(s)],   half(s) = k_delta max_{a in the action box} std(s, a) + margin,

an interval valid for *every* action of the box (the variance is convex in `a`, so its maximum is at a
vertex: exact, no action grid), hence for the action actually applied. `margin` is the online model
check's widening (below); `half >= min_halfwidth`.

Before any data (fewer than `min_points` transitions) the interval comes from the system's stated
parameter box (`system.residual_prior`: centre and radius valid for every parameter in the box and every
action), never from an untrained GP; `prior_bound` (a number) replaces it with the uniform `[-prior_bound,
prior_bound]` around the nominal model, an assumption the user states rather than a derived bound.

## The online model check and its response rule (docs/guarantees.md)
After every step the observed residual `d_obs = disturbance_target(s_t, a_t, s_{t+1})` minus the model's
mean at `(s_t, a_t)` is compared with `W(s_t)` (`check_transition`). A residual outside is a *model
violation*: the certificate of that step rested on an interval that missed the plant, so its step-level
guarantee is void. The response (`widen`, applied by the safety layer at once):

1. widen: `margin += margin_factor * excess` (`excess` = distance of the residual outside `W`), in effect
   from the next step for every filter and for the synthesis bound;
2. refit at the episode end (the GP sees the violating transitions); the margin is then re-estimated as
   `margin_factor` times the largest excess of the last episode's transitions against the refitted model
   without margin (0 when the refit explains them all);
3. re-synthesis of the barrier is forced at the episode end (runner, SOS filter with re-synthesis);
4. plant change (`forget_on_change`): when the refit on all data does not explain the last episode (rule 2
   leaves a margin) but a refit on the transitions since the first violating episode does, the plant is
   taken to have changed (a bias that appeared, say): the older transitions are dropped and that refit is
   kept. Old and new data would otherwise contradict each other and the GP would explain the conflict with
   short length scales and a large noise, an interval too wide to certify anything for the rest of the run.
   With thin new data the interval is wide again away from them, and the certified set shrinks until the
   data accumulate.

The margin and the counters are part of the checkpoint (`state_dict`).

## Several uncertainty directions (k > 1)
`s+ = c + B a + E w`, `E` (n, k) the system's uncertainty directions, one GP per direction j of `d_j` (the
system's `disturbance_target`), exactly as for one direction: its full posterior mean `m0_j(s) + m1_j(s) a` is
folded into `c` and `B`, and `w_j` ranges over `[-half_j(s), half_j(s)]`, `half_j = k_delta max_a std_j(s, a) +
margin_j` (the maximum over the action box at a vertex: valid for every action), at least the direction's floor
(`min_halfwidths`: `min_halfwidth`, or FLOOR_FRACTION of the largest `|d_j|` the prior allows where that is
smaller: a floor in one direction's units must not swamp a direction whose term is a hundred times smaller):
the interval box `W(s)`. Direction j's GP reads what the system declares it depends on
(`system.direction_inputs`: linear features of the state, e.g. one gap and one speed, and switch indicators;
default: every state coordinate), so a coordinate the term does not depend on cannot move its interval. A
*switch* is an indicator `[z < b]` whose threshold `b` is known only to lie in a range: outside the range the
indicator is a known input of the GP, inside it either branch may hold, so at such states the direction's
interval is its prior's (which covers both branches) and such transitions are not fitted; nor are transitions
from states outside the model box (`_refit_box`: they made the GP overconfident inside it). Before any data,
and for a direction with fewer than `min_points` fitted transitions, `w_j` comes from the prior: the
system's parameter box (`residual_prior`, one bound per direction) or the uniform `[-prior_bound,
prior_bound]`. `interval(s)` gives every direction's `ResidualInterval` (a tuple of k). The online check
compares each direction's residual with its own interval; rules 1 and 2 widen each direction by its own
excess (a residual that one direction's GP misses says nothing about the others'), rule 3 as above; rule 4 is
for one direction only. `margin` is then the largest of them. With one direction `e` is the (n,) vector and
the bounds are floats.
"""

from __future__ import annotations

import copy
import hashlib
import logging
from dataclasses import dataclass
from math import erf, sqrt

import numpy as np

from sosrl.models.gp import GpResidualModel, box_vertices, vertex_rows
from sosrl.models.polynomial_model import PolynomialModel
from sosrl.polynomial import Polynomial, monomial_values
from sosrl.systems.base import AffineStep, ControlAffineSystem, DirectionInputs

log = logging.getLogger(__name__)

#: a residual counts as outside W only beyond this (numerical noise of the plant and model evaluation)
CHECK_TOL = 1e-9


def k_delta_probability(k_delta: float) -> float:
    """P(|w - m| <= k sigma) for a Gaussian: the two-sided confidence of the interval."""
    return erf(k_delta / sqrt(2.0))


@dataclass
class TransitionStore:
    """Correctly aligned transitions `(s_k, a_k, s_{k+1}, d_k)`: `a_k` is the action applied at step k.

    `d` is (N,) for one uncertainty direction (`k = 1`), else (N, k).
    """

    state_dim: int
    action_dim: int
    capacity: int = 100_000
    k: int = 1

    def __post_init__(self) -> None:
        self.s = np.zeros((0, self.state_dim))
        self.a = np.zeros((0, self.action_dim))
        self.d = np.zeros(0) if self.k == 1 else np.zeros((0, self.k))

    def __len__(self) -> int:
        return len(self.d)

    def extend(self, s, a, d) -> None:
        self.s = np.vstack([self.s, np.atleast_2d(s)])[-self.capacity :]
        self.a = np.vstack([self.a, np.atleast_2d(a)])[-self.capacity :]
        if self.k == 1:
            self.d = np.concatenate([self.d, np.asarray(d, float).reshape(-1)])[-self.capacity :]
        else:
            self.d = np.vstack([self.d, np.asarray(d, float).reshape(-1, self.k)])[-self.capacity :]

    def direction(self, j: int) -> np.ndarray:
        """The targets (N,) of uncertainty direction j."""
        return self.d if self.k == 1 else self.d[:, j]

    def keep_from(self, start: int) -> None:
        """Drop the transitions before index `start`."""
        self.s, self.a, self.d = self.s[start:], self.a[start:], self.d[start:]

    def state_dict(self) -> dict:
        return {"s": self.s.copy(), "a": self.a.copy(), "d": self.d.copy()}

    def load_state_dict(self, st: dict) -> None:
        self.s, self.a, self.d = st["s"].copy(), st["a"].copy(), st["d"].copy()


@dataclass(frozen=True)
class ResidualInterval:
    """The model of `d` (one direction) at one state: mean `mean0 + mean1 . a` and `W = [-halfwidth, halfwidth]`
    around it.

    `halfwidth` is valid for every action of the box (margin included); `source` is "gp", "prior" (the
    parameter box) or "bound" (the uniform prior_bound).
    """

    mean0: float
    mean1: np.ndarray
    halfwidth: float
    source: str

    def mean(self, action: np.ndarray) -> float:
        return float(self.mean0 + self.mean1 @ np.atleast_1d(np.asarray(action, float)))


@dataclass(frozen=True)
class ModelCheck:
    """The online check of one transition: observed residual `d_obs - mean` against `[w_lo, w_hi]`.

    Several directions: the direction `direction` whose residual lies farthest outside its interval.
    """

    d_observed: float
    residual: float
    w_lo: float
    w_hi: float
    direction: int = 0
    #: several directions: every direction's distance outside its interval (k,), for rule 1 per direction
    excesses: tuple[float, ...] | None = None

    @property
    def excess(self) -> float:
        """How far the residual lies outside the interval (0 inside)."""
        return max(0.0, self.w_lo - self.residual, self.residual - self.w_hi)

    @property
    def violated(self) -> bool:
        return self.excess > CHECK_TOL


#: states of `sample_valid_states` over which `prior_scale` takes the prior's largest value (several directions)
PRIOR_SCALE_STATES = 20_000


def prior_scale(
    system: ControlAffineSystem, prior_bound: float | None = None, n_grid: int = 41, direction: int | None = None
) -> float:
    """The stated magnitude of the unknown term: half the largest `|d|` the prior allows.

    From the system's parameter box (`residual_prior`): the largest `|mean0 + mean1 a| + radius` over a grid
    of the model box (one direction) or over `PRIOR_SCALE_STATES` seeded `sample_valid_states` (several:
    direction `direction`, or all of them for None) and the action box's vertices; for a system without one,
    a positive `prior_bound`. Halved, it is a two-sigma statement: the GP's weight prior std and the scale of
    its signal-std bounds.
    """
    if system.uncertainty_dim > 1:
        return _prior_scale_box(system, prior_bound, direction)
    lo, hi = system.model_box
    S = box_points(lo, hi, n_grid)
    pr = system.residual_prior(S)
    if pr is None:
        if prior_bound is not None and prior_bound > 0:
            return 0.5 * float(prior_bound)
        raise ValueError(
            f"system {system.name!r} states no parameter box for its prior: set a positive "
            "model.prior_bound or model.prior_scale"
        )
    big = 0.0
    for a in box_vertices(system.action_low, system.action_high):
        big = max(big, float(np.max(np.abs(pr.mean0 + pr.mean1 @ a) + pr.radius0 + pr.radius1 @ np.abs(a))))
    return 0.5 * big


def _prior_scale_box(system: ControlAffineSystem, prior_bound: float | None, direction: int | None) -> float:
    """`prior_scale` of a system with several directions."""
    if prior_bound is not None and prior_bound > 0:
        return 0.5 * float(prior_bound)
    big = prior_magnitudes(system, None)
    return 0.5 * float(big.max() if direction is None else big[int(direction)])


#: several directions: the floor of a direction's half-width is at most this fraction of its largest `|d_j|`
FLOOR_FRACTION = 0.01


def prior_magnitudes(system: ControlAffineSystem, prior_bound: float | None = None) -> np.ndarray:
    """Per uncertainty direction (k,), the largest `|d_j|` the prior allows: `prior_bound`, or the largest
    `|mean0 + mean1 a| + radius` of the parameter-box prior over `PRIOR_SCALE_STATES` seeded
    `sample_valid_states` and the action box's vertices."""
    k = system.uncertainty_dim
    if prior_bound is not None:
        return np.full(k, float(prior_bound))
    S = system.sample_valid_states(np.random.default_rng(0), PRIOR_SCALE_STATES)
    pr = system.residual_prior(S)
    if pr is None:
        raise ValueError(
            f"system {system.name!r} states no parameter box for its prior: set a positive "
            "model.prior_bound or model.prior_scale"
        )
    big = np.zeros(k)
    for a in box_vertices(system.action_low, system.action_high):
        val = np.abs(pr.mean0 + pr.mean1 @ a) + pr.radius0 + pr.radius1 @ np.abs(a)
        big = np.maximum(big, np.asarray(val, float).reshape(len(S), k).max(axis=0))
    return big


def direction_inputs(system: ControlAffineSystem) -> list[DirectionInputs]:
    """The system's `direction_inputs` with every None replaced by all coordinates (scaled by `state_scale`)."""
    declared = tuple(system.direction_inputs)
    if len(declared) != system.uncertainty_dim:
        raise ValueError(
            f"system {system.name!r} declares direction inputs for {len(declared)} of its "
            f"{system.uncertainty_dim} uncertainty directions"
        )
    out = []
    for inp in declared:
        if inp is None:
            inp = DirectionInputs.select(system, range(system.state_dim))
        if inp.matrix.shape[1] != system.state_dim:
            raise ValueError(f"system {system.name!r}: direction inputs read {inp.matrix.shape[1]} state coordinates")
        out.append(inp)
    return out


class LearnedModel:
    """Nominal model + GP residual, the uncertainty model shared by the QP and SOS filters (module docstring).

    k_delta: interval width in posterior stds. prior_bound: None (the system's parameter-box prior) or a
    uniform bound before data. action_grid: kept so that configuration files that set it still load (the
    interval is exact over the action box; no grid is used). min_points: transitions needed before the GP
    replaces the prior. min_halfwidth: floor of the half-width (several directions: `min_halfwidths`, module
    docstring). margin_factor: the widening of the response rule; forget_on_change: its rule 4. gp: the
    residual model of a one-direction system (default: a GpResidualModel whose weight prior is
    `prior_scale(system)`); gps: one per uncertainty direction (k), each reading its direction's inputs
    (`default_gp(system, direction=j)`), missing ones built with the defaults. `self.e` is the (n,) direction
    for k = 1, else `E` (n, k).
    """

    def __init__(
        self,
        system: ControlAffineSystem,
        k_delta: float = 2.0,
        prior_bound: float | None = None,
        action_grid: int = 5,
        min_points: int = 20,
        min_halfwidth: float = 0.01,
        gp: GpResidualModel | None = None,
        learn: bool = True,
        margin_factor: float = 2.0,
        forget_on_change: bool = True,
        gps: list[GpResidualModel] | None = None,
    ):
        if not (np.isfinite(k_delta) and k_delta > 0):
            raise ValueError(f"model.k_delta must be > 0, got {k_delta!r}")
        if prior_bound is not None and not (np.isfinite(prior_bound) and prior_bound >= 0):
            raise ValueError(f"model.prior_bound must be >= 0 or null, got {prior_bound!r}")
        if action_grid < 2:
            raise ValueError(f"model.action_grid must be >= 2, got {action_grid}")
        if not (np.isfinite(min_halfwidth) and min_halfwidth >= 0):
            raise ValueError(f"model.min_halfwidth must be >= 0, got {min_halfwidth!r}")
        if not (np.isfinite(margin_factor) and margin_factor >= 1):
            raise ValueError(f"model.margin_factor must be >= 1, got {margin_factor!r}")
        self.system = system
        self.k_delta = float(k_delta)
        self.prior_bound = None if prior_bound is None else float(prior_bound)
        if self.prior_bound is None and system.residual_prior(np.zeros((1, system.state_dim))) is None:
            raise ValueError(f"system {system.name!r} states no parameter box for its prior: set model.prior_bound")
        self.E = np.asarray(system.uncertainty_directions, float)
        self.k = int(self.E.shape[1])
        #: k > 1: what each direction's GP reads (sosrl.systems.base.DirectionInputs)
        self.inputs = direction_inputs(system) if self.k > 1 else None
        self.min_points = int(min_points)
        self.min_halfwidth = float(min_halfwidth)
        #: the floor of each direction's half-width: `min_halfwidth` for one direction; for several, at most
        #: FLOOR_FRACTION of the largest `|d_j|` the prior allows (a floor in one direction's units must not
        #: dominate a direction whose term is a hundred times smaller)
        self.min_halfwidths = np.full(self.k, self.min_halfwidth)
        if self.k > 1:
            big = prior_magnitudes(system, self.prior_bound)
            self.min_halfwidths = np.minimum(self.min_halfwidth, FLOOR_FRACTION * big)
        self.margin_factor = float(margin_factor)
        self.forget_on_change = bool(forget_on_change)
        self.learn = learn
        if gps is not None and gp is not None:
            raise ValueError("give the learned model either gp or gps, not both")
        gps = list(gps) if gps is not None else ([gp] if gp is not None else [])
        if len(gps) > self.k:
            raise ValueError(f"{len(gps)} GP models for {self.k} uncertainty directions of {system.name!r}")
        while len(gps) < self.k:
            j = len(gps)
            gps.append(default_gp(system, prior_bound, seed=j, direction=j if self.k > 1 else None))
        if self.inputs is not None:
            for j, (g, inp) in enumerate(zip(gps, self.inputs)):
                if g.state_dim != inp.n_inputs:
                    raise ValueError(
                        f"the GP of direction {j} of {system.name!r} reads {g.state_dim} inputs; the direction "
                        f"declares {inp.n_inputs} ({', '.join(inp.names)} and {len(inp.switches)} switches): "
                        f"build it with default_gp(system, direction={j})"
                    )
        self.gps = gps
        self.data = TransitionStore(system.state_dim, system.action_dim, k=self.k)
        self.action_grid = int(action_grid)  # kept for configuration files; W is exact over the action box
        self.e = system.disturbance_direction if self.k == 1 else self.E
        # directions whose unknown term does not depend on the action: their GPs see a zero action
        self.action_free = frozenset(int(j) for j in system.action_free_directions)
        bad = sorted(j for j in self.action_free if not 0 <= j < self.k)
        if bad:
            raise ValueError(f"system {system.name!r}: action_free_directions {bad} outside 0..{self.k - 1}")
        self.n_refits = 0
        #: the response rule's additive widening of W (module docstring), one per direction, and the violations
        self.margins = np.zeros(self.k)
        self.n_violations = 0
        self.n_forgets = 0  # rule 4: plant changes answered by dropping the older transitions
        self._violation_start: int | None = None  # data index where the unexplained violations began
        self._last_episode = slice(0, 0)
        self._version = 0
        self._cache: tuple | None = None
        self._bound_memo: tuple | None = None  # the last residual_bound: (key, (lo, hi))

    @property
    def margin(self) -> float:
        """The response rule's widening of W: one direction's, or the largest over the directions (k > 1; each
        direction has its own, `margins`). Setting it sets every direction's."""
        return float(self.margins[0]) if self.k == 1 else float(self.margins.max())

    @margin.setter
    def margin(self, value: float) -> None:
        self.margins = np.full(self.k, float(value))
        self._version += 1

    def _actions_for(self, j: int, actions: np.ndarray) -> np.ndarray:
        """The actions direction j's GP sees: zeros for an action-free direction."""
        return np.zeros_like(actions) if j in self.action_free else actions

    @property
    def gp(self) -> GpResidualModel:
        """The GP of a one-direction system."""
        if self.k != 1:
            raise ValueError(f"system {self.system.name!r} has {self.k} uncertainty directions: use model.gps")
        return self.gps[0]

    @gp.setter
    def gp(self, value: GpResidualModel) -> None:
        if self.k != 1:
            raise ValueError(f"system {self.system.name!r} has {self.k} uncertainty directions: set model.gps")
        self.gps[0] = value
        self._version += 1

    @property
    def confidence(self) -> float:
        return k_delta_probability(self.k_delta)

    @property
    def has_data(self) -> bool:
        """Whether a fitted GP is in use: the GP (one direction); some direction's GP (several: the others keep
        their prior, `direction_sources`)."""
        if self.k > 1:
            return self.learn and any(g.is_fitted for g in self.gps)
        return self.learn and all(g.is_fitted for g in self.gps)

    @property
    def direction_sources(self) -> tuple[str, ...]:
        """Per direction, where its interval comes from away from ambiguous switches: "gp", "prior" or "bound"."""
        prior = "bound" if self.prior_bound is not None else "prior"
        return tuple("gp" if self.learn and g.is_fitted else prior for g in self.gps)

    @property
    def source(self) -> str:
        """Where W comes from now: "gp", "prior" (parameter box) or "bound" (uniform prior_bound)."""
        if self.has_data:
            return "gp"
        return "bound" if self.prior_bound is not None else "prior"

    def add_episode(self, states, actions, next_states) -> None:
        """Store one episode's transitions (s_k, a_k applied, s_{k+1}), states wrapped (`system.wrap_state`)."""
        states, actions = self.system.wrap_state(np.atleast_2d(states)), np.atleast_2d(actions)
        next_states = self.system.wrap_state(np.atleast_2d(next_states))
        d = [self.system.disturbance_target(s, a, s1) for s, a, s1 in zip(states, actions, next_states)]
        self.data.extend(states, actions, d)
        n1 = len(self.data)
        self._last_episode = slice(max(0, n1 - len(d)), n1)

    def refit(self) -> bool:
        """Refit the GP on all stored transitions, then rules 2 and 4 of the response (module docstring).

        Returns whether a fitted GP is in use.
        """
        if not self.learn or len(self.data) < self.min_points:
            return False
        if self.k > 1:
            return self._refit_box()
        self.gp.fit(self.data.s, self.data.a, self.data.d)
        self.n_refits += 1
        self._version += 1
        old = self.margin
        excess = self._last_episode_excess(self.gp)
        start = self._violation_start
        if (
            excess > CHECK_TOL
            and self.forget_on_change
            and start is not None
            and start > 0
            and len(self.data) - start >= self.min_points
        ):
            trial = copy.deepcopy(self.gp)
            trial.fit(self.data.s[start:], self.data.a[start:], self.data.d[start:], reoptimize=True)
            trial_excess = self._last_episode_excess(trial)
            if trial_excess <= CHECK_TOL:
                log.warning(
                    "model: the refit on all data does not explain the last episode (excess %.3g) but a "
                    "refit on the %d transitions since the first violation does: the plant changed; the %d "
                    "older transitions are dropped (rule 4)",
                    excess,
                    len(self.data) - start,
                    start,
                )
                self.data.keep_from(start)
                self._last_episode = slice(max(0, self._last_episode.start - start), self._last_episode.stop - start)
                self.gp, excess = trial, trial_excess
                self.n_forgets += 1
        self.margin = self.margin_factor * excess if excess > CHECK_TOL else 0.0
        if excess <= CHECK_TOL:
            self._violation_start = None  # explained: a later violation starts a new search for a change
        if old > 0 or self.margin > 0:
            log.info(
                "model refit: margin %.4g -> %.4g (rule 2: the refitted model against the last episode)",
                old,
                self.margin,
            )
        self._version += 1
        return True

    def _refit_box(self) -> bool:
        """k > 1: refit every direction's GP on its unambiguous transitions from states inside the model box
        (module docstring; a direction with fewer than `min_points` of them keeps its prior), then rule 2 (the
        margin from the last episode's excess).

        Transitions from outside the model box (a pole that fell, a car far behind) are stored but not fitted:
        their hyperparameters made the GP overconfident inside the box (the cart-pole's QP data episode reaching
        x = 21 m, theta = 3.6 rad: 25 certified steps of 3,001 with the true term outside W at k_delta 2 over 20
        data seeds, 0 when fitted on the box's transitions only; benchmarks/adversarial.py --system cartpole)."""
        lo, hi = self.system.model_box
        inside = np.all((self.data.s >= lo) & (self.data.s <= hi), axis=1)
        for j, gp in enumerate(self.gps):
            Z, amb = self.inputs[j].features(self.data.s)
            keep = ~amb & inside
            if int(keep.sum()) >= self.min_points:
                gp.fit(Z[keep], self._actions_for(j, self.data.a[keep]), self.data.direction(j)[keep])
        self.n_refits += 1
        old = self.margins.copy()
        self.margins = np.zeros(self.k)
        self._version += 1
        sl = self._last_episode
        excess = np.zeros(self.k)  # per direction: its own margin (a residual of one direction widens that one)
        if sl.stop > sl.start:
            S, A, D = self.data.s[sl], self.data.a[sl], self.data.d[sl]
            m0, m1, half, _ = self.interval_arrays(S, margin=False)
            a = np.clip(A, self.system.action_low, self.system.action_high)
            resid = D - (m0 + np.einsum("nkm,nm->nk", m1, a))
            excess = np.max(np.maximum(np.abs(resid) - half, 0.0), axis=0)
        self.margins = np.where(excess > CHECK_TOL, self.margin_factor * excess, 0.0)
        self._version += 1
        if old.max() > 0 or self.margins.max() > 0:
            log.info(
                "model refit: margins %s -> %s (rule 2: the refitted model against the last episode)",
                np.array2string(old, precision=4),
                np.array2string(self.margins, precision=4),
            )
        return True

    def _last_episode_excess(self, gp: GpResidualModel) -> float:
        """The largest distance of the last episode's residuals outside the margin-free W of `gp`."""
        sl = self._last_episode
        S, A, D = self.data.s[sl], self.data.a[sl], self.data.d[sl]
        if not len(D):
            return 0.0
        ap = gp.affine_predict(S)
        half = np.maximum(
            self.k_delta * ap.box_std(self.system.action_low, self.system.action_high), self.min_halfwidth
        )
        a = np.clip(A, self.system.action_low, self.system.action_high)
        r = D - (ap.m0 + np.sum(ap.m1 * a, axis=1))
        return float(np.max(np.maximum(np.abs(r) - half, 0.0)))

    # -- the interval ----------------------------------------------------------------------------
    def _gp_interval(self, S: np.ndarray):
        """GP mean coefficients and half-width without margin at states S (N, n): (N,), (N, m), (N,)."""
        ap = self.gp.affine_predict(S)
        half = self.k_delta * ap.box_std(self.system.action_low, self.system.action_high)
        return ap.m0, ap.m1, np.maximum(half, self.min_halfwidth)

    def _prior_interval(self, S: np.ndarray):
        S = np.atleast_2d(S)
        if self.prior_bound is not None:
            return np.zeros(len(S)), np.zeros((len(S), self.system.action_dim)), np.full(len(S), self.prior_bound)
        pr = self.system.residual_prior(S)
        half = pr.halfwidth(self.system.action_low, self.system.action_high)
        return pr.mean0, pr.mean1, np.maximum(half, self.min_halfwidth)

    def clear_cache(self) -> None:
        """Forget the cached interval of the last state and the last `residual_bound` (the next query recomputes
        them; results are unchanged)."""
        self._cache = None
        self._bound_memo = None

    def interval(
        self, state: np.ndarray, fast: bool = False, wrapped: bool = False
    ) -> ResidualInterval | tuple[ResidualInterval, ...]:
        """The model of `d` at a known state (wrapped, `system.wrap_state`): affine mean and the half-width valid
        for every action (+ margin).

        One direction: its `ResidualInterval`. Several: a tuple of k, one per direction (`intervals` always
        returns the tuple). `fast`: one direction's GP by `GpResidualModel.affine_predict_fast` (the same
        numbers); `wrapped`: the state is already wrapped (wrapping is then skipped: it would change nothing).
        """
        if wrapped:
            s = np.array(state, dtype=float).reshape(1, -1)
        else:
            s = self.system.wrap_state(np.asarray(state, float).reshape(1, -1))
        key = (s.tobytes(), self._version)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        if fast and self.k == 1 and self.has_data:
            V = getattr(self, "_vertex_rows", None)  # the action box's vertices as box_std builds them, kept
            if V is None:
                V = self._vertex_rows = vertex_rows(self.system.action_low, self.system.action_high)
            ap = self.gp.affine_predict_fast(s)
            half = np.maximum(self.k_delta * ap.vertex_std(V), self.min_halfwidth)
            out = ResidualInterval(float(ap.m0[0]), ap.m1[0], float(half[0]) + self.margin, self.source)
            self._cache = (key, out)
            return out
        if self.k > 1:
            m0, m1, half, prior = self.interval_arrays(s, fast=fast)
            srcs = self.direction_sources
            fallback = "bound" if self.prior_bound is not None else "prior"
            out = tuple(
                ResidualInterval(
                    float(m0[0, j]),
                    np.asarray(m1[0, j], float),
                    float(half[0, j]),
                    fallback if prior[0, j] else srcs[j],
                )
                for j in range(self.k)
            )
        else:
            m0, m1, half = self._gp_interval(s) if self.has_data else self._prior_interval(s)
            out = ResidualInterval(float(m0[0]), np.asarray(m1[0], float), float(half[0]) + self.margin, self.source)
        self._cache = (key, out)
        return out

    def intervals(self, state: np.ndarray) -> tuple[ResidualInterval, ...]:
        """Every direction's `ResidualInterval` at a known state (a tuple of k, also for k = 1)."""
        iv = self.interval(state)
        return iv if isinstance(iv, tuple) else (iv,)

    def interval_arrays(
        self, states: np.ndarray, k_delta: float | None = None, margin: bool = True, fast: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every direction's interval at many states (N, n): `(mean0 (N, k), mean1 (N, k, m), halfwidth (N, k),
        prior (N, k) bool)`, `d_j` in `mean0_j + mean1_j . a -+ halfwidth_j` for every action of the box.

        `k_delta` (default the model's) sets the width in posterior stds; `margin` adds the response rule's
        margins. `prior` marks the entries that come from the prior (no fitted GP, or an ambiguous switch).
        `fast`: the GPs by `GpResidualModel.affine_predict_fast` (the same numbers).
        """
        S = np.atleast_2d(np.asarray(states, float))
        kd = self.k_delta if k_delta is None else float(k_delta)
        if self.k == 1:
            if self.has_data:
                ap = self.gp.affine_predict(S)
                m0, m1 = ap.m0, ap.m1
                half = np.maximum(kd * ap.box_std(self.system.action_low, self.system.action_high), self.min_halfwidth)
                prior = np.zeros(len(S), bool)
            else:
                m0, m1, half = self._prior_interval(S)
                prior = np.ones(len(S), bool)
            half = half + (self.margin if margin else 0.0)
            return m0[:, None], m1[:, None, :], half[:, None], prior[:, None]
        m0, m1, half = self._prior_box(S)
        prior = np.ones(half.shape, bool)
        lo, hi = self.system.action_low, self.system.action_high
        for j, gp in enumerate(self.gps):
            if not (self.learn and gp.is_fitted):
                continue
            Z, amb = self.inputs[j].features(S)
            ap = gp.affine_predict_fast(Z) if fast else gp.affine_predict(Z)
            use = ~amb
            if j in self.action_free:  # its GP saw a zero action: the mean and std there, for every action
                std = ap.std(np.zeros(self.system.action_dim))
                m1[use, j, :] = 0.0
            else:
                std = ap.box_std(lo, hi)
                m1[use, j, :] = ap.m1[use]
            m0[use, j] = ap.m0[use]
            half[use, j] = np.maximum(kd * std[use], self.min_halfwidths[j])
            prior[use, j] = False
        if margin:
            half = half + self.margins[None, :]
        return m0, m1, half, prior

    def _prior_box(self, S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """k > 1: the prior's mean0 (N, k), mean1 (N, k, m) and half-width (N, k) (no margin)."""
        N, k, m = len(S), self.k, self.system.action_dim
        if self.prior_bound is not None:
            return np.zeros((N, k)), np.zeros((N, k, m)), np.full((N, k), self.prior_bound)
        pr = self.system.residual_prior(S)
        if np.asarray(pr.mean0).shape != (N, k):
            raise ValueError(
                f"system {self.system.name!r}: residual_prior must give (N, k) = ({N}, {k}) bounds, "
                f"got {np.asarray(pr.mean0).shape}"
            )
        half = np.maximum(pr.halfwidth(self.system.action_low, self.system.action_high), self.min_halfwidths[None, :])
        return np.array(pr.mean0, float), np.array(pr.mean1, float).reshape(N, k, m), half

    def step_model(
        self,
        state: np.ndarray,
        a_nom: np.ndarray | None = None,
        k_delta: float | None = None,
        fast: bool = False,
        wrapped: bool = False,
    ) -> AffineStep:
        """`s+ = c + B a + e w`, `w in [-half, half]`, at the known state (exact nominal values).

        The interval holds for every action of the box, so `a_nom` (kept for the filters' calls) does not
        change it. k > 1: `E` (n, k) and (k,) bounds, each direction's mean folded into c and B. The state is
        wrapped first (`system.wrap_state`): `c` lies in the wrapped state's chart. `k_delta` (default the
        model's) sets the interval's width in posterior stds (`interval_arrays`). `fast`, `wrapped`: as for
        `interval` (the same step).
        """
        if not wrapped:
            state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        c, B = self.system.nominal_affine(state)
        if k_delta is not None and float(k_delta) != self.k_delta:
            m0, m1, half, _ = self.interval_arrays(state[None, :], k_delta=k_delta)
            if self.k > 1:
                return AffineStep(c + self.E @ m0[0], B + self.E @ m1[0], self.E, -half[0], half[0])
            return AffineStep(c + self.e * m0[0, 0], B + np.outer(self.e, m1[0, 0]), self.e, -half[0, 0], half[0, 0])
        if self.k > 1:
            ivs = self.interval(state, fast, wrapped=True)
            m0 = np.array([iv.mean0 for iv in ivs])
            m1 = np.stack([iv.mean1 for iv in ivs])
            w = np.array([iv.halfwidth for iv in ivs])
            return AffineStep(c + self.E @ m0, B + self.E @ m1, self.E, -w, w)
        iv = self.interval(state, fast, wrapped=True)
        c = c + self.e * iv.mean0
        B = B + np.outer(self.e, iv.mean1)
        return AffineStep(c, B, self.e, -iv.halfwidth, iv.halfwidth)

    def _box_check(self, state, action, d) -> ModelCheck:
        """k > 1: the margin-inclusive check of the observed targets d (k,) at (state, action)."""
        d = np.asarray(d, float).reshape(self.k)
        ivs = self.interval(state)
        a = np.atleast_1d(np.asarray(action, float))
        resid = np.array([d[j] - iv.mean(a) for j, iv in enumerate(ivs)])
        half = np.array([iv.halfwidth for iv in ivs])
        excess = np.maximum(np.abs(resid) - half, 0.0)
        j = int(np.argmax(excess))
        return ModelCheck(float(d[j]), float(resid[j]), float(-half[j]), float(half[j]), j, tuple(excess.tolist()))

    # -- the online model check --------------------------------------------------------------------
    def check_transition(self, state, action, next_state, k_delta: float | None = None) -> ModelCheck:
        """The observed residual of one transition against `W(state)` (the interval the step was filtered with);
        both states wrapped (`system.wrap_state`). `k_delta` (default the model's): W at that width instead
        (the interval a filter's certificate assumed, `SafetyFilter.certificate_k_delta`)."""
        state = self.system.wrap_state(np.asarray(state, float).reshape(-1))
        next_state = self.system.wrap_state(np.asarray(next_state, float).reshape(-1))
        a = np.clip(np.atleast_1d(np.asarray(action, float)), self.system.action_low, self.system.action_high)
        if k_delta is not None and float(k_delta) != self.k_delta:
            d = np.atleast_1d(self.system.disturbance_target(state, a, next_state)).astype(float)
            m0, m1, half, _ = self.interval_arrays(state[None, :], k_delta=k_delta)
            resid = d - (m0[0] + m1[0] @ a)
            excess = np.maximum(np.abs(resid) - half[0], 0.0)
            j = int(np.argmax(excess))
            return ModelCheck(
                float(d[j]), float(resid[j]), float(-half[0, j]), float(half[0, j]), j, tuple(excess.tolist())
            )
        if self.k > 1:
            d = self.system.disturbance_target(np.asarray(state, float), a, np.asarray(next_state, float))
            return self._box_check(state, a, d)
        d = float(self.system.disturbance_target(np.asarray(state, float), a, np.asarray(next_state, float)))
        iv = self.interval(state)
        return ModelCheck(d, d - iv.mean(a), -iv.halfwidth, iv.halfwidth)

    def widen(self, check: ModelCheck) -> float:
        """Rule 1 of the response: `margin += margin_factor * excess`; returns the new margin.

        Several directions: each violated direction's own margin grows by its own excess (`check.excesses`;
        a check without them widens its `direction`); `margin` is then the largest.
        """
        if not check.violated:
            return self.margin
        self.n_violations += 1
        if self._violation_start is None:
            self._violation_start = len(self.data)  # the current episode's transitions are stored from here
        if self.k > 1 and check.excesses is not None:
            ex = np.asarray(check.excesses, float)
            self.margins = self.margins + np.where(ex > CHECK_TOL, self.margin_factor * ex, 0.0)
        else:
            self.margins[check.direction] += self.margin_factor * check.excess
        self._version += 1
        log.warning(
            "model violation: residual %.4g outside [%.4g, %.4g] (excess %.3g); the step's guarantee is "
            "void; W widened by margin %.4g",
            check.residual,
            check.w_lo,
            check.w_hi,
            check.excess,
            self.margin,
        )
        return self.margin

    # -- checkpoints -------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "data": self.data.state_dict(),
            "gps": self.gps,
            "n_refits": self.n_refits,
            "margin": self.margin,
            "margins": self.margins.tolist(),
            "n_violations": self.n_violations,
            "last_episode": (self._last_episode.start, self._last_episode.stop),
            "n_forgets": self.n_forgets,
            "violation_start": self._violation_start,
        }

    def load_state_dict(self, st: dict) -> None:
        self.data.load_state_dict(st["data"])
        self.gps = list(st["gps"]) if "gps" in st else [st["gp"]]
        self.n_refits = st["n_refits"]
        margins = st.get("margins")  # absent in a checkpoint from before the per-direction margins
        self.margins = (
            np.asarray(margins, float).reshape(self.k)
            if margins is not None
            else np.full(self.k, float(st.get("margin", 0.0)))
        )
        self.n_violations = int(st.get("n_violations", 0))
        self._last_episode = slice(*st.get("last_episode", (0, 0)))
        self.n_forgets = int(st.get("n_forgets", 0))
        self._violation_start = st.get("violation_start")
        self._version += 1
        self.clear_cache()


def default_gp(
    system: ControlAffineSystem,
    prior_bound: float | None = None,
    seed: int = 0,
    mean_degree: int | None = None,
    prior_scale_value: float | None = None,
    direction: int | None = None,
    **gp_options,
) -> GpResidualModel:
    """The residual GP of one uncertainty direction with the model's defaults: inputs scaled by the state and
    action ranges, weight prior std `prior_scale(system, prior_bound)` (or `prior_scale_value`), signal std in
    [0.02, 10] times it. `direction` (a system with several directions): the GP of that direction, reading its
    declared inputs (`system.direction_inputs`) with that direction's prior scale. `gp_options` go to
    GpResidualModel (they override these)."""
    action_scale = np.asarray(system.action_high, float)
    if direction is not None and system.uncertainty_dim > 1:
        inp = direction_inputs(system)[int(direction)]
        state_dim, scale = inp.n_inputs, np.concatenate([inp.input_scale, action_scale])
    else:
        state_dim, scale = system.state_dim, np.concatenate([np.asarray(system.state_scale, float), action_scale])
    if prior_scale_value is None:
        ps = prior_scale(system, prior_bound, direction=direction if system.uncertainty_dim > 1 else None)
    else:
        ps = float(prior_scale_value)
    opts = {
        "input_scale": scale,
        "weight_std": ps,
        "min_signal_std": 0.02 * ps,
        "max_signal_std": 10.0 * ps,
        "seed": seed,
    }
    if mean_degree is not None:
        opts["mean_degree"] = mean_degree
    opts.update(gp_options)
    return GpResidualModel(state_dim, system.action_dim, **opts)


def default_model(system, prior_bound: float | None = None, mean_degree: int | None = None) -> LearnedModel:
    """A LearnedModel with the default GP per uncertainty direction (direction j seeded with j), not fitted.

    `prior_bound` None: the system's parameter-box prior where it has one, else 1.0 (a system without one needs
    a number).
    """
    if prior_bound is None and system.residual_prior(np.zeros((1, system.state_dim))) is None:
        prior_bound = 1.0
    k = system.uncertainty_dim
    gps = [
        default_gp(system, prior_bound, seed=j, mean_degree=mean_degree, direction=j if k > 1 else None)
        for j in range(k)
    ]
    return LearnedModel(system, prior_bound=prior_bound, gps=gps)


def reference_model(
    system,
    n_episodes: int = 5,
    seed: int = 0,
    noise_std: float = 3.0,
    gains=None,
    mean_degree: int | None = None,
    prior_bound: float | None = None,
) -> tuple[LearnedModel, dict]:
    """A LearnedModel whose GPs are fitted on a seeded rollout of the true plant under a noisy linear law.

    Returns (model, data) with data = {"states", "actions", "next_states"} (arrays, one row per step).
    The law `a = -gains . s + N(0, noise_std^2)` (clipped to the action box; `gains` default: the system's
    `rollout_gains`, (n,) for one action, (m, n) for several) keeps the plant near its equilibrium while
    exciting the action, so the GPs see the model mismatch in both s and a. `mean_degree`: the GPs'
    polynomial-mean degree (None: the GP's default). `prior_bound`: the model's (required for a system
    without a parameter-box prior; default 1.0 there).
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(system.rollout_gains if gains is None else gains, float)
    m = system.action_dim
    if K.shape not in ((system.state_dim,), (m, system.state_dim)) or (m > 1 and K.ndim == 1):
        raise ValueError(f"rollout gains of {system.name!r} must be ({m}, {system.state_dim}), got {K.shape}")
    S, A, S1 = [], [], []
    steps = system.episode_steps
    for _ in range(n_episodes):
        s = system.sample_start(rng)
        for _ in range(steps):
            if K.ndim == 1:
                a = np.array([-K @ s + noise_std * rng.standard_normal()])
            else:
                a = -K @ s + noise_std * rng.standard_normal(m)
            a = np.clip(a, system.action_low, system.action_high)
            s1 = system.true_step(s, a)
            S.append(s), A.append(a), S1.append(s1)
            s = s1
    model = default_model(system, prior_bound=prior_bound, mean_degree=mean_degree)
    model.add_episode(np.array(S), np.array(A), np.array(S1))
    model.refit()
    return model, {"states": np.array(S), "actions": np.array(A), "next_states": np.array(S1)}


def residual_bound(model: LearnedModel, states: np.ndarray) -> tuple[float, float]:
    """`[lo, hi]` containing `d` minus the polynomial mean at every state of `states` (N, n) and every action.

    With a GP: the extremes of `r0 + r1 a -+ (k_delta std(a) + margin)` over the states and the action box's
    vertices (the mean is affine and the std convex in `a`, so the vertices give the exact extremes); before
    data: the prior's `mean0 + mean1 a -+ radius` (or `-+ prior_bound`). The half-width is at least
    `min_halfwidth`.
    """
    S = np.atleast_2d(np.asarray(states, float))
    # the between-episode work asks for the bound over the same C up to three times for one model (the
    # still-certified check, a re-certification, its a-posteriori check): the last answer is kept
    key = (
        getattr(model, "_version", None),
        tuple(g.n_fits for g in model.gps),
        model.has_data,
        tuple(model.margins.tolist()),
        model.k_delta,
        model.min_halfwidth,
        model.prior_bound,
        S.shape,
        hashlib.blake2b(np.ascontiguousarray(S).tobytes(), digest_size=16).digest(),
    )
    memo = getattr(model, "_bound_memo", None)
    if memo is None or memo[0] != key or key[0] is None:
        memo = (key, _box_bound(model, S) if model.k > 1 else _residual_bound(model, S))
        model._bound_memo = memo
    lo, hi = memo[1]
    return (lo.copy(), hi.copy()) if isinstance(lo, np.ndarray) else (lo, hi)


def _residual_bound(model: LearnedModel, S: np.ndarray) -> tuple[float, float]:
    """`residual_bound` for one direction, computed."""
    system = model.system
    verts = box_vertices(system.action_low, system.action_high)
    lo, hi = np.inf, -np.inf
    if model.has_data and len(S) >= BOUND_PRUNE_MIN_STATES and len(model.gp._x) >= 3 * BOUND_COVER_STRIDE:
        lo, hi = _pruned_gp_bound(model, S, verts)
    elif model.has_data:
        lo, hi = _gp_bound_at(model, S, verts)
    elif model.prior_bound is not None:
        lo, hi = -model.prior_bound - model.margin, model.prior_bound + model.margin
    else:
        pr = system.residual_prior(S)
        for a in verts:
            centre = pr.mean0 + pr.mean1 @ a
            half = np.maximum(pr.radius0 + pr.radius1 @ np.abs(a), model.min_halfwidth) + model.margin
            lo, hi = min(lo, float(np.min(centre - half))), max(hi, float(np.max(centre + half)))
    return min(lo, -model.min_halfwidth), max(hi, model.min_halfwidth)


#: from this many states on, `residual_bound` prunes with the variance cover (`_pruned_gp_bound`)
BOUND_PRUNE_MIN_STATES = 512
#: the variance cover conditions on every this many of the GP's points
BOUND_COVER_STRIDE = 4
#: states evaluated exactly per round of the pruning
BOUND_PRUNE_BATCH = 256


def _gp_bound_at(model: LearnedModel, S: np.ndarray, verts: np.ndarray, ap=None) -> tuple[float, float]:
    """The extremes of `r -+ half` over the states S and the action vertices, from the full posterior (`ap`:
    its AffinePrediction at S when already computed)."""
    lo, hi = np.inf, -np.inf
    ap = model.gp.affine_predict(S) if ap is None else ap
    for a in verts:
        r = ap.r0 + ap.r1 @ a
        half = np.maximum(model.k_delta * ap.std(a), model.min_halfwidth) + model.margin
        lo, hi = min(lo, float(np.min(r - half))), max(hi, float(np.max(r + half)))
    return lo, hi


def _pruned_gp_bound(model: LearnedModel, S: np.ndarray, verts: np.ndarray) -> tuple[float, float]:
    """`_gp_bound_at` over many states without the full posterior variance at most of them (same extremes).

    The GP conditioned on a quarter of its points (`variance_cover`) has at least the full posterior's variance
    everywhere, so with the exact mean it gives at every state an upper bound of `r + half` and a lower bound of
    `r - half`. The full posterior is evaluated at the states whose bounds could still beat the extremes found
    so far, most promising first, until no state can: the extremes are those of every state (up to rounding;
    a relative tolerance keeps states within it).
    """
    gp = model.gp
    x, C = gp._cross(S)
    G = np.stack(gp._basis_parts(x))
    r0, r1 = gp.residual_mean(C)
    sub = gp.variance_cover(BOUND_COVER_STRIDE)
    cover = sub._affine_from(x, np.ascontiguousarray(C[:, :, sub.rows]), G)
    up, dn = np.full(len(S), -np.inf), np.full(len(S), np.inf)
    for a in verts:
        r = r0 + r1 @ a
        half = np.maximum(model.k_delta * cover.std(a), model.min_halfwidth) + model.margin
        np.maximum(up, r + half, out=up)
        np.minimum(dn, r - half, out=dn)
    tol = 1e-9 * (1.0 + np.abs(up) + np.abs(dn))
    up, dn = up + tol, dn - tol
    lo, hi = np.inf, -np.inf
    todo = np.ones(len(S), bool)
    while True:
        open_hi = np.flatnonzero(todo & (up > hi))
        open_lo = np.flatnonzero(todo & (dn < lo))
        if not len(open_hi) and not len(open_lo):
            return lo, hi
        pick = np.union1d(
            open_hi[np.argsort(-up[open_hi])[:BOUND_PRUNE_BATCH]], open_lo[np.argsort(dn[open_lo])[:BOUND_PRUNE_BATCH]]
        )
        l_, h_ = _gp_bound_at(model, S[pick], verts, gp._affine_from(x[pick], C[:, pick, :], G[:, pick, :]))
        lo, hi = min(lo, l_), max(hi, h_)
        todo[pick] = False


def polynomial_model(
    model: LearnedModel, box_lo, box_hi, cheb_degree: int = 7, n_grid: int = 41, states: np.ndarray | None = None
) -> PolynomialModel:
    """The learned model as a :class:`PolynomialModel` whose bound holds on `states` (default: the whole box).

    `F = F_nom + e m_s(s)`, `G = G_nom + e g_a(s)` (the posterior-mean polynomial of the GP's basis; the
    nominal model before data), and `[w_lo, w_hi]` = the Chebyshev remainder plus `residual_bound` over
    `states` (the set being certified, e.g. a dense grid of C) or over an `n_grid`-point grid of the box.
    The bound is only claimed where it was computed: `info["bound_over"]` says where.
    """
    system = model.system
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    nominal = system.polynomial_nominal(cheb_degree, box_lo, box_hi)
    over = "box grid" if states is None else f"{len(np.atleast_2d(states))} given states"
    S = box_points(box_lo, box_hi, n_grid) if states is None else np.atleast_2d(np.asarray(states, float))
    if model.k > 1:
        return _polynomial_model_box(model, nominal, box_lo, box_hi, cheb_degree, S, over)
    F, G, xi = nominal.F, nominal.G, float(nominal.remainder[0])
    e = model.e
    lo, hi = residual_bound(model, S)
    info = {
        "cheb_degree": cheb_degree,
        "cheb_remainder_along_e": xi,
        "k_delta": model.k_delta,
        "confidence": model.confidence,
        "bound_over": over,
        "margin": model.margin,
    }
    if not model.has_data:
        return PolynomialModel(
            F,
            G,
            e,
            lo - xi,
            hi + xi,
            box_lo,
            box_hi,
            system.action_low,
            system.action_high,
            {**info, "source": model.source},
            tuple(system.constraints),
        )
    gp = model.gp
    ws, wa = gp.mean_split()
    ms = Polynomial(gp.state_exponents, ws, system.state_names)
    F = tuple(_add(f, ms, e[i]) for i, f in enumerate(F))
    G = tuple(
        tuple(_add(g, Polynomial(gp.action_exponents, wa[j], system.state_names), e[i]) for j, g in enumerate(row))
        for i, row in enumerate(G)
    )
    return PolynomialModel(
        F,
        G,
        e,
        lo - xi,
        hi + xi,
        box_lo,
        box_hi,
        system.action_low,
        system.action_high,
        {**info, "source": "gp", "gp_points": len(model.data)},
        tuple(system.constraints),
    )


def _box_bound(model: LearnedModel, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """k > 1: per direction, `[lo_j, hi_j]` containing `d_j` minus its polynomial mean (`_polynomial_parts`) over
    the states S and every action (the action box's vertices: the interval's ends are affine in `a` plus the
    half-width, which holds for every action), margins included."""
    system = model.system
    m0, m1, half, _ = model.interval_arrays(S)
    p0, p1 = _polynomial_parts(model, S)
    lo, hi = np.full(model.k, np.inf), np.full(model.k, -np.inf)
    for a in box_vertices(system.action_low, system.action_high):
        centre = (m0 - p0) + np.einsum("nkm,m->nk", m1 - p1, a)
        lo = np.minimum(lo, np.min(centre - half, axis=0))
        hi = np.maximum(hi, np.max(centre + half, axis=0))
    return np.minimum(lo, -model.min_halfwidths), np.maximum(hi, model.min_halfwidths)


def _polynomial_parts(model: LearnedModel, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """k > 1: the polynomial mean `phi_j^T w_j` of every fitted direction's GP at states S, as (N, k) and
    (N, k, m) action coefficients (0 for a direction on its prior); `polynomial_model` folds these into F and G."""
    N, k, m = len(S), model.k, model.system.action_dim
    p0, p1 = np.zeros((N, k)), np.zeros((N, k, m))
    for j, gp in enumerate(model.gps):
        if not (model.learn and gp.is_fitted):
            continue
        Z, _ = model.inputs[j].features(S)
        ws, wa = gp.mean_split()
        p0[:, j] = monomial_values(Z, gp.state_exponents) @ ws
        if j not in model.action_free:
            p1[:, j, :] = monomial_values(Z, gp.action_exponents) @ wa.T
    return p0, p1


def _lifted(exponents: np.ndarray, coordinates: np.ndarray, n: int) -> np.ndarray:
    """Exponents of monomials of the selected coordinates (P, q) as exponents of all n state coordinates."""
    out = np.zeros((len(exponents), n), int)
    out[:, coordinates] = exponents
    return out


def _polynomial_model_box(
    model: LearnedModel, nominal, box_lo, box_hi, cheb_degree: int, S: np.ndarray, over: str
) -> PolynomialModel:
    """`polynomial_model` for k > 1 directions: one mean and one interval per direction."""
    system, E, k = model.system, model.E, model.k
    F, G = nominal.F, nominal.G
    xi = np.broadcast_to(np.asarray(nominal.remainder, float), (k,)).copy()
    info = {
        "cheb_degree": cheb_degree,
        "remainder": xi.tolist(),
        "k_delta": model.k_delta,
        "confidence": model.confidence,
        "bound_over": over,
        "margin": model.margin,
    }
    for j, inp in enumerate(model.inputs):
        if model.learn and model.gps[j].is_fitted and (inp.switches or inp.selected is None):
            raise ValueError(
                f"direction {j} of {system.name!r} reads {', '.join(inp.names)}"
                + (" and switches" if inp.switches else "")
                + ": its learned mean is not a polynomial in the state coordinates"
            )
    lo, hi = residual_bound(model, S)
    if not model.has_data:
        return PolynomialModel(
            F,
            G,
            E,
            lo - xi,
            hi + xi,
            box_lo,
            box_hi,
            system.action_low,
            system.action_high,
            {**info, "source": "prior"},
            tuple(system.constraints),
        )
    n = system.state_dim
    for j, gp in enumerate(model.gps):
        if not (model.learn and gp.is_fitted):
            continue
        sel = model.inputs[j].selected
        ws, wa = gp.mean_split()
        if j in model.action_free:
            wa = np.zeros_like(wa)
        ms = Polynomial(_lifted(gp.state_exponents, sel, n), ws, system.state_names)
        F = tuple(_add(f, ms, E[i, j]) for i, f in enumerate(F))
        G = tuple(
            tuple(
                _add(g, Polynomial(_lifted(gp.action_exponents, sel, n), wa[jj], system.state_names), E[i, j])
                for jj, g in enumerate(row)
            )
            for i, row in enumerate(G)
        )
    return PolynomialModel(
        F,
        G,
        E,
        lo - xi,
        hi + xi,
        box_lo,
        box_hi,
        system.action_low,
        system.action_high,
        {**info, "source": "gp", "gp_points": len(model.data)},
        tuple(system.constraints),
    )


#: most box points at which `polynomial_model` evaluates the GPs (a full grid when n_grid^n is smaller)
MAX_BOX_POINTS = 200_000


def box_points(box_lo, box_hi, n_grid: int = 41, max_points: int = MAX_BOX_POINTS, seed: int = 0) -> np.ndarray:
    """Dense points of a box (N, n): the full grid of `n_grid` nodes per axis when it has at most `max_points`
    points, else the box's corners (up to `max_points // 2` of them) and a seeded uniform sample."""
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    n = len(box_lo)
    if float(n_grid) ** n <= max_points:
        axes = [np.linspace(lo, hi, n_grid) for lo, hi in zip(box_lo, box_hi)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    rng = np.random.default_rng(seed)
    n_corners = min(2**n, max_points // 2)
    bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1 if n <= 20 else rng.integers(0, 2, (n_corners, n))
    bits = bits[rng.permutation(len(bits))[:n_corners]]
    corners = np.where(bits == 1, box_hi, box_lo)
    return np.vstack([corners, rng.uniform(box_lo, box_hi, size=(max_points - n_corners, n))])


def _add(p, q, scale):
    """p + scale * q (same variables)."""
    terms = p.terms()
    for k, v in q.terms().items():
        terms[k] = terms.get(k, 0.0) + scale * v
    return Polynomial.from_terms(terms, p.variables)
