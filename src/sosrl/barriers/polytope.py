"""A polytope certified robustly control invariant for a learned model of a one-input system.

## The linear abstraction of the learned model
The learned model's mean (the nominal model with the GPs' polynomial means folded in, `LearnedModel.step_model`)
is `f(s, a) = c(s) + B(s) a`; its step is `s+ = f(s, a) + E r`, `r` in the interval box `W(s)`. With
`A = dc/ds (0)` and `B0 = B(0)` (central differences at the origin), every step of the model is

    s+ = A s + B0 a + E w,    w = rho(s, a) + r,

where `rho` is the linearization's remainder, which lies along the uncertainty directions E (the velocity rows
carry it; the position rows follow from them), so `E rho = f(s, a) - A s - B0 a` is solved for `rho` and the
fit's residual checked. `rho` is affine in `a`, so its extremes over the action box are at the box's ends.
Over a set C the disturbance box is `D = [min (rho + lo), max (rho + hi)]` taken over the nodes of a grid of
the constraint box that lie in C or within one cell of one (`sosrl.barriers.manager.dilate`: the same
convention as the SOS filter's bound over C). A polytope robustly control invariant for the linear system
with D is then control invariant for the learned model on C, for every disturbance its interval allows.

## The set
1. A fixed point over D: `D_0` = the bound over the start box's nodes; the tube set `S(D_j)`
   (`sosrl.control.RobustTubeSet`: an LQR gain of `(A, B0)`, inputs free for `horizon` steps) and the bound
   `D_{j+1}` over its nodes; accepted when `D_{j+1}` lies in `D_j`, else `D_j` grows to hold both. No fixed
   point within `max_iters` (the interval over the larger set is too wide): ValueError with the history.
2. An explicit polytope inside `S(D)`: the convex hull of its boundary points along `n_directions` seeded
   random directions, closed under the tube law (`sosrl.control.invariant_hull`), every vertex with an exact
   certified action for D. Its facets are a barrier of degree 1 (one plane each).
3. The bound over the hull's own nodes is checked to lie in D (the hull is inside S, so it does).

The certified backup law at a state `s` of the polytope: the LQR action clipped to the certified interval
`{a : A s + B0 a + E w in P for every w in D}` (`action_intervals`: exact, nonempty on P by convexity).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.manager import dilate
from sosrl.control import RobustTubeSet, action_intervals, dlqr, invariant_hull
from sosrl.grids import box_grid
from sosrl.polynomial import halfplanes

log = logging.getLogger(__name__)

#: relative residual above which the linearization's remainder is not along the uncertainty directions
SPAN_TOL = 1e-8


@dataclass
class LinearAbstraction:
    """`s+ = A s + B a + E w` with per-node bounds of `w` (the remainder plus the model's interval)."""

    A: np.ndarray
    B: np.ndarray  # (n,), one input
    E: np.ndarray
    nodes: np.ndarray  # (N, n), C order on a grid of `shape`
    shape: tuple[int, ...]
    w_lo: np.ndarray  # (N, k)
    w_hi: np.ndarray  # (N, k)

    def bound(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The disturbance box over the nodes of `mask` (flat, (N,)) and their one-cell dilation."""
        m = dilate(mask, self.shape)
        if not m.any():
            raise ValueError("LinearAbstraction.bound: no node in the set")
        return self.w_lo[m].min(axis=0), self.w_hi[m].max(axis=0)


def model_steps(model, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The learned model's step at many states (N, n) at once: `(c (N, n), B (N, n, m), lo (N, k), hi (N, k))`,
    `s+ = c + B a + E w`, `w in [lo, hi]` (each direction's mean folded into c and B, as `LearnedModel.step_model`;
    the GP interval by `LearnedModel.interval_arrays`)."""
    system = model.system
    S = np.atleast_2d(np.asarray(states, float))
    n, m = system.state_dim, system.action_dim
    E = np.asarray(system.uncertainty_directions, float).reshape(n, -1)
    c, B = np.empty((len(S), n)), np.empty((len(S), n, m))
    for i, s in enumerate(S):
        c[i], B[i] = (np.asarray(v, float).reshape(shape) for v, shape in zip(system.nominal_affine(s), (n, (n, m))))
    m0, m1, half, _ = model.interval_arrays(S)
    c = c + m0 @ E.T
    B = B + np.einsum("nk,Nkm->Nnm", E, m1.reshape(len(S), E.shape[1], m))
    return c, B, -half, half


def linear_abstraction(
    model, grid_shape=(9, 9, 9, 9), eps: float = 1e-5, linearization=None, box_scale: float = 1.0
) -> LinearAbstraction:
    """The learned model's linearization at the origin and the bounds of its remainder plus interval at the nodes
    of a `grid_shape` grid of the system's constraint box (`model_box`). One input only.

    `linearization` `(A, B)`: the remainder about that linear system instead (e.g. the one a set was certified
    for: is the refitted model's remainder about it still inside the set's bound?). `box_scale`: the grid spans the
    model box scaled by it about its centre (a set inside that box gets cells of its own size)."""
    system = model.system
    if system.action_dim != 1:
        raise ValueError(f"linear_abstraction handles one input; {system.name!r} has {system.action_dim}")
    n = system.state_dim
    shape = tuple(int(k) for k in grid_shape)
    if len(shape) != n or min(shape) < 2:
        raise ValueError(f"grid_shape needs {n} node counts >= 2, got {grid_shape}")
    if linearization is None:
        probe = np.vstack([np.zeros(n), eps * np.eye(n), -eps * np.eye(n)])
        c, Bs, _, _ = model_steps(model, probe)
        B0 = Bs[0, :, 0]
        A = ((c[1 : n + 1] - c[n + 1 :]) / (2 * eps)).T
    else:
        A, B0 = (np.asarray(v, float) for v in linearization)
        A, B0 = A.reshape(n, n), B0.reshape(n)
    lo_box, hi_box = (np.asarray(v, float) for v in system.model_box)
    mid, half = 0.5 * (lo_box + hi_box), 0.5 * (hi_box - lo_box) * float(box_scale)
    nodes = box_grid(mid - half, mid + half, shape)
    E = np.asarray(system.uncertainty_directions, float).reshape(n, -1)
    pinv = np.linalg.pinv(E)
    a_lo, a_hi = float(system.action_low[0]), float(system.action_high[0])
    c, Bs, lo, hi = model_steps(model, nodes)
    r0, r1 = c - nodes @ A.T, Bs[:, :, 0] - B0[None, :]
    v0, v1 = r0 @ pinv.T, r1 @ pinv.T
    scale = np.maximum(1.0, np.maximum(np.abs(r0).max(axis=1), np.abs(r1).max(axis=1)))
    off = np.maximum(np.abs(v0 @ E.T - r0).max(axis=1), np.abs(v1 @ E.T - r1).max(axis=1)) > SPAN_TOL * scale
    if off.any():
        s = nodes[int(np.argmax(off))]
        raise ValueError(f"linear_abstraction: the remainder at {s.tolist()} is not along the uncertainty directions")
    ends_lo, ends_hi = v0 + v1 * a_lo, v0 + v1 * a_hi
    w_lo = np.minimum(ends_lo, ends_hi) + lo
    w_hi = np.maximum(ends_lo, ends_hi) + hi
    return LinearAbstraction(A, B0, E, nodes, shape, w_lo, w_hi)


@dataclass
class CertifiedPolytope:
    """`P = {s : H s <= b}`, robustly control invariant for `s+ = A s + B a + E w`, `w in [w_lo, w_hi]`."""

    H: np.ndarray
    b: np.ndarray
    vertices: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    w_lo: np.ndarray
    w_hi: np.ndarray
    K: np.ndarray
    u_low: float
    u_high: float
    history: list = field(default_factory=list)
    seconds: float = 0.0

    @classmethod
    def from_planes(cls, barrier: PolynomialBarrier, system) -> CertifiedPolytope:
        """The set of the planes manager (`sosrl.barriers.planes_manager`: its barrier's metadata `H`, `b`, `A`, `B`,
        `K`, `w_bar`) as a certified polytope, vertices included; its backup law is the set's own LQR law (inside
        the certified interval: the set is invariant under it)."""
        from scipy.spatial import HalfspaceIntersection

        meta = barrier.metadata
        missing = sorted({"H", "b", "A", "B", "K", "w_bar"} - set(meta))
        if missing:
            raise ValueError(f"barrier {barrier.name!r} is not a planes-manager set: its metadata lacks {missing}")
        H, b = np.array(meta["H"], float), np.array(meta["b"], float)
        w_bar = np.array(meta["w_bar"], float)
        V = HalfspaceIntersection(np.c_[H, -b], chebyshev_centre(H, b)).intersections
        E = np.asarray(system.uncertainty_directions, float).reshape(system.state_dim, -1)
        u_low, u_high = float(system.action_low[0]), float(system.action_high[0])
        K, A, B = np.array(meta["K"], float), np.array(meta["A"], float), np.array(meta["B"], float)
        # a tube polytope's bound is the box it was certified for; an LQR set's the symmetric w_bar
        w_lo, w_hi = np.array(meta.get("w_lo", -w_bar), float), np.array(meta.get("w_hi", w_bar), float)
        return cls(H, b, V, A, B, E, w_lo, w_hi, K, u_low, u_high)

    def contains(self, states, tol: float = 0.0) -> np.ndarray:
        """Membership (N,) of states (N, n)."""
        S = np.atleast_2d(np.asarray(states, float))
        out = np.empty(len(S), bool)
        for i in range(0, len(S), 4096):  # chunks: a hull has thousands of facets
            out[i : i + 4096] = np.all(S[i : i + 4096] @ self.H.T <= self.b[None, :] + tol, axis=1)
        return out

    def action_intervals(self, states) -> tuple[np.ndarray, np.ndarray]:
        """The certified actions at states (N, n): `[lo, hi]` each (empty where lo > hi, i.e. outside P)."""
        S = np.atleast_2d(np.asarray(states, float))
        return action_intervals(
            self.H, self.b, S @ self.A.T, self.B, self.E, self.w_lo, self.w_hi, self.u_low, self.u_high
        )

    def backup_action(self, states) -> np.ndarray:
        """The certified backup law: the LQR action `-K s` clipped to the certified interval, (N,)."""
        S = np.atleast_2d(np.asarray(states, float))
        lo, hi = self.action_intervals(S)
        return np.clip(-(S @ self.K.T)[:, 0], lo, np.maximum(lo, hi))

    def barrier(self, state_names, name: str = "certified-polytope") -> PolynomialBarrier:
        """The polytope as a barrier of degree 1 (`b_i - H_i s >= 0`, one polynomial per facet, rate 1), to save
        as barrier.json. A hull of thousands of facets is more than one per-step SOS program takes
        (`sosrl.sos.template.MAX_DENSE_BYTES`): the filter refuses it by name."""
        note = (
            f"robustly control invariant for the learned model's linear abstraction, w in {self.w_lo.tolist()} .. "
            f"{self.w_hi.tolist()} over the set (sosrl.barriers.polytope)"
        )
        return PolynomialBarrier(
            tuple(halfplanes(self.H, self.b, state_names)),
            1.0,
            name,
            {"note": note, "w_lo": self.w_lo.tolist(), "w_hi": self.w_hi.tolist()},
        )


def certified_polytope(
    model,
    grid_shape=(9, 9, 9, 9),
    q_diag=None,
    r: float = 0.3,
    horizon: int = 20,
    tail: int = 150,
    n_directions: int = 1500,
    inflate: float = 1e-4,
    max_iters: int = 5,
    seed: int = 0,
    box_scale: float = 1.0,
    progress=None,
    headroom: float = 0.0,
) -> CertifiedPolytope:
    """The certified polytope of the module docstring for a learned model (`LearnedModel`, one input).

    `box_scale` in (0, 1] builds it inside the constraint box scaled by that factor (a smaller set whose bound
    comes from nearer the data). `headroom` >= 0 certifies it for the fixed point's bound widened by that fraction
    of its half-width on each side (the tube set rebuilt for the wider box, whose own bound must lie in it), so
    that a refit which moves the bound less than that keeps the certificate."""
    if not 0.0 < box_scale <= 1.0:
        raise ValueError(f"certified_polytope: box_scale must be in (0, 1], got {box_scale}")
    if not 0.0 <= headroom <= 10.0:
        raise ValueError(f"certified_polytope: headroom must be in [0, 10], got {headroom}")
    t0 = time.perf_counter()
    system = model.system
    n = system.state_dim
    lin = linear_abstraction(model, grid_shape)
    K, _ = dlqr(
        lin.A,
        lin.B.reshape(n, 1),
        np.diag(np.ones(n) if q_diag is None else np.asarray(q_diag, float)),
        np.array([[float(r)]]),
    )
    Cx = constraint_box(system) / float(box_scale)
    u_low, u_high = float(system.action_low[0]), float(system.action_high[0])
    start_lo, start_hi = (np.asarray(v, float) for v in system.start_box)
    w_lo, w_hi = lin.bound(np.all((lin.nodes >= start_lo) & (lin.nodes <= start_hi), axis=1))
    history: list = []

    def tube_set(w_bar):
        return RobustTubeSet(lin.A, lin.B.reshape(n, 1), lin.E, w_bar, K, Cx, u_low, u_high, horizon, tail)

    tube, w_lo, w_hi = _bound_fixed_point(lin, tube_set, w_lo, w_hi, inflate, max_iters, history, progress)
    if headroom > 0:
        half = 0.5 * (w_hi - w_lo)
        w_lo, w_hi = w_lo - headroom * half, w_hi + headroom * half
        tube, w_lo, w_hi = _bound_fixed_point(lin, tube_set, w_lo, w_hi, inflate, 1, history, progress)
    rng = np.random.default_rng(seed)
    lim = np.maximum(np.abs(lin.nodes).max(axis=0), 1e-12)
    D = rng.standard_normal((int(n_directions), n))
    D = D / np.linalg.norm(D, axis=1)[:, None] * (box_scale * lim)[None, :]
    V, H, b, rounds = invariant_hull(
        lin.A,
        lin.B,
        lin.E,
        w_lo,
        w_hi,
        tube,
        D,
        inflate=inflate,
        progress=None
        if progress is None
        else (lambda k, nv, nf, nb: progress({"round": k, "vertices": nv, "facets": nf, "failing": nb})),
    )
    out = CertifiedPolytope(H, b, V, lin.A, lin.B, lin.E, w_lo, w_hi, K, u_low, u_high, history)
    history.append({"hull_rounds": rounds, **_hull_bound(out, lin)})
    out.seconds = time.perf_counter() - t0
    return out


def polytope_volume(H: np.ndarray, b: np.ndarray) -> float:
    """The volume of the bounded polytope `{s : H s <= b}` with an interior point (its vertices by a halfspace
    intersection about the Chebyshev centre, then their convex hull). ValueError when it has no interior, or when
    qhull fails on the vertices even with joggled input.

    Many nearly coincident vertices (planes that meet at almost one point) can make qhull's merging fail with a
    topology error; the hull is then taken with joggled input (qhull's `QJ`: each point moved by about 1e-11 of
    the set's size, the volume off by as little), and the retry is logged.

    >>> H = np.vstack([np.eye(2), -np.eye(2)])
    >>> round(polytope_volume(H, np.array([1.0, 2.0, 1.0, 2.0])), 12)   # [-1, 1] x [-2, 2]
    8.0
    """
    from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

    H, b = np.asarray(H, float), np.asarray(b, float)
    try:
        points = HalfspaceIntersection(np.c_[H, -b], chebyshev_centre(H, b)).intersections
    except QhullError as err:
        raise ValueError(f"polytope_volume: the halfspace intersection failed: {_first_line(err)}") from None
    try:
        return float(ConvexHull(points).volume)
    except QhullError as err:
        log.info(
            "polytope_volume: qhull failed on %d vertices (%s); retrying with joggled input",
            len(points),
            _first_line(err),
        )
    try:
        return float(ConvexHull(points, qhull_options="QJ").volume)
    except QhullError as err:
        raise ValueError(f"polytope_volume: qhull failed on {len(points)} vertices: {_first_line(err)}") from None


def _first_line(err: Exception) -> str:
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


def chebyshev_centre(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The centre of the largest ball in `{s : H s <= b}` (a linear program); ValueError when the polytope has no
    interior or is unbounded."""
    from scipy.optimize import linprog

    H, b = np.asarray(H, float), np.asarray(b, float)
    norms = np.linalg.norm(H, axis=1)
    n = H.shape[1]
    res = linprog(
        np.r_[np.zeros(n), -1.0], A_ub=np.c_[H, norms], b_ub=b, bounds=[(None, None)] * n + [(0, None)], method="highs"
    )
    if res.status != 0 or res.x[-1] <= 1e-12:
        raise ValueError("the polytope has no interior (or is unbounded)")
    return res.x[:n]


def constraint_box(system) -> np.ndarray:
    """The rows `C` (n, n) of the symmetric constraint box `|C x| <= 1` (the system's QP half-planes)."""
    Cx = np.asarray(system.default_qp_halfplanes(), float)
    Cx = Cx[: len(Cx) // 2] if np.allclose(Cx[len(Cx) // 2 :], -Cx[: len(Cx) // 2]) else None
    if Cx is None:
        raise ValueError(f"certified_polytope: {system.name!r}'s constraint half-planes are not a symmetric box")
    return Cx


def _bound_fixed_point(lin: LinearAbstraction, tube_set, w_lo, w_hi, inflate: float, max_iters: int, history, progress):
    """Step 1 of the module docstring: `(tube, w_lo, w_hi)` with the bound over the tube set's nodes inside
    `[w_lo, w_hi]`; the bound grows to hold both when it is not. ValueError without a fixed point."""
    for it in range(1, max_iters + 1):
        w_bar = np.maximum(-w_lo, w_hi) + inflate
        try:
            tube = tube_set(w_bar)
        except ValueError as err:
            history.append({"w_lo": w_lo.tolist(), "w_hi": w_hi.tolist(), "error": str(err)})
            raise ValueError(
                f"certified_polytope: no tube set for the bound {w_lo.tolist()} .. {w_hi.tolist()} "
                f"(iteration {it}): {err}"
            ) from None
        inside = tube.contains_many(lin.nodes)
        if not inside.any():
            raise ValueError(f"certified_polytope: the tube set holds no grid node (bound {w_bar.tolist()})")
        n_lo, n_hi = lin.bound(inside)
        history.append(
            {
                "iteration": it,
                "w_lo": w_lo.tolist(),
                "w_hi": w_hi.tolist(),
                "nodes_in": int(inside.sum()),
                "bound_lo": n_lo.tolist(),
                "bound_hi": n_hi.tolist(),
            }
        )
        if progress is not None:
            progress(history[-1])
        if np.all(n_lo >= w_lo) and np.all(n_hi <= w_hi):
            return tube, w_lo, w_hi
        w_lo, w_hi = np.minimum(w_lo, n_lo), np.maximum(w_hi, n_hi)
    raise ValueError(
        f"certified_polytope: no fixed point of the bound within {max_iters} iterations (last: {history[-1]})"
    )


def _hull_bound(out: CertifiedPolytope, lin: LinearAbstraction) -> dict:
    """Step 3: the bound over the hull's own nodes, which must lie in the certified box (ValueError otherwise)."""
    inside = out.contains(lin.nodes)
    h_lo, h_hi = lin.bound(inside)
    if np.any(h_lo < out.w_lo) or np.any(h_hi > out.w_hi):
        raise ValueError(
            f"certified_polytope: the bound over the hull {h_lo.tolist()} .. {h_hi.tolist()} leaves "
            f"the certified box {out.w_lo.tolist()} .. {out.w_hi.tolist()}"
        )
    return {
        "vertices": len(out.vertices),
        "facets": len(out.H),
        "hull_bound_lo": h_lo.tolist(),
        "hull_bound_hi": h_hi.tolist(),
    }
