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

import logging

import numpy as np

from sosrl.models.gp import GpResidualModel
from sosrl.models.gp_prediction import vertex_rows
from sosrl.models.intervals import CHECK_TOL, ModelCheck, ResidualInterval, TransitionStore, k_delta_probability
from sosrl.models.online_check import ResponseRules
from sosrl.models.priors import (
    FLOOR_FRACTION,
    PRIOR_SCALE_STATES,
    default_gp,
    direction_inputs,
    prior_magnitudes,
    prior_scale,
)
from sosrl.systems.base import AffineStep, ControlAffineSystem

__all__ = [
    "CHECK_TOL",
    "FLOOR_FRACTION",
    "PRIOR_SCALE_STATES",
    "LearnedModel",
    "ModelCheck",
    "ResidualInterval",
    "TransitionStore",
    "default_gp",
    "direction_inputs",
    "k_delta_probability",
    "prior_magnitudes",
    "prior_scale",
]

log = logging.getLogger(__name__)


class LearnedModel(ResponseRules):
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
        #: the floor of each direction's half-width: `min_halfwidth`, at most FLOOR_FRACTION of the largest `|d_j|`
        #: the prior allows (a floor in one system's units must not swamp a term a hundred times smaller: the
        #: pendulum's 0.01 rad/s against its 2.5 keeps 0.01; the ACC tutorial's term of 0.07 m/s gets 0.0007)
        big = prior_magnitudes(system, self.prior_bound)
        self.min_halfwidths = np.minimum(float(min_halfwidth), FLOOR_FRACTION * big)
        #: one direction: its floor (the configured `min_halfwidth`, capped as above)
        self.min_halfwidth = float(self.min_halfwidths[0]) if self.k == 1 else float(min_halfwidth)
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

    def remember_interval(self, state: np.ndarray, interval) -> None:
        """Make `interval` (computed elsewhere for this model version, e.g. by a batch over many states) the
        remembered answer of `interval` at the wrapped state (n,), which the next query at that state returns."""
        self._cache = ((np.asarray(state, float).reshape(1, -1).tobytes(), self._version), interval)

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
        m0, m1, half = self.prior_box(S)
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

    def prior_box(self, S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
