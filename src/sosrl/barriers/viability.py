"""Viability kernel by grid dynamic programming: the largest set that can be kept safe forever.

For a discrete-time plant `s+ = step(s, a) + e w`, `a` in a finite action set, `w in [w_lo, w_hi]`, the
kernel of the constraint set `K_0` is the limit of

    K_{k+1} = {s in K_k : exists a with step(s, a) + e w in K_k for every w in [w_lo, w_hi]}

computed on a regular grid of any dimension (nearest-node membership of the successor; a successor
outside the grid is unsafe). The robust "for every w" is an erosion of `K_k` along `e` (the segment of
successors, sampled at the grid resolution). This is the physical reference for the size of certified
sets (DESIGN.md 5; REFERENCE.md: area about 38 for the true pendulum on a 401 x 801 grid with 61 actions).
The default grid is the system's (`kernel_grid`); results are cached to disk, keyed by a hash of
everything that defines them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sosrl.io import cache_dir

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GridSpec:
    """A regular grid over the box `[lo, hi]` with `shape[k]` nodes along coordinate k, and `n_actions` actions
    per input on the action box (single input: a uniform grid of `n_actions` values)."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    n_actions: int = 61

    def __post_init__(self) -> None:
        lo, hi, shape = tuple(map(float, self.lo)), tuple(map(float, self.hi)), tuple(map(int, self.shape))
        if not (len(lo) == len(hi) == len(shape)) or not lo:
            raise ValueError(f"grid lo, hi and shape must have the same length, got {self}")
        if any(n < 3 for n in shape) or self.n_actions < 2:
            raise ValueError(f"grid needs >= 3 nodes per axis and >= 2 actions, got {self}")
        if not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"grid ranges must be increasing, got {self}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)

    @property
    def dim(self) -> int:
        return len(self.shape)

    def axis(self, k: int) -> np.ndarray:
        """The node coordinates along axis k."""
        return np.linspace(self.lo[k], self.hi[k], self.shape[k])

    @property
    def spacing(self) -> np.ndarray:
        return np.array([(b - a) / (n - 1) for a, b, n in zip(self.lo, self.hi, self.shape)])

    @property
    def cell_volume(self) -> float:
        return float(np.prod(self.spacing))

    def points(self) -> np.ndarray:
        """All nodes, shape (prod(shape), dim), in C order (the last axis fastest)."""
        mesh = np.meshgrid(*[self.axis(k) for k in range(self.dim)], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)


@dataclass(frozen=True)
class ViabilityKernel:
    """The kernel on a grid: `mask[i, j, ...]` for the node `(axis0[i], axis1[j], ...)`; `area` its volume."""

    grid: GridSpec
    mask: np.ndarray
    area: float
    iterations: int
    key: str = ""

    def axis(self, k: int) -> np.ndarray:
        return self.grid.axis(k)

    def contains(self, states: np.ndarray) -> np.ndarray:
        """Nearest-node membership of states (N, dim) (False off the grid)."""
        idx, inside = _nearest(self.grid, np.atleast_2d(states))
        flat = self.mask.ravel()
        return inside & flat[np.where(inside, idx, 0)]

    def extent_at(self, k: int, value: float, j: int) -> float:
        """The largest |coordinate j| in the kernel on the grid slice nearest to `coordinate k = value`
        (2-D grids: e.g. the largest |thetadot| at theta = 0)."""
        if self.grid.dim != 2:
            raise ValueError("extent_at needs a 2-D kernel")
        i = int(np.argmin(np.abs(self.grid.axis(k) - value)))
        col = np.take(self.mask, i, axis=k)
        vals = np.abs(self.grid.axis(j)[col])
        return float(vals.max()) if col.any() else float("nan")

    def save(self, path: str | Path) -> None:
        """The kernel as .npz (mask, grid, area, iterations): what figures and reports read."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, mask=self.mask, lo=np.array(self.grid.lo), hi=np.array(self.grid.hi),
                            shape=np.array(self.grid.shape), n_actions=self.grid.n_actions, area=self.area,
                            iterations=self.iterations, key=self.key)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> ViabilityKernel:
        try:
            z = np.load(path)
            grid = GridSpec(tuple(z["lo"]), tuple(z["hi"]), tuple(int(v) for v in z["shape"]), int(z["n_actions"]))
            return cls(grid, z["mask"].astype(bool), float(z["area"]), int(z["iterations"]), str(z["key"]))
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"{path} is not a viability kernel file: {err}") from None


def _nearest(grid: GridSpec, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = grid.spacing
    idx = np.zeros(len(X))
    inside = np.ones(len(X), bool)
    for k in range(grid.dim):
        i = np.rint((X[:, k] - grid.lo[k]) / d[k])
        inside &= (i >= 0) & (i < grid.shape[k])
        idx = idx * grid.shape[k] + i
    return np.where(inside, idx, -1).astype(np.int64), inside


def viability_kernel(step: Callable[[np.ndarray, np.ndarray], np.ndarray], grid: GridSpec,
                     action_low: float, action_high: float, constraint: Callable[[np.ndarray], np.ndarray],
                     e: np.ndarray | None = None, w_lo: float = 0.0, w_hi: float = 0.0,
                     max_iterations: int = 5000) -> ViabilityKernel:
    """Grid dynamic programming for the (robust) viability kernel.

    step(S (N, dim), a (N,)) -> (N, dim): the nominal successor, vectorised. constraint(S) -> (N,) bool: the
    constraint set K_0. The successor set for one action is the segment `step(s, a) + e w`,
    `w in [w_lo, w_hi]`; every node the segment passes (sampled finer than the grid) must be in the set.
    Returns the mask, its volume (node count x cell volume) and the number of iterations to the fixed point.
    """
    if w_hi < w_lo:
        raise ValueError(f"uncertainty interval must satisfy w_lo <= w_hi, got [{w_lo}, {w_hi}]")
    S = grid.points()
    actions = np.linspace(action_low, action_high, grid.n_actions)
    n = len(S)
    e = np.zeros(grid.dim) if e is None else np.asarray(e, float)
    d = grid.spacing
    # w samples no further apart than half a cell along e
    span = (w_hi - w_lo) * max(abs(e[k]) / d[k] for k in range(grid.dim))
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
    for it in range(1, max_iterations + 1):  # noqa: B007  (the count is returned)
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
    m2 = mask[:-1].reshape(grid.shape)
    return ViabilityKernel(grid, m2, float(m2.sum() * grid.cell_volume), it)


def _cached(key_data: dict, compute: Callable[[], ViabilityKernel], grid: GridSpec,
            cache: str | Path | bool | None) -> ViabilityKernel:
    key = hashlib.sha256(json.dumps(key_data, sort_keys=True, default=str).encode()).hexdigest()[:20]
    path = None if cache is False else cache_dir(None if cache is True else cache) / f"kernel-{key}.npz"
    if path is not None and path.exists():
        try:
            z = np.load(path)
            mask = z["mask"].astype(bool)
            if mask.shape == grid.shape:
                return ViabilityKernel(grid, mask, float(mask.sum() * grid.cell_volume), int(z["iterations"]), key)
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


def true_kernel(system, grid: GridSpec | None = None, cache: str | Path | bool | None = None) -> ViabilityKernel:
    """Viability kernel of the system's constraint set for its true plant, on `grid` (default: the system's
    `kernel_grid` = GridSpec fields). cache: a folder, None for the default folder, False to disable.
    """
    grid = grid or GridSpec(**system.kernel_grid)
    params = dict(dataclasses.asdict(system.params).items())
    data = {"kind": "true", "system": system.name, "params": params, "grid": dataclasses.asdict(grid), "v": 2}
    lo, hi = system.action_low, system.action_high
    if len(lo) != 1:
        raise ValueError("the grid viability kernel handles one input")

    def step(S, a):
        return system.true_step_batch(S, a.reshape(-1, 1))

    return _cached(data, lambda: viability_kernel(step, grid, float(lo[0]), float(hi[0]), system.in_constraints),
                   grid, cache)


def model_kernel(model, constraints, grid: GridSpec, cache: str | Path | bool | None = None) -> ViabilityKernel:
    """Robust viability kernel of `{p(s) >= 0 for p in constraints}` for a PolynomialModel: for every w in its bound.

    States outside the model's box are treated as unsafe (the bound is only known on the box).
    """
    data = {"kind": "polynomial-model", "model": model_fingerprint(model),
            "constraints": [p.to_json() for p in constraints], "grid": dataclasses.asdict(grid), "v": 2}
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)

    def step(S, a):
        return model.next_state(S, a.reshape(-1, 1), 0.0)

    def constraint(S):
        ok = np.all((lo <= S) & (hi >= S), axis=1)
        for p in constraints:
            ok &= p(S) >= -1e-12
        return ok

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
