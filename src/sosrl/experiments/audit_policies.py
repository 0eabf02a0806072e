"""The proposal policies of the model audits (sosrl.experiments.model_audit): constant, uniform, outward, pumping,
bang-bang, each `(state, rng, system) -> proposal` in the system's action box.

- outward: the full action (a vertex of the action box) whose nominal next state comes closest to the constraint
  boundary; pumping: the vertex that maximises the scaled norm of the nominal next state (pumps energy into a
  swing); bang-bang-P: full action up for P steps, then down for P steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sosrl.grids import box_vertices

#: proposal policies of the data regimes and of the adversarial check: (state, rng, system) -> proposal
Policy = Callable[[np.ndarray, np.random.Generator, Any], np.ndarray]


def _vertex(system, state, score) -> np.ndarray:
    """The vertex of the action box whose nominal next state `c + B a` maximises `score(next state)`."""
    c, B = system.nominal_affine(state)
    V = box_vertices(system.action_low, system.action_high)
    return V[int(np.argmax([score(c + B @ v) for v in V]))].copy()


def _outward(state, rng, system) -> np.ndarray:
    """Full action towards the constraint boundary: the vertex minimising min_i p_i(nominal next state)."""
    return _vertex(system, state, lambda x: -min(float(p(x)) for p in system.constraints))


def _pumping(state, rng, system) -> np.ndarray:
    """Full action that pumps energy: the vertex maximising the scaled norm of the nominal next state."""
    scale = np.asarray(system.state_scale, float)
    return _vertex(system, state, lambda x: float(np.sum((x / scale) ** 2)))


class BangBang:
    """Full action up for `period` steps, then full action down for `period` steps, and so on (`reset` at a start)."""

    def __init__(self, period: int):
        if period < 1:
            raise ValueError(f"bang-bang period must be >= 1, got {period}")
        self.period = int(period)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def __call__(self, state, rng, system) -> np.ndarray:
        up = (self.k // self.period) % 2 == 0
        self.k += 1
        return np.asarray(system.action_high if up else system.action_low, float).copy()


def _highest(state, rng, system):
    """Full action up: the action box's upper corner."""
    return np.asarray(system.action_high, float).copy()


def _lowest(state, rng, system):
    """Full action down: the action box's lower corner."""
    return np.asarray(system.action_low, float).copy()


def _uniform(state, rng, system):
    """A uniform draw from the action box."""
    return rng.uniform(system.action_low, system.action_high)


POLICIES: dict[str, Policy] = {
    "constant+": _highest,
    "constant-": _lowest,
    "uniform": _uniform,
    "outward": _outward,
    "pumping": _pumping,
    "bang-bang-4": BangBang(4),
    "bang-bang-20": BangBang(20),
}


def reset_policy(pol) -> None:
    """Restart a policy that keeps a state between steps (`BangBang`); the others have none."""
    if hasattr(pol, "reset"):
        pol.reset()
