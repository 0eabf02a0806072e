"""Viability kernel by grid dynamic programming, and a rollout inner estimate where a grid DP does not fit.

For a discrete-time plant `s+ = step(s, a) + e w`, `a` in a finite action set, `w in [w_lo, w_hi]`, the
kernel of the constraint set `K_0` is the limit of

    K_{k+1} = {s in K_k : exists a with step(s, a) + e w in K_k for every w in [w_lo, w_hi]}

computed on a regular grid of any dimension (nearest-node membership of the successor; a successor
outside the grid is unsafe). The robust "for every w" is an erosion of `K_k` along `e` (the segment of
successors, sampled at the grid resolution). This is the physical reference for the size of certified
sets (docs/method.md; docs/systems/pendulum.md: area about 38 for the true pendulum on a 401 x 801 grid with 61 actions).
The default grid is the system's (`kernel_grid`); results are cached to disk, keyed by a hash of
everything that defines them.

In four dimensions a grid coarse enough to fit in memory cannot resolve one control step (the cart-pole
moves a few percent of a cell per step, so nearest-node snapping would freeze it), so a system may declare
`kernel_grid["method"] = "rollouts"`: the *rollout reference set*, an inner estimate of the kernel. Every
node of a cell-centred grid of the constraint box is simulated on the true plant under a seeded family of
backup laws (saturated LQR laws of the true plant's linearisation with random weights, each also with a
constant full-force push for a few first steps) for `horizon` steps; a node belongs to the set when some law
keeps every step inside the constraint set and ends within `terminal_fraction` of the box around the origin.
Every such state is viable (the simulation is exact), so the set's volume is a lower bound of the kernel's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sosrl.control import dlqr
from sosrl.grids import grid_points
from sosrl.io import atomic_write_bytes, cache_dir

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
    n = len(S)
    e = np.zeros(grid.dim) if e is None else np.asarray(e, float)
    if e.ndim == 1:
        if w_hi < w_lo:
            raise ValueError(f"uncertainty interval must satisfy w_lo <= w_hi, got [{w_lo}, {w_hi}]")
        d = grid.spacing
        # w samples no further apart than half a cell along e
        span = (w_hi - w_lo) * max(abs(e[k]) / d[k] for k in range(grid.dim))
        ws = np.linspace(w_lo, w_hi, max(1, int(np.ceil(2 * span)) + 1)) if w_hi > w_lo else np.array([w_lo])
        offsets = [w * e[None, :] for w in ws]
    else:
        offsets = [o[None, :] for o in _offsets(grid, e, w_lo, w_hi)]
    mask = np.append(np.asarray(constraint(S), bool), False)  # index n: a sentinel 'unsafe' cell
    # the (state, action) pairs whose every w-successor is in K_0, with their successor nodes (W, P). A pair
    # with a successor outside K_0 (or off the grid) fails in every iteration, since the set only shrinks: it
    # is dropped at once; the extreme w first, where successors leave the set first.
    order = [0, len(offsets) - 1, *range(1, len(offsets) - 1)] if len(offsets) > 1 else [0]
    pair_of = np.full((len(actions), n), -1, dtype=np.int64)  # (action, state) -> its column of `succ`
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
    succ = np.concatenate(cols_kept, axis=1)
    del cols_kept
    # Jacobi iteration: a state stays if some action keeps every w-successor inside (the set of the previous
    # iteration). Each state keeps a witness action, the first whose pair has not failed: a failed pair fails
    # in every later iteration, so only states whose witness failed search on, from the next action.
    n_act = len(actions)
    witness = np.zeros(n, dtype=np.int64)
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
    m2 = mask[:-1].reshape(grid.shape)
    return ViabilityKernel(grid, m2, float(m2.sum() * grid.cell_volume), it)


def _cached(
    key_data: dict, compute: Callable[[], ViabilityKernel], grid: GridSpec, cache: str | Path | bool | None
) -> ViabilityKernel:
    key = hashlib.sha256(json.dumps(key_data, sort_keys=True, default=str).encode()).hexdigest()[:20]
    path = None if cache is False else cache_dir(None if cache is True else cache) / f"kernel-{key}.npz"
    if path is not None and path.exists():
        try:
            z = np.load(path)
            mask = z["mask"].astype(bool)
            if mask.shape == grid.shape:
                return ViabilityKernel(
                    grid,
                    mask,
                    float(mask.sum() * grid.cell_volume),
                    int(z["iterations"]),
                    key,
                    str(key_data.get("method", "grid viability")),
                )
        except (OSError, KeyError, ValueError) as err:
            log.warning("ignoring unreadable kernel cache %s: %s", path, err)
    kern = compute()
    kern = ViabilityKernel(kern.grid, kern.mask, kern.area, kern.iterations, key, kern.method)
    if path is not None:  # written atomically: processes sharing the cache never read a partial file
        buf = io.BytesIO()
        np.savez_compressed(buf, mask=kern.mask, iterations=kern.iterations)
        atomic_write_bytes(path, buf.getvalue())
    return kern


#: options of the rollout reference set (`kernel_grid` keys besides the grid's) and their defaults
ROLLOUT_DEFAULTS = {"horizon": 250, "n_laws": 48, "push_steps": (0, 3, 6), "terminal_fraction": 0.05, "seed": 0}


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


def lqr_family(
    A: np.ndarray, B: np.ndarray, bound: np.ndarray, a_max: float, n_laws: int, seed: int = 0
) -> list[np.ndarray]:
    """Gains K (n,) of LQR laws `a = -K s` of `s+ = A s + B a`: the first with `Q = diag(1 / bound_k^2)`,
    `R = 1 / a_max^2`, the others with each weight scaled by a seeded log-uniform factor in [0.1, 10] (R in
    [0.01, 100])."""
    bound = np.asarray(bound, float)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_laws):
        q = np.ones(len(bound)) if k == 0 else 10.0 ** rng.uniform(-1, 1, len(bound))
        r = 1.0 if k == 0 else 10.0 ** rng.uniform(-2, 2)
        K, _ = dlqr(A, B, np.diag(q / bound**2), np.array([[r / a_max**2]]))
        out.append(K[0])
    return out


def backup_laws(system, n_laws: int, seed: int = 0) -> list[np.ndarray]:
    """`lqr_family` of the true plant's linearisation (bounds: the model box)."""
    A, B = system.linearization()
    lo, hi = system.model_box
    bound = np.maximum(np.abs(np.asarray(lo, float)), np.abs(np.asarray(hi, float)))
    return lqr_family(A, B, bound, float(np.min(system.action_high)), n_laws, seed)


def rollout_viable(
    step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    S0: np.ndarray,
    gains,
    a_lo: float,
    a_hi: float,
    in_set: Callable[[np.ndarray], np.ndarray],
    horizon: int,
    push_steps,
    terminal: np.ndarray,
) -> np.ndarray:
    """(N,) bool: the states S0 (N, n) from which a rollout of `step(S, a (N, 1))` stays in `in_set` for `horizon`
    steps and ends with `|s_i| <= terminal_i`, under one of the saturated laws `a = clip(-K s)` (each also after a
    constant push a_hi / a_lo, alternating by law, held for p first steps, p in push_steps; 0: no push)."""
    viable = np.zeros(len(S0), bool)
    for k, K in enumerate(gains):
        for p in push_steps:
            idx = np.flatnonzero(~viable)
            S = S0[idx]
            push = a_hi if k % 2 == 0 else a_lo
            for t in range(horizon):
                if not len(idx):
                    break
                a = np.full(len(S), push) if t < p else np.clip(-S @ K, a_lo, a_hi)
                S = step(S, a[:, None])
                alive = in_set(S)  # a rollout that leaves the set is dropped
                S, idx = S[alive], idx[alive]
            ok = np.all(np.abs(S) <= terminal[None, :], axis=1)
            viable[idx[ok]] = True
        log.debug("rollouts: law %d of %d, %.4f of the states viable", k + 1, len(gains), viable.mean())
    return viable


def model_rollout_set(
    model,
    constraints,
    S0: np.ndarray,
    n_laws: int = 12,
    horizon: int = 150,
    terminal_fraction: float = 0.05,
    seed: int = 0,
) -> np.ndarray:
    """(N,) bool: states of S0 that one of the model's saturated LQR laws keeps inside the constraints and the box
    (the model's mean successor, w = 0) and brings near the origin: where a synthesis should grow C."""
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)
    n = len(lo)
    A = np.zeros((n, n))
    for i, f in enumerate(model.F):
        for ex, c in zip(f.exponents, f.coefficients):
            if ex.sum() == 1:
                A[i, int(np.argmax(ex))] += c
    B = np.array([[row[0](np.zeros(n))] for row in model.G])
    bound = np.maximum(np.abs(lo), np.abs(hi))
    a_lo, a_hi = float(model.action_low[0]), float(model.action_high[0])

    def step(S, a):
        return model.next_state(S, a, 0.0)

    def in_set(S):
        ok = np.all((lo <= S) & (hi >= S), axis=1)
        for c in constraints:
            ok &= c(S) >= -1e-12
        return ok

    gains = lqr_family(A, B, bound, min(-a_lo, a_hi), n_laws, seed)
    return rollout_viable(
        step, np.asarray(S0, float), gains, a_lo, a_hi, in_set, horizon, (0,), terminal_fraction * bound
    )


def rollout_reference(
    system,
    grid: GridSpec,
    horizon: int = 250,
    n_laws: int = 48,
    push_steps=(0, 3, 6),
    terminal_fraction: float = 0.05,
    seed: int = 0,
    cache: str | Path | bool | None = None,
) -> ViabilityKernel:
    """The rollout reference set of the true plant on `grid` (an inner estimate of the viability kernel).

    Each node is simulated for `horizon` steps under every law of `backup_laws(system, n_laws, seed)`, and
    under each law after a constant push `a = +-a_max` held for `p` first steps (p in `push_steps`, 0: none; the
    push sign of law k alternates); the node is in the set when one of these rollouts stays in the constraint
    set at every step and ends with `|s_i| <= terminal_fraction * bound_i` (bounds: the model box).
    """
    if len(system.action_low) != 1:
        raise ValueError("the rollout reference set handles one input")
    if horizon < 1 or n_laws < 1 or not 0 < terminal_fraction < 1:
        raise ValueError(
            f"rollout reference: need horizon >= 1, n_laws >= 1, 0 < terminal_fraction < 1; got "
            f"{horizon}, {n_laws}, {terminal_fraction}"
        )
    params = dict(dataclasses.asdict(system.params).items())
    data = {
        "kind": "true-rollouts",
        "system": system.name,
        "params": params,
        "grid": dataclasses.asdict(grid),
        "horizon": int(horizon),
        "n_laws": int(n_laws),
        "push_steps": [int(p) for p in push_steps],
        "terminal_fraction": float(terminal_fraction),
        "seed": int(seed),
        "method": "rollouts",
        "v": 1,
    }

    def compute() -> ViabilityKernel:
        lo, hi = system.model_box
        bound = np.maximum(np.abs(np.asarray(lo, float)), np.abs(np.asarray(hi, float)))
        viable = rollout_viable(
            system.true_step_batch,
            grid.points(),
            backup_laws(system, n_laws, seed),
            float(system.action_low[0]),
            float(system.action_high[0]),
            system.in_constraints,
            horizon,
            push_steps,
            terminal_fraction * bound,
        )
        log.info("rollout reference: %.4f of the nodes viable", viable.mean())
        mask = viable.reshape(grid.shape)
        return ViabilityKernel(grid, mask, float(mask.sum() * grid.cell_volume), int(horizon), method="rollouts")

    return _cached(data, compute, grid, cache)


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
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]
