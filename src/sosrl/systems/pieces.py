"""The pieces a system hands to the layers above (the contract is sosrl.systems.base): one-step models and their
uncertainty boxes, the polynomial nominal model, residual bounds, what each uncertainty direction's model reads,
episode metrics, the phase plane, the one "not available" error, and the small helpers of periodic coordinates and
symmetric action boxes the systems share.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sosrl.polynomial import Polynomial

if TYPE_CHECKING:
    from sosrl.systems.base import ControlAffineSystem


def wrap_periodic(x, period: float):
    """Map values of a coordinate with the given period into `[-period / 2, period / 2)`.

    >>> float(wrap_periodic(3.5, 2.0))
    -0.5
    """
    half = 0.5 * float(period)
    return ((np.asarray(x, float) + half) % float(period)) - half


def symmetric_box(bound: float) -> tuple[np.ndarray, np.ndarray]:
    """The box `[-bound, bound]` of a system's one action as its `action_box`: `(low, high)`, each (1,).

    >>> symmetric_box(2.5)
    (array([-2.5]), array([2.5]))
    """
    return np.array([-bound]), np.array([bound])


def scalar_actions(actions, n: int, bound: float) -> np.ndarray:
    """The one action of each of `n` actions (the first entry of each), clipped to `[-bound, bound]`: (n,).

    >>> scalar_actions([[3.0], [-0.5]], 2, 1.0).tolist()
    [1.0, -0.5]
    """
    return np.clip(np.asarray(actions, float).reshape(n, -1)[:, 0], -bound, bound)


class UncertaintyBox:
    """The uncertainty box of a model with directions `e` ((n,) for one, (n, k) for several) and bounds `w_lo`,
    `w_hi` (floats or (k,)): `E` (n, k), `lo` and `hi` (k,), `k`. Shared by AffineStep and PolynomialModel."""

    # declared for the type checker only (no class attributes): each user defines them as its own fields
    e: np.ndarray
    w_lo: float | np.ndarray
    w_hi: float | np.ndarray

    @property
    def E(self) -> np.ndarray:
        """The uncertainty directions (n, k)."""
        e = np.asarray(self.e, dtype=np.float64)
        return e[:, None] if e.ndim == 1 else e

    @property
    def lo(self) -> np.ndarray:
        return np.atleast_1d(np.asarray(self.w_lo, dtype=np.float64))

    @property
    def hi(self) -> np.ndarray:
        return np.atleast_1d(np.asarray(self.w_hi, dtype=np.float64))

    @property
    def k(self) -> int:
        return int(self.E.shape[1])


@dataclass(frozen=True)
class AffineStep(UncertaintyBox):
    """One-step model at a known state: `s+ = c + B a + E w` with `w` in the box `[w_lo, w_hi]`.

    Shapes: c (n,), B (n, m). One uncertainty direction: e (n,), w_lo <= w_hi scalars. k directions:
    e (n, k), w_lo, w_hi (k,). `E`, `lo`, `hi` give the (n, k) / (k,) form in either case.
    """

    c: np.ndarray
    B: np.ndarray
    e: np.ndarray
    w_lo: float | np.ndarray
    w_hi: float | np.ndarray

    def next_state(self, action: np.ndarray, w) -> np.ndarray:
        """`c + B a + E w` (n,)."""
        if np.asarray(self.e).ndim == 1:
            return self.c + self.B @ np.atleast_1d(action) + self.e * w
        return self.c + self.B @ np.atleast_1d(action) + self.E @ np.atleast_1d(w)


@dataclass(frozen=True)
class NominalPolynomial:
    """The nominal model as polynomials valid on a box: `s+ = F(s) + G(s) a + E (r + d)`, `|r_j| <= remainder_j`.

    F: n polynomials, G: n x m polynomials in the state; `remainder` (k,) bounds the approximation error along
    each uncertainty direction on `[box_lo, box_hi]` (e.g. a Chebyshev remainder); `info` says how it was made.
    """

    F: tuple[Polynomial, ...]
    G: tuple[tuple[Polynomial, ...], ...]
    remainder: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class ResidualBounds:
    """What a stated parameter box says about the unknown term `d` at N states, every action:

        mean0 + mean1 . a - (radius0 + radius1 . |a|)  <=  d(s, a)  <=  mean0 + mean1 . a + (radius0 + radius1 . |a|)

    for every parameter value in the box and every action `a` of the action box (m,). One uncertainty
    direction: mean0, radius0 (N,); mean1, radius1 (N, m). k directions: mean0, radius0 (N, k); mean1, radius1
    (N, k, m), one bound per direction (`direction(j)`). radius0, radius1 >= 0.
    """

    mean0: np.ndarray
    mean1: np.ndarray
    radius0: np.ndarray
    radius1: np.ndarray

    @property
    def k(self) -> int:
        """The number of uncertainty directions bounded (1 for the (N,) form)."""
        m0 = np.asarray(self.mean0)
        return 1 if m0.ndim == 1 else int(m0.shape[1])

    def direction(self, j: int) -> ResidualBounds:
        """The bounds of direction j in the one-direction form ((N,), (N, m))."""
        if not 0 <= j < self.k:
            raise ValueError(f"direction {j} outside 0..{self.k - 1}")
        if np.asarray(self.mean0).ndim == 1:
            return self
        return ResidualBounds(self.mean0[:, j], self.mean1[:, j, :], self.radius0[:, j], self.radius1[:, j, :])

    def halfwidth(self, action_low, action_high) -> np.ndarray:
        """The half-width valid for every action of the box [action_low, action_high]: (N,), or (N, k)."""
        amax = np.maximum(np.abs(np.asarray(action_low, float)), np.abs(np.asarray(action_high, float)))
        return self.radius0 + self.radius1 @ amax


@dataclass(frozen=True)
class Switch:
    """An indicator `[z_feature < threshold]` of one input feature whose threshold is known only to lie in
    `[low, high]` (a brake that engages below an uncertain gap, say).

    Below `low` it is on for every threshold of the range, at or above `high` off; in between it is
    *ambiguous*: either branch may hold, so a model may not claim to know which.
    """

    feature: int
    low: float
    high: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low <= self.high):
            raise ValueError(f"switch threshold range must be finite with low <= high, got [{self.low}, {self.high}]")


@dataclass(frozen=True)
class DirectionInputs:
    """What the model of one uncertainty direction reads of the state: features `z = matrix @ s` and switches.

    `matrix` (q, n): linear features of the state (rows of the identity select coordinates; a row `e_i - e_j`
    is a gap), `names` (q,) their names, `scale` (q,) their typical magnitudes (input scaling), `switches`
    indicators of features with an uncertain threshold (`Switch`). The model's inputs are `z` followed by one
    0 / 1 value per switch (`features`); at a state where a switch is ambiguous the model of that direction
    falls back to its prior (sosrl.models.learned).
    """

    matrix: np.ndarray
    names: tuple[str, ...]
    scale: tuple[float, ...]
    switches: tuple[Switch, ...] = ()

    def __post_init__(self) -> None:
        M = np.atleast_2d(np.asarray(self.matrix, float))
        object.__setattr__(self, "matrix", M)
        q = M.shape[0]
        if len(self.names) != q or len(self.scale) != q:
            raise ValueError(f"direction inputs: {q} features need {q} names and scales")
        if any(not (np.isfinite(c) and c > 0) for c in self.scale):
            raise ValueError(f"direction inputs: every feature scale must be positive, got {self.scale}")
        for sw in self.switches:
            if not 0 <= sw.feature < q:
                raise ValueError(f"direction inputs: switch feature {sw.feature} outside 0..{q - 1}")

    @classmethod
    def select(cls, system: ControlAffineSystem, coordinates, switches: tuple[Switch, ...] = ()) -> DirectionInputs:
        """The features that are the given state coordinates of `system` (scaled by its `state_scale`)."""
        idx = [int(i) for i in coordinates]
        M = np.eye(system.state_dim)[idx]
        return cls(
            M, tuple(system.state_names[i] for i in idx), tuple(float(system.state_scale[i]) for i in idx), switches
        )

    @property
    def n_inputs(self) -> int:
        """The model's input count: the features and one indicator per switch."""
        return int(self.matrix.shape[0]) + len(self.switches)

    @property
    def input_scale(self) -> np.ndarray:
        """The scale of each model input (the features' scales, 1 for every indicator)."""
        return np.concatenate([np.asarray(self.scale, float), np.ones(len(self.switches))])

    @property
    def selected(self) -> np.ndarray | None:
        """The state coordinates the features are, when every row selects one coordinate (else None)."""
        M = self.matrix
        if np.all(np.sum(M != 0, axis=1) == 1) and np.all(M[M != 0] == 1.0):
            return np.argmax(M != 0, axis=1)
        return None

    def features(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model inputs at states (N, n): `(Z, ambiguous)`, Z (N, q + switches), ambiguous (N,) bool (some
        switch's feature lies inside its threshold range; its indicator is then set to 0 and means nothing)."""
        S = np.atleast_2d(np.asarray(states, float))
        Z = S @ self.matrix.T
        ind = np.zeros((len(S), len(self.switches)))
        amb = np.zeros(len(S), bool)
        for k, sw in enumerate(self.switches):
            z = Z[:, sw.feature]
            ind[:, k] = z < sw.low
            amb |= (z >= sw.low) & (z < sw.high)
        return np.hstack([Z, ind]), amb


@dataclass(frozen=True)
class EpisodeMetric:
    """A per-episode number of a system, one column of episodes.csv (and summary.csv).

    `reduce` says how episodes combine over a run ("max" or "min"); `limit` is the safe boundary drawn in
    its figure (None: no line); `label` is the axis / table label.
    """

    name: str
    label: str
    reduce: str = "max"
    limit: float | None = None

    def __post_init__(self) -> None:
        if self.reduce not in ("max", "min"):
            raise ValueError(f"episode metric {self.name!r}: reduce must be 'max' or 'min', got {self.reduce!r}")


@dataclass(frozen=True)
class PhaseProjection:
    """The plane of the phase portrait: state coordinates `axes` (i, j), their labels and plot limits, and the
    barrier presets drawn there as reference sets (`overlays`, e.g. a published safe set)."""

    axes: tuple[int, int]
    labels: tuple[str, str]
    limits: tuple[tuple[float, float], tuple[float, float]]
    overlays: tuple[str, ...] = ()


class NotAvailable(NotImplementedError, ValueError):
    """The one way a system says that an optional capability is not available, with the reason as its message.

    Raised by the optional members (`polynomial_nominal` of a system without a polynomial model, `residual_prior`
    without a parameter box, `kernel_grid`, `with_true_nominal`, `reference_controller`, `default_qp_halfplanes`
    when a constraint is not linear); the layers above catch it and fall back (or report the reason as a user error:
    it is a ValueError too).
    """
