"""The contract every system satisfies: true plant, nominal polynomial model, safe set, starts, task, figures.

A system is `s+ = f(s) + g(s) a + E d(s, a)`: `f`, `g` the nominal (wrong) model, `E` (n, k) the directions
in which the unknown term `d` (k,) enters (docs/systems/pendulum.md), and a safe set given as polynomial inequalities
`p_i(s) >= 0`. Everything above this layer asks the system object for these pieces (state names, limits,
reward, metrics, the default barrier and QP half-planes, the reference controller) and never names a
system's states or parameters. A new system is one file: a params dataclass, a subclass of
:class:`ControlAffineSystem`, and `@register_system(name, env_id)` (sosrl.systems.registry).

## Periodic coordinates
A system may declare state coordinates that are periodic (`periodic_coordinates`: `(index, period)` pairs,
none by default), such as an angle. Two states that differ by whole periods in those coordinates are the same
physical state, and `wrap_state` maps each such coordinate into `[-period / 2, period / 2)`: the one chart in
which polynomials (barrier, model features, constraints) are evaluated. The safety layer wraps the plant's
state once per step, before the compensator, the filter, the model and the step records see it; the filters
and the learned model wrap what they are given as well, so a direct call with a shifted state gets the same
answer. The plant itself (`true_step`, the env's `state`) keeps the continuous coordinate. Inside one step
nothing is wrapped again: the successor `c + B a + E w` of a wrapped state is continuous in `(a, w)` and a
barrier polynomial is evaluated there as it is (wrapping it would make the step condition non-polynomial);
only the residual of an observed transition (`disturbance_target`) is reduced to the nearest representative.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping

import numpy as np

from sosrl.control import SaturatedLinearPolicy, dlqr
from sosrl.polynomial import Polynomial, plane_form
from sosrl.systems.pieces import (  # noqa: F401 - re-exported (the contract's pieces, sosrl.systems.pieces)
    AffineStep,
    DirectionInputs,
    EpisodeMetric,
    NominalPolynomial,
    NotAvailable,
    PhaseProjection,
    ResidualBounds,
    Switch,
    UncertaintyBox,
    scalar_actions,
    symmetric_box,
    wrap_periodic,
)

#: the members a system must define (the rest have derived defaults, see ControlAffineSystem)
REQUIRED_MEMBERS = ("params_class", "true_step", "nominal model", "constraints", "start_box", "action_box", "reward")


class ControlAffineSystem(abc.ABC):
    """A plant with a known nominal control-affine model, an unknown additive term, a safe set and a task.

    **Required** (seven): `params_class` (a frozen dataclass with an `episode_steps` field: the `env.*` keys),
    `true_step(state, action)` (the real plant, affine in the action), the nominal model (`polynomial_nominal()`
    or `nominal_affine(state)`: either one, the other is derived), `constraints` (polynomials `p_i(s) >= 0`),
    `start_box` and `action_box` (each `(low, high)`), and `reward(state, action)` (on the pre-step state and
    the action; a reward of the next state computes it from them). `state_names` is strongly advised (polynomial
    variables and CSV columns; default `x1..xn`).

    **Derived** (override any of them): `action_low` / `action_high` (from `action_box`, or the other way round),
    `is_unsafe` / `in_constraints` (from the constraints), the other nominal form, `uncertainty_directions` (every
    state row), `disturbance_target` (least squares along them), `sample_start` (uniform on the start box),
    `model_box` (the start box widened five times around its centre: state it for a system that leaves it),
    `state_scale` (the model box's half-widths), `observation` (the state mapped from the model box to [-1, 1])
    and its bounds, `episode_metrics` (the smallest constraint value of an episode), `phase_projection` (the first
    two states on the model box), `default_qp_halfplanes` / `default_qp_offsets` (from linear constraints),
    `barrier_presets` (the constraints themselves as the SOS filter's default barrier) and `rollout_gains` (none:
    noise-only excitation). Optional capabilities raise :class:`NotAvailable` when absent.
    """

    #: registry name (set by `register_system`)
    name: str = ""
    #: the frozen dataclass of the system's parameters (the `env.*` config keys)
    params_class: type = type(None)
    #: names of the state coordinates, used as polynomial variable names and CSV columns (default x1..xn)
    state_names: tuple[str, ...] = ()
    #: typical magnitude of each state coordinate (input scaling for learned models; default the model box's half-widths)
    state_scale: tuple[float, ...] = ()
    #: barrier used by the SOS filter unless configured (a name of `barrier_presets()`)
    default_barrier: str = "default"
    #: preset the first barrier re-synthesis after data starts from (`barrier.warm_start`; None: from scratch)
    warm_start_barrier: str | None = None
    #: gains K of the linear law `a = -K s` (clipped to the action box) whose noisy rollouts give reference data
    #: (`sosrl.models.factories.reference_model`; (n,) for one action, (m, n) for several; () : no law, noise only)
    rollout_gains: tuple[float, ...] = ()
    #: the reward's state and action weights (diagonal), used by the reference LQR
    reference_weights: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    #: uncertainty directions whose unknown term does not depend on the action (their models see the state alone)
    action_free_directions: tuple[int, ...] = ()
    #: decay rate of the default barrier built from the constraints (`h(s+) >= (1 - rate) h(s)`): slow, so the
    #: filter starts braking while the constraint is still well positive
    constraint_barrier_rate: float = 0.1
    #: whether DDPG-SOSP re-synthesizes the barrier between episodes by default (`barrier.resynthesize`): only where
    #: the system's SOS synthesis is known to certify sets; elsewhere the configured barrier stays (a fixed barrier)
    barrier_synthesis: bool = False
    #: periodic state coordinates as `(index, period)` pairs (module docstring); `wrap_state` maps each into
    #: `[-period / 2, period / 2)`. Default: none
    periodic_coordinates: tuple[tuple[int, float], ...] = ()
    #: per state coordinate, the size of the perturbation with which the calibration benchmark moves the states of a
    #: trajectory off it (empty: a tenth of `state_scale`)
    state_perturbation: tuple[float, ...] = ()

    def __init__(self, params=None):
        cls, base = type(self), ControlAffineSystem
        if cls.nominal_affine is base.nominal_affine and cls.polynomial_nominal is base.polynomial_nominal:
            raise TypeError(
                f"system {cls.__name__} defines no nominal model: define polynomial_nominal or nominal_affine"
            )
        if cls.action_box is base.action_box and (
            cls.action_low is base.action_low or cls.action_high is base.action_high
        ):
            raise TypeError(f"system {cls.__name__} defines no action box: define action_box (low, high)")
        self.params = self.make_params(params)
        if not hasattr(self.params, "episode_steps"):
            raise TypeError(f"{type(self.params).__name__} of system {self.name!r} needs an episode_steps field")
        if not self.state_names:  # derived defaults that need the parameters
            self.state_names = tuple(f"x{i + 1}" for i in range(len(np.atleast_1d(self.start_box[0]))))
        if not self.state_scale:
            lo, hi = (np.asarray(x, float) for x in self.model_box)
            self.state_scale = tuple(float(v) for v in np.where(hi > lo, 0.5 * (hi - lo), 1.0))

    @classmethod
    def make_params(cls, params=None):
        """The params dataclass from an instance, a dict of its fields (unknown keys are an error) or None."""
        if params is None:
            return cls.params_class()
        if isinstance(params, cls.params_class):
            return params
        if isinstance(params, Mapping):
            known = {f.name for f in dataclasses.fields(cls.params_class)}
            bad = sorted(set(params) - known)
            if bad:
                raise ValueError(
                    f"unknown config key 'env.{bad[0]}' for system {cls.name!r}; known: " + ", ".join(sorted(known))
                )
            return cls.params_class(**params)
        raise ValueError(
            f"{cls.name} parameters must be a {cls.params_class.__name__} or a mapping, got {type(params).__name__}"
        )

    # -- periodic coordinates (module docstring) -----------------------------------------------------
    def wrap_state(self, state: np.ndarray) -> np.ndarray:
        """The state (n,) or states (N, n) with every periodic coordinate mapped into `[-period / 2, period / 2)`.

        Values already inside are returned bit for bit (a wrapped state wraps to itself). Returns a new float
        array (a copy also when nothing is periodic). ValueError when a declaration in `periodic_coordinates`
        names no state coordinate or has a period that is not a positive finite number.
        """
        s = np.array(state, dtype=float)
        for index, period in self.periodic_coordinates:
            if isinstance(index, bool) or int(index) != index or not 0 <= int(index) < self.state_dim:
                raise ValueError(
                    f"system {self.name!r}: periodic coordinate index {index!r} is not one of the "
                    f"{self.state_dim} state coordinates"
                )
            if not (np.isfinite(period) and period > 0):
                raise ValueError(
                    f"system {self.name!r}: the period of coordinate {index} must be a positive finite number, "
                    f"got {period!r}"
                )
            x = s[..., int(index)]  # a view: the assignment below writes into s
            outside = (x < -0.5 * period) | (x >= 0.5 * period)
            if np.any(outside):
                x[outside] = wrap_periodic(x[outside], period)
        return s

    # -- dimensions --------------------------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(np.atleast_1d(self.action_low))

    @property
    def uncertainty_dim(self) -> int:
        return int(self.uncertainty_directions.shape[1])

    @property
    def episode_steps(self) -> int:
        return int(self.params.episode_steps)

    @property
    def action_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the action box `(m,), (m,)`; every action is clipped to it."""
        return np.asarray(self.action_low, float), np.asarray(self.action_high, float)

    @property
    def action_low(self) -> np.ndarray:
        return np.atleast_1d(np.asarray(self.action_box[0], float))

    @property
    def action_high(self) -> np.ndarray:
        return np.atleast_1d(np.asarray(self.action_box[1], float))

    # -- the true plant ----------------------------------------------------------------------------
    @abc.abstractmethod
    def true_step(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The real plant: next state from state (n,) and action (m,), affine in the action inside its box."""

    def true_step_batch(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The real plant for many states (N, n) and actions (N, m) -> (N, n); override with a vectorised form."""
        S, A = np.atleast_2d(states), np.asarray(actions, float).reshape(len(np.atleast_2d(states)), -1)
        return np.stack([self.true_step(s, a) for s, a in zip(S, A)])

    def plant_step(
        self, state: np.ndarray, action: np.ndarray, rng: np.random.Generator | None = None, episode: int = 1
    ) -> np.ndarray:
        """The plant as the environment steps it: `true_step` plus the system's out-of-model disturbances.

        `episode` (1-based) lets a disturbance appear part-way through a run; `rng` draws random ones. No
        model, prior or oracle knows these disturbances; the default has none (the true step).
        """
        return self.true_step(state, action)

    # -- the nominal model -------------------------------------------------------------------------
    def nominal_affine(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal model at a known state: `(c, B)` with nominal next state `c + B a` (exact values).

        Default: `polynomial_nominal()`'s `F(s)` and `G(s)` evaluated at the state.
        """
        nom = self._nominal_cache()
        s = np.asarray(state, float)[None]
        c = np.array([float(np.asarray(f(s)).reshape(-1)[0]) for f in nom.F])
        B = np.array([[float(np.asarray(g(s)).reshape(-1)[0]) for g in row] for row in nom.G])
        return c, B

    def _nominal_cache(self) -> NominalPolynomial:
        nom = self.__dict__.get("_nominal_polynomial")
        if nom is None:
            nom = self.__dict__["_nominal_polynomial"] = self.polynomial_nominal()
        return nom

    @property
    def uncertainty_directions(self) -> np.ndarray:
        """`E` (n, k): the unknown term `d` (k,) enters the next state as `E d`. Default: every state row (E = I)."""
        return np.eye(self.state_dim)

    @property
    def disturbance_direction(self) -> np.ndarray:
        """`e` (n,) for a system with one uncertainty direction (k = 1)."""
        E = self.uncertainty_directions
        if E.shape[1] != 1:
            raise ValueError(f"system {self.name!r} has {E.shape[1]} uncertainty directions, not one")
        return E[:, 0]

    def disturbance_target(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray):
        """The `d` that explains one observed transition, `s+ = c + B a + E d` (least squares in E).

        The residual's periodic coordinates are reduced to their nearest representative (module docstring),
        so a transition whose states were wrapped on either side of the seam gives the same `d`.
        Returns a float for k = 1, else an array (k,).
        """
        c, B = self.nominal_affine(state)
        a = np.clip(np.atleast_1d(action), self.action_low, self.action_high)
        r = np.asarray(next_state, float) - (c + B @ a)
        for index, period in self.periodic_coordinates:
            r[int(index)] = wrap_periodic(r[int(index)], period)
        E = self.uncertainty_directions
        if E.shape[1] == 1:
            e = E[:, 0]
            return float(e @ r / (e @ e))
        return np.linalg.lstsq(E, r, rcond=None)[0]

    def residual_prior(self, states: np.ndarray) -> ResidualBounds | None:
        """Bounds of the unknown term before any data, derived from a stated parameter box (states (N, n)).

        One bound per uncertainty direction ((N,) arrays for k = 1, (N, k) for several; `ResidualBounds`), valid
        for every parameter of the box and every action of the action box. Returns None (or raises NotAvailable)
        when the system states no parameter box; the learned model then needs an explicit uniform bound
        (`model.prior_bound`), an assumption rather than a derived bound.
        """
        return None

    @property
    def direction_inputs(self) -> tuple[DirectionInputs | None, ...]:
        """Per uncertainty direction, what its model reads of the state (`DirectionInputs`: linear features of the
        state and switch indicators); None: every state coordinate, scaled by `state_scale`, no switch (the
        default). A direction whose unknown term depends on a few coordinates only should say so: a model that
        reads the others can be moved by them where the term cannot."""
        return (None,) * self.uncertainty_dim

    def perturbation_scale(self) -> np.ndarray:
        """`state_perturbation` as an (n,) array (default: a tenth of `state_scale`)."""
        if self.state_perturbation:
            return np.asarray(self.state_perturbation, float)
        return 0.1 * np.asarray(self.state_scale, float)

    def sample_valid_states(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """`n` states (n, dim) a run could meet, for calibration off the data: by default uniform on `model_box`,
        kept when inside the constraint set (rejection; at most 100 rounds)."""
        lo, hi = self.model_box
        out = np.zeros((0, self.state_dim))
        for _ in range(100):
            S = rng.uniform(lo, hi, size=(max(n, 64), self.state_dim))
            out = np.vstack([out, S[self.in_constraints(S)]])
            if len(out) >= n:
                return out[:n]
        raise ValueError(f"system {self.name!r}: too few uniform states of the model box lie in the constraint set")

    def polynomial_nominal(self, degree: int | None = None, box_lo=None, box_hi=None) -> NominalPolynomial:
        """The nominal model as polynomials valid on the box (default `model_box`), its remainder bounded.

        A system that defines only `nominal_affine` has no polynomial model: NotAvailable (barrier synthesis needs
        one; the filters do not).
        """
        raise NotAvailable(f"system {self.name!r} states its nominal model only at known states (nominal_affine)")

    def with_true_nominal(self) -> ControlAffineSystem:
        """The same system whose nominal model is the true plant's (for reference sets of the true plant)."""
        raise NotAvailable(f"system {self.name!r} cannot state its true plant as a nominal model")

    @property
    def model_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The state box on which polynomial models and their bounds are computed; stated separately from the safe
        set (which may be unbounded). Default: the start box widened five times around its centre (a zero width
        becomes 1)."""
        lo, hi = (np.asarray(x, float) for x in self.start_box)
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        half = np.where(half > 0, half, 1.0)
        return centre - 5.0 * half, centre + 5.0 * half

    # -- the safe set ------------------------------------------------------------------------------
    @property
    @abc.abstractmethod
    def constraints(self) -> list[Polynomial]:
        """The constraint set as polynomial inequalities `p_i(s) >= 0` (all must hold)."""

    def is_unsafe(self, state: np.ndarray) -> bool:
        """True when the state violates the constraint set (default: some constraint polynomial is negative)."""
        return not bool(self.in_constraints(np.asarray(state, float)[None])[0])

    def in_constraints(self, states: np.ndarray) -> np.ndarray:
        """The constraint set's membership of many states (N, n) -> (N,) bool (default: every `p_i >= 0`)."""
        S = np.atleast_2d(np.asarray(states, float))
        if type(self).is_unsafe is not ControlAffineSystem.is_unsafe:  # a system that states is_unsafe itself
            return np.array([not self.is_unsafe(s) for s in S], bool)
        return np.all(np.stack([np.asarray(p(S), float) for p in self.constraints], axis=1) >= 0.0, axis=1)

    def constraint_values(self, states: np.ndarray) -> np.ndarray:
        """`p_i(s)` of every constraint at many states (N, n) -> (N, P)."""
        S = np.atleast_2d(np.asarray(states, float))
        return np.stack([np.broadcast_to(np.asarray(p(S), float), (len(S),)) for p in self.constraints], axis=1)

    # -- starts, task -------------------------------------------------------------------------------
    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """One initial state from the start distribution (default: uniform on the start box)."""
        lo, hi = (np.asarray(x, float) for x in self.start_box)
        return rng.uniform(lo, hi)

    @property
    @abc.abstractmethod
    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the start distribution's support."""

    @abc.abstractmethod
    def reward(self, state: np.ndarray, action: np.ndarray) -> float:
        """The task's reward of taking `action` in the pre-step `state` (the environment's unshaped reward)."""

    def observation(self, state: np.ndarray) -> np.ndarray:
        """What the agent observes of a state (float32); default: the state mapped from the model box to [-1, 1]."""
        lo, hi = (np.asarray(x, float) for x in self.model_box)
        return ((2.0 * np.asarray(state, float) - (lo + hi)) / (hi - lo)).astype(np.float32)

    @property
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the observation (the Gymnasium observation space); default +-10 (the default
        observation is 1 on the model box's faces)."""
        n = len(self.observation(np.asarray(self.start_box[0], float)))
        return np.full(n, -10.0, np.float32), np.full(n, 10.0, np.float32)

    @property
    def episode_metrics(self) -> tuple[EpisodeMetric, ...]:
        """The system's per-episode metrics (episodes.csv columns after `return`); default: the smallest
        constraint value of the episode's post-step states (`min_constraint`, unsafe below 0)."""
        return (EpisodeMetric("min_constraint", "smallest constraint value per episode", "min", 0.0),)

    def episode_metric_values(self, next_states: np.ndarray) -> dict[str, float]:
        """The episode metrics from the post-step states s_1..s_T (T, n) of one episode."""
        return {"min_constraint": float(self.constraint_values(next_states).min())}

    @property
    def kernel_grid(self) -> dict:
        """The grid of the reference viability kernel: `{"lo": (n,), "hi": (n,), "shape": (n,), "n_actions": int}`."""
        raise NotAvailable(f"system {self.name!r} declares no viability-kernel grid")

    # -- figures, defaults ---------------------------------------------------------------------------
    @property
    def phase_projection(self) -> PhaseProjection:
        """The plane in which phase portraits are drawn; default: the first two states on the model box."""
        lo, hi = self.model_box
        j = 1 if self.state_dim > 1 else 0
        names = self.state_names or tuple(f"x{i + 1}" for i in range(self.state_dim))
        return PhaseProjection(
            (0, j), (names[0], names[j]), ((float(lo[0]), float(hi[0])), (float(lo[j]), float(hi[j])))
        )

    def _linear_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        polys = self.constraints
        nonlinear = [i for i, p in enumerate(polys) if p.degree > 1]
        if nonlinear:
            raise NotAvailable(
                f"system {self.name!r}: constraint {nonlinear[0]} has degree {polys[nonlinear[0]].degree}, so the "
                "QP filter's half-planes cannot be read off the constraints: define default_qp_halfplanes"
            )
        h0, G = plane_form(polys)
        return -G, h0

    def default_qp_halfplanes(self) -> np.ndarray:
        """`H` (k, n) of the QP filter's linear barriers `h_i(s) = b_i - H_i s` (Cheng et al. 2019); default: the
        linear constraints (NotAvailable when a constraint is not linear)."""
        return self._linear_constraints()[0]

    def default_qp_offsets(self) -> np.ndarray:
        """`b` (k,) of the QP filter's linear barriers `h_i(s) = b_i - H_i s`; ones unless a system says otherwise
        (the default half-planes from linear constraints carry their own offsets)."""
        if type(self).default_qp_halfplanes is ControlAffineSystem.default_qp_halfplanes:
            return self._linear_constraints()[1]
        return np.ones(len(self.default_qp_halfplanes()))

    @classmethod
    def preset_overrides(cls, algo: str) -> dict:
        """Run-config keys (dotted, e.g. `"model.k_delta"`) this system sets on top of the algorithm's preset.

        Applied by `sosrl.experiments.config.make_config` after the algorithm preset and before config files
        and `--set` overrides; empty unless a system needs its own settings (e.g. another author's QP values).
        """
        return {}

    def barrier_presets(self) -> dict[str, str | Callable | dict]:
        """Named barriers of this system: a file name in sosrl/presets, a function returning the barrier, or the
        barrier's JSON (`{"name", "gamma", "polynomials"}`). Default: "default", the constraints themselves with the
        decay rate `constraint_barrier_rate` (a certificate keeps the next state inside the constraint set)."""
        return {
            "default": {
                "name": f"{self.name or 'system'}-constraints",
                "gamma": self.constraint_barrier_rate,
                "polynomials": [p.to_json() for p in self.constraints],
            }
        }

    # -- reference controller ------------------------------------------------------------------------
    def linearization(self, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """`(A, B)` of the true plant at the origin by central differences of `true_step`."""
        n, m = self.state_dim, self.action_dim
        z, u = np.zeros(n), np.zeros(m)
        A = np.stack(
            [(self.true_step(z + eps * ei, u) - self.true_step(z - eps * ei, u)) / (2 * eps) for ei in np.eye(n)],
            axis=1,
        )
        B = np.stack(
            [(self.true_step(z, u + eps * ej) - self.true_step(z, u - eps * ej)) / (2 * eps) for ej in np.eye(m)],
            axis=1,
        )
        return A, B

    def nominal_linearization(self, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """`(A, B)` of the nominal model at the origin: central differences of `nominal_affine`'s `c` and its `B`
        there (what a designer who knows only the nominal model linearizes)."""
        n, z = self.state_dim, np.zeros(self.state_dim)
        A = np.stack(
            [
                (self.nominal_affine(z + eps * ei)[0] - self.nominal_affine(z - eps * ei)[0]) / (2 * eps)
                for ei in np.eye(n)
            ],
            axis=1,
        )
        return A, np.asarray(self.nominal_affine(z)[1], float)

    def reference_controller(self) -> SaturatedLinearPolicy:
        """The saturated LQR law of the true plant with the reward's weights (`reference_weights`): a callable
        `sosrl.control.SaturatedLinearPolicy` (state (n,) -> action (m,))."""
        if self.reference_weights is None:
            raise NotAvailable(f"system {self.name!r} declares no reference_weights for its LQR reference")
        A, B = self.linearization()
        Q, R = np.diag(self.reference_weights[0]), np.diag(self.reference_weights[1])
        K, _ = dlqr(A, B, Q, R)
        return SaturatedLinearPolicy(K, self.action_low, self.action_high, name="saturated LQR of the true plant")
