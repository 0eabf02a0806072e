"""Viability kernel by grid dynamic programming: the largest set that can be kept safe forever.

For a discrete-time plant `s+ = step(s, a) + e w`, `a` in a finite action set, `w in [w_lo, w_hi]`, the
kernel of the constraint set `K_0` is the limit of

    K_{k+1} = {s in K_k : exists a with step(s, a) + e w in K_k for every w in [w_lo, w_hi]}

computed on a regular grid (nearest-cell membership of the successor; a successor outside the grid
is unsafe). The robust "for every w" is an erosion of `K_k` along `e` (the segment of successors,
sampled at the grid resolution). This is the physical reference for the area of certified sets
(DESIGN.md 5; REFERENCE.md: about 38 for the true pendulum on a 401 x 801 grid with 61 actions).
Results are cached to disk, keyed by a hash of everything that defines them.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sosrl.io import cache_dir

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class GridSpec:
    """A regular (theta, thetadot) grid: `n_theta` x `n_thetadot` nodes on the given ranges."""

    theta_lo: float = -1.0
    theta_hi: float = 1.0
    thetadot_lo: float = -16.0
    thetadot_hi: float = 16.0
    n_theta: int = 401
    n_thetadot: int = 801
    n_actions: int = 61

    def __post_init__(self) -> None:
        if self.n_theta < 3 or self.n_thetadot < 3 or self.n_actions < 2:
            raise ValueError(f"grid needs >= 3 nodes per axis and >= 2 actions, got {self}")
        if not (self.theta_lo < self.theta_hi and self.thetadot_lo < self.thetadot_hi):
            raise ValueError(f"grid ranges must be increasing, got {self}")

    @property
    def theta(self) -> np.ndarray:
        return np.linspace(self.theta_lo, self.theta_hi, self.n_theta)

    @property
    def thetadot(self) -> np.ndarray:
        return np.linspace(self.thetadot_lo, self.thetadot_hi, self.n_thetadot)

    @property
    def cell_area(self) -> float:
        return ((self.theta_hi - self.theta_lo) / (self.n_theta - 1)) * (
            (self.thetadot_hi - self.thetadot_lo) / (self.n_thetadot - 1))

    def points(self) -> np.ndarray:
        """All nodes, shape (n_theta * n_thetadot, 2), theta-major (index i * n_thetadot + j)."""
        T, W = np.meshgrid(self.theta, self.thetadot, indexing="ij")
        return np.stack([T.ravel(), W.ravel()], axis=1)


@dataclass(frozen=True)
class ViabilityKernel:
    """The kernel on a grid: `mask[i, j]` for state `(theta[i], thetadot[j])`; `area` in rad^2/s."""

    grid: GridSpec
    mask: np.ndarray
    area: float
    iterations: int
    key: str = ""

    @property
    def theta(self) -> np.ndarray:
        return self.grid.theta

    @property
    def thetadot(self) -> np.ndarray:
        return self.grid.thetadot

    def contains(self, states: np.ndarray) -> np.ndarray:
        """Nearest-node membership of states (N, 2) (False off the grid)."""
        idx, inside = _nearest(self.grid, np.atleast_2d(states))
        flat = self.mask.ravel()
        return inside & flat[np.where(inside, idx, 0)]

    def max_thetadot_at(self, theta: float) -> float:
        i = int(np.argmin(np.abs(self.grid.theta - theta)))
        col = self.mask[i]
        return float(self.grid.thetadot[col].max()) if col.any() else float("nan")


def _nearest(grid: GridSpec, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dth = (grid.theta_hi - grid.theta_lo) / (grid.n_theta - 1)
    dw = (grid.thetadot_hi - grid.thetadot_lo) / (grid.n_thetadot - 1)
    i = np.rint((X[:, 0] - grid.theta_lo) / dth)
    j = np.rint((X[:, 1] - grid.thetadot_lo) / dw)
    inside = (i >= 0) & (i < grid.n_theta) & (j >= 0) & (j < grid.n_thetadot)
    idx = np.where(inside, i * grid.n_thetadot + j, -1).astype(np.int64)
    return idx, inside


def viability_kernel(step: Callable[[np.ndarray, np.ndarray], np.ndarray], grid: GridSpec,
                     action_low: float, action_high: float, constraint: Callable[[np.ndarray], np.ndarray],
                     e: np.ndarray | None = None, w_lo: float = 0.0, w_hi: float = 0.0,
                     max_iterations: int = 5000) -> ViabilityKernel:
    """Grid dynamic programming for the (robust) viability kernel.

    step(S (N, 2), a (N,)) -> (N, 2): the nominal successor, vectorised. constraint(S) -> (N,) bool: the
    constraint set K_0. The successor set for one action is the segment `step(s, a) + e w`,
    `w in [w_lo, w_hi]`; every node the segment passes (sampled finer than the grid) must be in the set.
    Returns the mask, its area (cell count x cell area) and the number of iterations to the fixed point.
    """
    if w_hi < w_lo:
        raise ValueError(f"uncertainty interval must satisfy w_lo <= w_hi, got [{w_lo}, {w_hi}]")
    S = grid.points()
    actions = np.linspace(action_low, action_high, grid.n_actions)
    n = len(S)
    e = np.zeros(2) if e is None else np.asarray(e, float)
    dth = (grid.theta_hi - grid.theta_lo) / (grid.n_theta - 1)
    dw = (grid.thetadot_hi - grid.thetadot_lo) / (grid.n_thetadot - 1)
    # w samples no further apart than half a cell along e
    span = (w_hi - w_lo) * max(abs(e[0]) / dth, abs(e[1]) / dw)
    ws = np.linspace(w_lo, w_hi, max(1, int(np.ceil(2 * span)) + 1)) if w_hi > w_lo else np.array([w_lo])
    # successor node of every (state, action, w): index n is a sentinel 'unsafe' cell
    succ = np.empty((len(actions), len(ws), n), dtype=np.int32)
    for k, a in enumerate(actions):
        base = step(S, np.full(n, a))
        for m, w in enumerate(ws):
            idx, inside = _nearest(grid, base + w * e[None, :])
            succ[k, m] = np.where(inside, idx, n)
    mask = np.append(np.asarray(constraint(S), bool), False)
    it = 0
    for it in range(1, max_iterations + 1):
        alive = np.flatnonzero(mask[:-1])
        # a state stays if some action keeps every w-successor inside
        ok = np.zeros(len(alive), bool)
        for k in range(len(actions)):
            good = np.ones(len(alive), bool)
            for m in range(len(ws)):
                good &= mask[succ[k, m, alive]]
            ok |= good
        if ok.all():
            break
        mask[alive[~ok]] = False
    else:
        log.warning("viability kernel did not converge in %d iterations", max_iterations)
    m2 = mask[:-1].reshape(grid.n_theta, grid.n_thetadot)
    return ViabilityKernel(grid, m2, float(m2.sum() * grid.cell_area), it)


def _pendulum_true_step(params):
    k_sin, k_u, dt = params.true_gain_sin, params.true_gain_u, params.dt

    def step(S, a):
        u = np.clip(a, -params.max_torque, params.max_torque)
        w1 = np.clip(S[:, 1] + (k_sin * np.sin(S[:, 0]) + k_u * u) * dt, -params.max_speed, params.max_speed)
        return np.stack([S[:, 0] + w1 * dt, w1], axis=1)

    return step


def _theta_constraint(limit: float):
    return lambda S: np.abs(S[:, 0]) <= limit + 1e-12


def _cached(key_data: dict, compute: Callable[[], ViabilityKernel], grid: GridSpec,
            cache: str | Path | None | bool) -> ViabilityKernel:
    key = hashlib.sha256(json.dumps(key_data, sort_keys=True, default=str).encode()).hexdigest()[:20]
    path = None if cache is False else cache_dir(None if cache is True else cache) / f"kernel-{key}.npz"
    if path is not None and path.exists():
        try:
            z = np.load(path)
            mask = z["mask"].astype(bool)
            if mask.shape == (grid.n_theta, grid.n_thetadot):
                return ViabilityKernel(grid, mask, float(mask.sum() * grid.cell_area), int(z["iterations"]), key)
        except (OSError, KeyError, ValueError) as err:
            log.warning("ignoring unreadable kernel cache %s: %s", path, err)
    kern = compute()
    kern = ViabilityKernel(kern.grid, kern.mask, kern.area, kern.iterations, key)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, mask=kern.mask, iterations=kern.iterations)
        os.replace(tmp, path)
    return kern


def true_plant_kernel(params=None, grid: GridSpec | None = None,
                      cache: str | Path | None | bool = None) -> ViabilityKernel:
    """Viability kernel of `|theta| <= theta_limit` for the true pendulum (exact sin, torque clip).

    cache: a folder, None for the default folder, False to disable.
    """
    from sosrl.envs.pendulum import PendulumParams

    params = params or PendulumParams()
    grid = grid or GridSpec()
    data = {"kind": "pendulum-true", "params": asdict(params), "grid": asdict(grid), "v": 1}
    return _cached(data, lambda: viability_kernel(
        _pendulum_true_step(params), grid, -params.max_torque, params.max_torque,
        _theta_constraint(params.theta_limit)), grid, cache)


def model_kernel(model, theta_limit: float = 1.0, grid: GridSpec | None = None,
                 cache: str | Path | None | bool = None) -> ViabilityKernel:
    """Robust viability kernel of `|theta| <= theta_limit` for a PolynomialModel: for every w in its bound.

    States outside the model's box are treated as unsafe (the bound is only known on the box).
    """
    grid = grid or GridSpec()
    data = {"kind": "polynomial-model", "model": model_fingerprint(model), "limit": theta_limit,
            "grid": asdict(grid), "v": 1}
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)

    def step(S, a):
        return model.next_state(S, a.reshape(-1, 1), 0.0)

    def constraint(S):
        return (np.abs(S[:, 0]) <= theta_limit + 1e-12) & np.all((S >= lo) & (S <= hi), axis=1)

    return _cached(data, lambda: viability_kernel(
        step, grid, float(model.action_low[0]), float(model.action_high[0]), constraint,
        model.e, model.w_lo, model.w_hi), grid, cache)


def model_fingerprint(model) -> str:
    """A stable hash of a PolynomialModel's data (polynomials, direction, bound, box, torque box)."""
    parts = [[p.to_json() for p in model.F], [[g.to_json() for g in row] for row in model.G],
             np.asarray(model.e, float).round(12).tolist(), round(float(model.w_lo), 12),
             round(float(model.w_hi), 12), np.asarray(model.box_lo, float).tolist(),
             np.asarray(model.box_hi, float).tolist(), np.asarray(model.action_low, float).tolist(),
             np.asarray(model.action_high, float).tolist()]
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]
