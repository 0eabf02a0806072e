"""The learned model's small values: the stored transitions, one direction's interval at a state and one
transition's online check (sosrl.models.learned)."""

from __future__ import annotations

from dataclasses import dataclass
from math import erf, sqrt

import numpy as np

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
