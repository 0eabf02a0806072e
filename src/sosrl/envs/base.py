"""The contract every system satisfies: true plant, nominal control-affine model, safe set, starts.

A system is `s+ = f(s) + g(s) a + e d(s, a)`: `f`, `g` the nominal (wrong) model, `e` the direction in
which the unknown term `d` enters (DESIGN.md 2), and a safe set given as polynomial inequalities
`p_i(s) >= 0`. Filters and models ask the system for these pieces; they never branch on its name.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from sosrl.polynomial import Polynomial


@dataclass(frozen=True)
class AffineStep:
    """One-step model at a known state: `s+ = c + B a + e w` with `w` in `[w_lo, w_hi]`.

    Shapes: c (n,), B (n, m), e (n,); w_lo <= w_hi scalars (one uncertainty dimension).
    """

    c: np.ndarray
    B: np.ndarray
    e: np.ndarray
    w_lo: float
    w_hi: float

    def next_state(self, action: np.ndarray, w: float) -> np.ndarray:
        return self.c + self.B @ np.atleast_1d(action) + self.e * w


class ControlAffineSystem(abc.ABC):
    """A plant with a known nominal control-affine model and an unknown additive term."""

    #: names of the state coordinates, used as polynomial variable names
    state_names: tuple[str, ...]
    action_dim: int = 1
    #: typical magnitude of each state coordinate (input scaling for learned models)
    state_scale: tuple[float, ...] = ()

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    @abc.abstractmethod
    def action_low(self) -> np.ndarray: ...

    @property
    @abc.abstractmethod
    def action_high(self) -> np.ndarray: ...

    @abc.abstractmethod
    def true_step(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The real plant: next state from state (n,) and action (m,)."""

    @abc.abstractmethod
    def nominal_affine(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal model at a known state: `(c, B)` with nominal next state `c + B a` (exact values)."""

    @property
    @abc.abstractmethod
    def disturbance_direction(self) -> np.ndarray:
        """`e` (n,): the unknown term enters the next state as `e * d`."""

    def disturbance_target(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> float:
        """The scalar `d` that explains one observed transition: `s+ = c + B a + e d` (least squares in e)."""
        c, B = self.nominal_affine(state)
        a = np.clip(np.atleast_1d(action), self.action_low, self.action_high)
        r = np.asarray(next_state, float) - (c + B @ a)
        e = self.disturbance_direction
        return float(e @ r / (e @ e))

    @property
    @abc.abstractmethod
    def constraints(self) -> list[Polynomial]:
        """The constraint set as polynomial inequalities `p_i(s) >= 0` (all must hold)."""

    @abc.abstractmethod
    def is_unsafe(self, state: np.ndarray) -> bool:
        """True when the state violates the constraint set."""

    @abc.abstractmethod
    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """One initial state from the start distribution."""

    @property
    @abc.abstractmethod
    def start_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the start distribution's support."""
