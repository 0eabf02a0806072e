"""Viability kernel by grid dynamic programming (and, through `rollouts.py`, the rollout inner estimate).

For a discrete-time plant `s+ = step(s, a) + e w`, `a` in a finite action set, `w in [w_lo, w_hi]`, the
kernel of the constraint set `K_0` is the limit of

    K_{k+1} = {s in K_k : exists a with step(s, a) + e w in K_k for every w in [w_lo, w_hi]}

computed on a regular grid of any dimension (nearest-node membership of the successor; a successor
outside the grid is unsafe). The robust "for every w" is an erosion of `K_k` along `e` (the segment of
successors, sampled at the grid resolution). This is the physical reference for the size of certified
sets (docs/method.md; docs/systems/pendulum.md: area about 38 for the true pendulum on a 401 x 801 grid with 61 actions).
The default grid is the system's (`kernel_grid`); results are cached to disk, keyed by a hash of
everything that defines them.

Where a grid DP does not fit (four dimensions), a system declares `kernel_grid["method"] = "rollouts"` and
`true_kernel` returns the rollout inner estimate instead (`sosrl.barriers.rollouts`). The grid and result
types and the disk cache are `sosrl.barriers.kernel`'s (re-exported here).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sosrl.barriers.kernel import GridSpec, ViabilityKernel, _cached, _nearest
from sosrl.barriers.rollouts import (
    ROLLOUT_DEFAULTS,
    backup_laws,
    lqr_family,
    model_rollout_set,
    rollout_reference,
    rollout_viable,
)
from sosrl.grids import grid_points
from sosrl.io import cache_key

__all__ = [
    "ROLLOUT_DEFAULTS",
    "GridSpec",
    "ViabilityKernel",
    "backup_laws",
    "lqr_family",
    "model_fingerprint",
    "model_kernel",
    "model_rollout_set",
    "rollout_reference",
    "rollout_viable",
    "true_kernel",
    "viability_kernel",
]

log = logging.getLogger(__name__)


def _offsets(grid: GridSpec, e, w_lo, w_hi) -> np.ndarray:
    """Successor offsets `E w` (W, dim) for w on a grid of the box, no further apart than half a cell."""
    E = np.asarray(e, float).reshape(grid.dim, -1)
    lo = np.broadcast_to(np.asarray(w_lo, float), (E.shape[1],))
    hi = np.broadcast_to(np.asarray(w_hi, float), (E.shape[1],))
    if np.any(hi < lo):
        raise ValueError(f"uncertainty box must satisfy w_lo <= w_hi, got [{lo.tolist()}, {hi.tolist()}]")
    d = grid.spacing
    axes = []
    for j in range(E.shape[1]):
        span = (hi[j] - lo[j]) * max(abs(E[k, j]) / d[k] for k in range(grid.dim))
        axes.append(
            np.linspace(lo[j], hi[j], max(1, int(np.ceil(2 * span)) + 1)) if hi[j] > lo[j] else np.array([lo[j]])
        )
    W = grid_points(axes)
    return W @ E.T


def viability_kernel(
    step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    grid: GridSpec,
    action_low: float,
    action_high: float,
    constraint: Callable[[np.ndarray], np.ndarray],
    e: np.ndarray | None = None,
    w_lo: float | np.ndarray = 0.0,
    w_hi: float | np.ndarray = 0.0,
    max_iterations: int = 5000,
) -> ViabilityKernel:
    """Grid dynamic programming for the (robust) viability kernel.

    step(S (N, dim), a (N,)) -> (N, dim): the nominal successor, vectorised. constraint(S) -> (N,) bool: the
    constraint set K_0. The successor set for one action is `step(s, a) + E w`, `w` in the box `[w_lo, w_hi]`
    (one direction: `e` (dim,) and scalar bounds, the segment of successors; k directions: `e` (dim, k) and
    (k,) bounds); every node the set passes (sampled finer than the grid) must be in the set. Returns the
    mask, its volume (node count x cell volume) and the number of iterations to the fixed point.
    """
    S = grid.points()
    actions = np.linspace(action_low, action_high, grid.n_actions)
    offsets = _successor_offsets(grid, e, w_lo, w_hi)
    mask = np.append(np.asarray(constraint(S), bool), False)  # index n: a sentinel 'unsafe' cell
    pair_of, succ = _successor_pairs(step, grid, S, actions, offsets, mask)
    it = _fixed_point(mask, pair_of, succ, len(actions), max_iterations)
    m2 = mask[:-1].reshape(grid.shape)
    return ViabilityKernel(grid, m2, float(m2.sum() * grid.cell_volume), it)


def _successor_offsets(grid: GridSpec, e, w_lo, w_hi) -> list[np.ndarray]:
    """The successor offsets `E w` (each (1, dim)) of the uncertainty box, sampled finer than the grid."""
    e = np.zeros(grid.dim) if e is None else np.asarray(e, float)
    if e.ndim != 1:
        return [o[None, :] for o in _offsets(grid, e, w_lo, w_hi)]
    if w_hi < w_lo:
        raise ValueError(f"uncertainty interval must satisfy w_lo <= w_hi, got [{w_lo}, {w_hi}]")
    d = grid.spacing
    # w samples no further apart than half a cell along e
    span = (w_hi - w_lo) * max(abs(e[k]) / d[k] for k in range(grid.dim))
    ws = np.linspace(w_lo, w_hi, max(1, int(np.ceil(2 * span)) + 1)) if w_hi > w_lo else np.array([w_lo])
    return [w * e[None, :] for w in ws]


def _successor_pairs(step, grid: GridSpec, S: np.ndarray, actions: np.ndarray, offsets: list, mask: np.ndarray):
    """`(pair_of, succ)`: the (state, action) pairs whose every w-successor is in K_0, with their successor nodes.

    `pair_of[action, state]` is the pair's column of `succ` (W, P) (-1: dropped). A pair with a successor outside
    K_0 (or off the grid) fails in every iteration, since the set only shrinks: it is dropped at once; the extreme
    w first, where successors leave the set first."""
    n = len(S)
    order = [0, len(offsets) - 1, *range(1, len(offsets) - 1)] if len(offsets) > 1 else [0]
    pair_of = np.full((len(actions), n), -1, dtype=np.int64)
    cols_kept, total = [], 0
    start = np.flatnonzero(mask[:-1])
    for k, a in enumerate(actions):
        base = step(S, np.full(n, a))
        sel, b = np.arange(len(start)), base[start]  # the candidates, as positions in `start`
        live = np.ones(len(sel), bool)
        cols = np.empty((len(offsets), len(start)), dtype=np.int32)
        for m in order:
            idx, inside = _nearest(grid, b + offsets[m])
            cols[m, sel] = idx
            live &= inside & mask[np.where(inside, idx, n)]
            if live.sum() < 0.75 * len(live):  # compress once a quarter has failed
                sel, b, live = sel[live], b[live], live[live]
                if not len(sel):
                    break
        sel = sel[live]
        pair_of[k, start[sel]] = total + np.arange(len(sel))
        cols_kept.append(cols[:, sel])
        total += len(sel)
    return pair_of, np.concatenate(cols_kept, axis=1)


def _fixed_point(mask: np.ndarray, pair_of: np.ndarray, succ: np.ndarray, n_act: int, max_iterations: int) -> int:
    """Jacobi iteration on `mask` (in place) to the kernel; returns the number of iterations.

    A state stays if some action keeps every w-successor inside (the set of the previous iteration). Each state
    keeps a witness action, the first whose pair has not failed: a failed pair fails in every later iteration, so
    only states whose witness failed search on, from the next action."""
    witness = np.zeros(len(mask) - 1, dtype=np.int64)
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007  (the count is returned)
        alive = np.flatnonzero(mask[:-1])
        ok = np.zeros(len(alive), bool)
        search, act = np.arange(len(alive)), witness[alive]
        while len(search):
            pair = pair_of[act, alive[search]]
            has = pair >= 0
            good = np.zeros(len(search), bool)
            good[has] = mask[succ[:, pair[has]]].all(axis=0)
            ok[search[good]] = True
            witness[alive[search[good]]] = act[good]
            search, act = search[~good], act[~good] + 1
            more = act < n_act
            search, act = search[more], act[more]
        if ok.all():
            break
        mask[alive[~ok]] = False
    else:
        log.warning("viability kernel did not converge in %d iterations", max_iterations)
    return it


def true_kernel(system, grid: GridSpec | None = None, cache: str | Path | bool | None = None) -> ViabilityKernel:
    """Viability kernel of the system's constraint set for its true plant, on `grid` (default: the system's
    `kernel_grid` = GridSpec fields). cache: a folder, None for the default folder, False to disable.

    A `kernel_grid` with `"method": "rollouts"` gives the rollout reference set instead (an inner estimate,
    see the module docstring; its other keys: `ROLLOUT_DEFAULTS`).
    """
    spec = dict(system.kernel_grid)
    method = spec.pop("method", "grid")
    if method == "rollouts":
        opts = {k: spec.pop(k, v) for k, v in ROLLOUT_DEFAULTS.items()}
        return rollout_reference(system, grid or GridSpec(**spec), cache=cache, **opts)
    if method != "grid":
        raise ValueError(f"system {system.name!r}: kernel_grid method must be 'grid' or 'rollouts', got {method!r}")
    grid = grid or GridSpec(**spec)
    params = dict(dataclasses.asdict(system.params).items())
    data = {"kind": "true", "system": system.name, "params": params, "grid": dataclasses.asdict(grid), "v": 2}
    lo, hi = system.action_low, system.action_high
    if len(lo) != 1:
        raise ValueError("the grid viability kernel handles one input")

    def step(S, a):
        return system.true_step_batch(S, a.reshape(-1, 1))

    return _cached(
        data, lambda: viability_kernel(step, grid, float(lo[0]), float(hi[0]), system.in_constraints), grid, cache
    )


def model_kernel(model, constraints, grid: GridSpec, cache: str | Path | bool | None = None) -> ViabilityKernel:
    """Robust viability kernel of `{p(s) >= 0 for p in constraints}` for a PolynomialModel: for every w in its bound.

    States outside the model's box are treated as unsafe (the bound is only known on the box).
    """
    data = {
        "kind": "polynomial-model",
        "model": model_fingerprint(model),
        "constraints": [p.to_json() for p in constraints],
        "grid": dataclasses.asdict(grid),
        "v": 2,
    }
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)

    memo: list = [None, None]  # the grid's states and their F, G: every action steps the same states

    def step(S, a):
        if memo[0] is not S:
            memo[:] = [S, model.affine_parts(S)]
        return model.next_state(S, a.reshape(-1, 1), 0.0, parts=memo[1])

    def constraint(S):
        ok = np.all((lo <= S) & (hi >= S), axis=1)
        for p in constraints:
            ok &= p(S) >= -1e-12
        return ok

    return _cached(
        data,
        lambda: viability_kernel(
            step,
            grid,
            float(model.action_low[0]),
            float(model.action_high[0]),
            constraint,
            model.e,
            model.w_lo,
            model.w_hi,
        ),
        grid,
        cache,
    )


def _rounded(v):
    a = np.asarray(v, float)
    return round(float(a), 12) if a.ndim == 0 else a.round(12).tolist()


def model_fingerprint(model) -> str:
    """A stable hash of a PolynomialModel's data (polynomials, directions, bound, box, action box)."""
    parts = [
        [p.to_json() for p in model.F],
        [[g.to_json() for g in row] for row in model.G],
        np.asarray(model.e, float).round(12).tolist(),
        _rounded(model.w_lo),
        _rounded(model.w_hi),
        np.asarray(model.box_lo, float).tolist(),
        np.asarray(model.box_hi, float).tolist(),
        np.asarray(model.action_low, float).tolist(),
        np.asarray(model.action_high, float).tolist(),
    ]
    return cache_key(parts)
