"""The safety-filter contract (docs/method.md, 'Safety filters') and the filter registry.

`certify(state, a_nom) -> FilterResult`: the applied action, whether it is *certified*, whether the step is
*recovering*, the worst-case margin, solver status and time. A filter never hands back the proposed action
silently after a failure: it reports the failure and applies its declared fallback.

## What a certified step means (docs/guarantees.md)
A filter enforces barrier polynomials `h_i` with their discrete-time CBF condition `h_i(s+) >= (1 - gamma_i)
h_i(s)`; its certified set is `C = {s : h_i(s) >= 0 for every i}` and `barrier_value(s) = min_i h_i(s)`.
For every step exactly one of these holds:

- *certified* (`certified=True`): the step starts in `C` (`barrier_value >= 0`) and the condition is proved
  for every `w` in the model's interval `W(s_t)`. If the plant's `d` lies in `W(s_t)` (the online model check
  says whether it did), the successor lies in `C`, since `h_i(s+) >= (1 - gamma_i) h_i(s) >= 0`; with `C`
  inside the constraint set (the SOS filter adds the constraint polynomials as walls, sosrl.barriers.barrier),
  a certified step never leaves the constraint set.
- *recovering* (`recovering=True`, `certified=False`): the step starts outside `C` (`barrier_value < 0`, or not
  a number). The condition, when proved (status "recovering"), only says that no `h_i` falls faster than its
  rate allows: `h_i(s+)` may stay negative, so the successor need not lie in `C`, and nothing is claimed about
  later steps. For the SOS filter, which enforces the walls at rate 1, a proved recovering step still ends
  inside the constraint set (for `d` in `W`); the QP filter has no walls, so its recovering steps may leave it.
  When the condition could not be proved the status says why ("infeasible", "fault:...") as for any step.
- neither: a step from inside `C` whose condition could not be proved (status "infeasible", "slack",
  "fault:...": the declared fallback was applied).

The pass-through filter certifies nothing and has no certified set: its steps are never recovering.

## The fast path
`fast_path` (the `filter.fast_path` key, default `FAST_PATH`): the per-step path with the model's interval from
`GpResidualModel.affine_predict_fast`, the state wrapped once per call, and the filters' constants kept between
calls. It makes the same decisions bit for bit on one machine as `fast_path=False`, today's reference path
(kept for comparison: tests/filters/test_fast_path.py runs both on the same states; docs/benchmarks.md).

## Batches
`filter_batch(states, proposals)` gives every state's `certify` answer (`BatchResult`: actions, certified flags,
statuses and the per-state results); the base loops over `certify`, a filter with a vectorized form of its
closed-form step overrides it with the same answers (tests/filters/test_filter_batch.py).

## Periodic coordinates
`certify`, `barrier_value` and the filters' other entry points wrap the state with the system's `wrap_state`
(its periodic coordinates, sosrl.systems.base) before anything is evaluated, so a state shifted by whole
periods gets the same decision, interval and barrier value.
"""

from __future__ import annotations

import abc
import copy
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sosrl.models.learned import LearnedModel
from sosrl.systems.base import ControlAffineSystem

#: intervention threshold: a change of the (box-clipped) action by more than this fraction of the action box's
#: half-width is a correction (relative, so that the same decision holds in any units)
INTERVENTION_TOL = 1e-8
#: the default of every filter's `fast_path` (module docstring)
FAST_PATH = True


@dataclass(frozen=True)
class FilterResult:
    """What one call of a filter decided. Shapes: actions (m,)."""

    action: np.ndarray
    proposed: np.ndarray
    intervened: bool
    certified: bool
    barrier_value: float
    margin: float
    status: str
    solve_time_s: float
    fallback: bool = False
    solver_failure: bool = False
    slack: float = 0.0
    extra: dict = field(default_factory=dict)
    #: the step starts outside the filter's certified set (module docstring); then `certified` is False
    recovering: bool = False

    @property
    def correction(self) -> np.ndarray:
        """a_CBF = applied - proposed."""
        return self.action - self.proposed


@dataclass(frozen=True)
class BatchResult:
    """What `filter_batch` decided at N states: each state's `certify` answer. Shapes: actions (N, m), the flags
    and numbers (N,); `results` holds the per-state `FilterResult`s (None where a vectorized form gives only
    these arrays)."""

    actions: np.ndarray
    certified: np.ndarray
    recovering: np.ndarray
    intervened: np.ndarray
    margins: np.ndarray
    barrier_values: np.ndarray
    statuses: list[str]
    results: list[FilterResult] | None = None
    #: without `results`: each state's slack, fallback and solver-failure flags (None: 0 and False throughout)
    slacks: np.ndarray | None = None
    fallbacks: np.ndarray | None = None
    solver_failures: np.ndarray | None = None

    def result(self, i: int, proposed: np.ndarray, solve_time_s: float = 0.0) -> FilterResult:
        """State i's answer as a `FilterResult`: the one `certify` returned where `results` holds them, else built
        from the arrays, for the proposal `proposed` (m,), with `solve_time_s` (a batch's time per state)."""
        if self.results is not None:
            return self.results[i]
        return FilterResult(
            action=self.actions[i].copy(),
            proposed=np.asarray(proposed, float),
            intervened=bool(self.intervened[i]),
            certified=bool(self.certified[i]),
            barrier_value=float(self.barrier_values[i]),
            margin=float(self.margins[i]),
            status=self.statuses[i],
            solve_time_s=float(solve_time_s),
            fallback=bool(self.fallbacks[i]) if self.fallbacks is not None else False,
            solver_failure=bool(self.solver_failures[i]) if self.solver_failures is not None else False,
            slack=float(self.slacks[i]) if self.slacks is not None else 0.0,
            recovering=bool(self.recovering[i]),
        )

    @classmethod
    def of(cls, results: list[FilterResult], m: int) -> BatchResult:
        return cls(
            actions=np.array([r.action for r in results], float).reshape(len(results), m),
            certified=np.array([r.certified for r in results], bool),
            recovering=np.array([r.recovering for r in results], bool),
            intervened=np.array([r.intervened for r in results], bool),
            margins=np.array([r.margin for r in results], float),
            barrier_values=np.array([r.barrier_value for r in results], float),
            statuses=[r.status for r in results],
            results=results,
        )


class SafetyFilter(abc.ABC):
    """Base class; subclasses implement `_certify` and register with `@register_filter(name)`."""

    name: str = "base"
    #: whether the filter certifies steps (it has a certified set; False for the pass-through filter)
    certifies: bool = True

    def __init__(self, system: ControlAffineSystem, model: LearnedModel, fast_path: bool | None = None):
        if fast_path is not None and not isinstance(fast_path, bool):
            raise ValueError(f"filter.fast_path must be true or false (or null), got {fast_path!r}")
        self.system = system
        self.model = model
        #: the per-step path (module docstring): True the fast one, False today's reference path
        self.fast_path = FAST_PATH if fast_path is None else fast_path
        self.low = np.asarray(system.action_low, float)
        self.high = np.asarray(system.action_high, float)
        #: the action box's centre and half-widths: the filters' units-free action coordinates are (a - centre) / half
        self.centre = 0.5 * (self.low + self.high)
        self.half = np.where(self.high > self.low, 0.5 * (self.high - self.low), 1.0)

    def certify(self, state: np.ndarray, a_nom: np.ndarray) -> FilterResult:
        """The filter's decision at the (wrapped) state for the proposal `a_nom`: a certified, recovering or
        uncertified step (module docstring). ValueError for a non-finite state or proposal."""
        state = np.asarray(state, float).reshape(-1)
        a_nom = np.asarray(a_nom, float).reshape(-1)
        if not all(map(math.isfinite, state.tolist())):
            raise ValueError(f"{self.name} filter: non-finite state {state!r}")
        if not all(map(math.isfinite, a_nom.tolist())):
            raise ValueError(f"{self.name} filter: non-finite proposed action {a_nom!r}")
        state = self.system.wrap_state(state)
        t0 = time.perf_counter()
        res = self._certify(state, a_nom)
        dt = time.perf_counter() - t0
        if self.fast_path and not (self.certifies and not res.barrier_value >= 0.0):
            object.__setattr__(res, "solve_time_s", dt)  # a fresh result of `_certify`: no copy needed
            return res
        fields = {**res.__dict__, "solve_time_s": dt}
        if self.certifies and not res.barrier_value >= 0.0:
            # outside C: the condition no longer keeps the successor in C (module docstring)
            fields.update(recovering=True, certified=False)
            if res.certified:
                fields.update(status="recovering", extra={**res.extra, "decision": res.status})
        return FilterResult(**fields)

    @abc.abstractmethod
    def _certify(self, state: np.ndarray, a_nom: np.ndarray) -> FilterResult: ...

    def make_result(
        self,
        action: np.ndarray,
        a_nom: np.ndarray,
        barrier_value: float,
        margin: float,
        status: str,
        certified: bool = False,
        intervened: bool | None = None,
        **flags,
    ) -> FilterResult:
        """The `FilterResult` of one decision (`solve_time_s` is set by `certify`): `intervened` None means whether
        `action` differs from the clipped proposal (`intervened`); `flags` are the result's `fallback`,
        `solver_failure`, `slack` and `extra`."""
        return FilterResult(
            action=action,
            proposed=a_nom,
            intervened=self.intervened(action, a_nom) if intervened is None else intervened,
            certified=certified,
            barrier_value=barrier_value,
            margin=margin,
            status=status,
            solve_time_s=0.0,
            **flags,
        )

    def filter_batch(self, states: np.ndarray, proposals: np.ndarray, wrapped: bool = False) -> BatchResult:
        """Every state's `certify(states[i], proposals[i])` answer (module docstring, 'Batches'). states (N, n),
        proposals (N, m); ValueError (naming the input) for a wrong shape or a non-finite entry, before any work.
        `wrapped`: the states are already wrapped (`wrap_state`), as the safety layer hands them over.

        The filter's state between calls (fault injection, the model's remembered interval) advances as the same
        calls one by one would advance it."""
        S = np.asarray(states, float)
        A = np.asarray(proposals, float)
        n, m = self.system.state_dim, len(self.low)
        if S.ndim != 2 or S.shape[1] != n:
            raise ValueError(f"{self.name} filter_batch: states must be (N, {n}), got shape {S.shape}")
        if A.ndim == 1 and m == 1:
            A = A[:, None]
        if A.shape != (len(S), m):
            raise ValueError(f"{self.name} filter_batch: proposals must be ({len(S)}, {m}), got shape {A.shape}")
        for what, X in (("states", S), ("proposals", A)):
            bad = np.flatnonzero(~np.all(np.isfinite(X), axis=1))
            if len(bad):
                raise ValueError(f"{self.name} filter_batch: non-finite {what} at rows {bad[:5].tolist()}")
        if not len(S):
            return BatchResult.of([], m)
        return self._batch(S if wrapped else self.system.wrap_state(S), A)

    def _batch(self, S: np.ndarray, A: np.ndarray) -> BatchResult:
        """`filter_batch` at wrapped, checked states; the base: `certify` state by state."""
        return BatchResult.of([self.certify(s, a) for s, a in zip(S, A)], len(self.low))

    def barrier_value(self, state: np.ndarray, wrapped: bool = False) -> float:
        """min_i h_i(s) of the barrier(s) this filter enforces at the (wrapped) state: >= 0 exactly on its
        certified set. `wrapped`: the state is already wrapped (`wrap_state`), as inside `certify`."""
        if wrapped:
            return self._barrier_value(state)
        return self._barrier_value(self.system.wrap_state(np.asarray(state, float).reshape(-1)))

    def _barrier_value(self, state: np.ndarray) -> float:
        """`barrier_value` at an already wrapped state; the base: the system's constraint polynomials."""
        return float(min(p(state) for p in self.constraint_polynomials))

    @functools.cached_property
    def constraint_polynomials(self) -> tuple:
        """The system's constraint polynomials, read once (a system may build them at every access)."""
        return tuple(self.system.constraints)

    @property
    def certificate_k_delta(self) -> float:
        """The width (posterior stds) of the interval `W` a certified step of this filter assumes: the model's
        `k_delta` unless the filter certifies against a wider one (the QP filter's `certify_k_delta`)."""
        return float(self.model.k_delta)

    def on_model_update(self) -> None:  # noqa: B027  (an optional hook, empty by default)
        """Called after the model was refit (between episodes)."""

    def clip(self, a: np.ndarray) -> np.ndarray:
        return np.clip(a, self.low, self.high)

    def intervened(self, action: np.ndarray, a_nom: np.ndarray) -> bool:
        return bool(np.max(np.abs(action - self.clip(a_nom)) / self.half) > INTERVENTION_TOL)

    def state_dict(self) -> dict:
        """What a checkpoint must keep of this filter (beyond its constructor arguments)."""
        inj = getattr(self, "injector", None)
        return {"injector": copy.deepcopy(inj), "injected_reported": getattr(self, "_injected_reported", 0)}

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` returned."""
        if state.get("injector") is not None:
            self.injector = state["injector"]
        self._injected_reported = state.get("injected_reported", 0)

    def episode_stats(self) -> dict:
        """Per-episode quantities for the CSV: the faults injected into this episode's solves."""
        inj = getattr(self, "injector", None)
        if inj is None:
            return {"faults_injected": 0}
        n = inj.n_injected - getattr(self, "_injected_reported", 0)
        self._injected_reported = inj.n_injected
        return {"faults_injected": n}


FILTERS: dict[str, type[SafetyFilter]] = {}


def register_filter(name: str) -> Callable[[type[SafetyFilter]], type[SafetyFilter]]:
    def deco(cls: type[SafetyFilter]) -> type[SafetyFilter]:
        if name in FILTERS:
            raise ValueError(f"filter {name!r} registered twice")
        cls.name = name
        FILTERS[name] = cls
        return cls

    return deco
