"""Grids of boxes, the one helper for them: the points of a tensor grid, a box's regular grid and its vertices.

>>> grid_points([[0.0, 1.0], [5.0, 6.0, 7.0]]).tolist()
[[0.0, 5.0], [0.0, 6.0], [0.0, 7.0], [1.0, 5.0], [1.0, 6.0], [1.0, 7.0]]
>>> box_grid([0.0, -1.0], [1.0, 1.0], (2, 3)).tolist()
[[0.0, -1.0], [0.0, 0.0], [0.0, 1.0], [1.0, -1.0], [1.0, 0.0], [1.0, 1.0]]
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


def grid_points(axes: Sequence[ArrayLike]) -> np.ndarray:
    """Every point of the tensor grid of the given axes, the first axis slowest ("ij" order): (prod len, n)."""
    arrays = [np.asarray(a, float).reshape(-1) for a in axes]
    if not arrays:
        raise ValueError("a grid needs at least one axis")
    return np.stack(np.meshgrid(*arrays, indexing="ij"), -1).reshape(-1, len(arrays))


def box_axes(low, high, shape) -> list[np.ndarray]:
    """The axes of a regular grid of the box [low, high] (n,): `shape[i]` evenly spaced values from low to high (an
    int shape is the same count on every axis)."""
    low, high = np.atleast_1d(np.asarray(low, float)), np.atleast_1d(np.asarray(high, float))
    counts = [int(shape)] * len(low) if isinstance(shape, (int, np.integer)) else [int(k) for k in shape]
    if len(counts) != len(low) or low.shape != high.shape:
        raise ValueError(f"a box grid needs one count per coordinate: box of {len(low)}, shape {shape!r}")
    if any(k < 1 for k in counts):
        raise ValueError(f"a box grid needs at least one point per axis, got {shape!r}")
    return [np.linspace(lo, hi, k) for lo, hi, k in zip(low, high, counts, strict=True)]


def box_grid(low, high, shape) -> np.ndarray:
    """The points of a regular grid of the box [low, high]: `grid_points(box_axes(low, high, shape))`."""
    return grid_points(box_axes(low, high, shape))


def box_vertices(low, high) -> np.ndarray:
    """The 2^m vertices of the box [low, high] (m,) -> (2^m, m) (a fresh array; the per-step callers' boxes are
    remembered).

    >>> box_vertices([0.0, -1.0], [1.0, 1.0]).tolist()
    [[0.0, -1.0], [0.0, 1.0], [1.0, -1.0], [1.0, 1.0]]
    """
    low, high = np.atleast_1d(np.asarray(low, float)), np.atleast_1d(np.asarray(high, float))
    return _box_vertices(tuple(low.tolist()), tuple(high.tolist())).copy()


@functools.lru_cache(maxsize=64)
def _box_vertices(low: tuple, high: tuple) -> np.ndarray:
    return grid_points([(lo, hi) for lo, hi in zip(low, high, strict=True)])
