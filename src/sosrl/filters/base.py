"""The safety-filter contract (docs/method.md, 'Safety filters') and the filter registry.

`certify(state, a_nom) -> FilterResult`: the applied action, whether it is *certified* (proved to keep
every barrier's discrete-time CBF condition `h(s+) >= (1 - gamma) h(s)` for every `w` in the model's
interval), the worst-case margin, solver status and time. A filter never hands back the proposed action
silently after a failure: it reports the failure and applies its declared fallback.
"""

from __future__ import annotations

import abc
import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sosrl.models.learned import LearnedModel
from sosrl.systems.base import ControlAffineSystem

#: intervention threshold: a change of the (box-clipped) action by more than this fraction of the action box's
#: half-width is a correction (relative, so that the same decision holds in any units)
INTERVENTION_TOL = 1e-8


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

    @property
    def correction(self) -> np.ndarray:
        """a_CBF = applied - proposed."""
        return self.action - self.proposed


class SafetyFilter(abc.ABC):
    """Base class; subclasses implement `_certify` and register with `@register_filter(name)`."""

    name: str = "base"

    def __init__(self, system: ControlAffineSystem, model: LearnedModel):
        self.system = system
        self.model = model
        self.low = np.asarray(system.action_low, float)
        self.high = np.asarray(system.action_high, float)
        #: the action box's centre and half-widths: the filters' units-free action coordinates are (a - centre) / half
        self.centre = 0.5 * (self.low + self.high)
        self.half = np.where(self.high > self.low, 0.5 * (self.high - self.low), 1.0)

    def certify(self, state: np.ndarray, a_nom: np.ndarray) -> FilterResult:
        state = np.asarray(state, float).reshape(-1)
        a_nom = np.asarray(a_nom, float).reshape(-1)
        if not np.all(np.isfinite(state)):
            raise ValueError(f"{self.name} filter: non-finite state {state!r}")
        if not np.all(np.isfinite(a_nom)):
            raise ValueError(f"{self.name} filter: non-finite proposed action {a_nom!r}")
        t0 = time.perf_counter()
        res = self._certify(state, a_nom)
        dt = time.perf_counter() - t0
        return FilterResult(**{**res.__dict__, "solve_time_s": dt})

    @abc.abstractmethod
    def _certify(self, state: np.ndarray, a_nom: np.ndarray) -> FilterResult: ...

    def barrier_value(self, state: np.ndarray) -> float:
        """min_i h_i(s) of the barrier(s) this filter enforces."""
        return float(min(p(state) for p in self.system.constraints))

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
