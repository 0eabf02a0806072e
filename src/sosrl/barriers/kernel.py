"""The grid of a viability computation and its result (`GridSpec`, `ViabilityKernel`), and their disk cache.

A kernel is a boolean mask over the nodes of a regular grid of a box (C order, the last axis fastest) with its
volume (nodes x cell volume); results are cached to disk as .npz, keyed by a hash of everything that defines
them (`viability.py`, `rollouts.py`).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sosrl.grids import grid_points
from sosrl.io import atomic_write_bytes, cache_dir, cache_key, cached_arrays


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
        return grid_points([self.axis(k) for k in range(self.dim)])


@dataclass(frozen=True)
class ViabilityKernel:
    """The kernel on a grid: `mask[i, j, ...]` for the node `(axis0[i], axis1[j], ...)`; `area` its volume.

    `method` names how it was computed ("grid viability" or "rollouts", see the module docstring)."""

    grid: GridSpec
    mask: np.ndarray
    area: float
    iterations: int
    key: str = ""
    method: str = "grid viability"

    @property
    def node_fraction(self) -> float:
        """The fraction of grid nodes in the set (of a cell-centred grid: the fraction of its box's volume)."""
        return float(self.mask.mean())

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
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            mask=self.mask,
            lo=np.array(self.grid.lo),
            hi=np.array(self.grid.hi),
            shape=np.array(self.grid.shape),
            n_actions=self.grid.n_actions,
            area=self.area,
            iterations=self.iterations,
            key=self.key,
            method=self.method,
        )
        atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> ViabilityKernel:
        try:
            z = np.load(path)
            grid = GridSpec(tuple(z["lo"]), tuple(z["hi"]), tuple(int(v) for v in z["shape"]), int(z["n_actions"]))
            method = str(z["method"]) if "method" in z.files else "grid viability"
            return cls(grid, z["mask"].astype(bool), float(z["area"]), int(z["iterations"]), str(z["key"]), method)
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


def _cached(
    key_data: dict, compute: Callable[[], ViabilityKernel], grid: GridSpec, cache: str | Path | bool | None
) -> ViabilityKernel:
    key = cache_key(key_data)
    path = None if cache is False else cache_dir(None if cache is True else cache) / f"kernel-{key}.npz"
    computed: list[ViabilityKernel] = []

    def arrays() -> dict[str, np.ndarray]:
        computed.append(compute())
        return {"mask": computed[0].mask, "iterations": np.asarray(computed[0].iterations)}

    z = cached_arrays(path, arrays, "kernel", valid=lambda z: z["mask"].shape == grid.shape)
    if computed:
        kern = computed[0]
        return ViabilityKernel(kern.grid, kern.mask, kern.area, kern.iterations, key, kern.method)
    mask = z["mask"].astype(bool)
    method = str(key_data.get("method", "grid viability"))
    return ViabilityKernel(grid, mask, float(mask.sum() * grid.cell_volume), int(z["iterations"]), key, method)
