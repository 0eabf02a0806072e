"""Linear-quadratic control helpers: discrete-time LQR (Riccati) and a saturated linear state feedback.

For `x+ = A x + B u` and the stage cost `x' Q x + u' R u`, the infinite-horizon optimum is `u = -K x` with

    P = A' P A - A' P B (R + B' P B)^{-1} B' P A + Q,      K = (R + B' P B)^{-1} B' P A

(the discrete algebraic Riccati equation, solved by `scipy.linalg.solve_discrete_are`). A shared
utility: it imports nothing from sosrl.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from sosrl.grids import box_vertices


def dlqr(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time LQR: the gain K (m, n) of `u = -K x` and the Riccati solution P (n, n).

    Shapes: A (n, n), B (n, m), Q (n, n) symmetric PSD, R (m, m) symmetric PD. Raises ValueError on
    inconsistent shapes, a non-symmetric or indefinite weight, or when no stabilising solution exists
    (e.g. (A, B) not stabilisable).
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, Q, R))
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape != (n, m) or Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"dlqr: inconsistent shapes A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape}")
    for name, M in (("Q", Q), ("R", R)):
        if not np.allclose(M, M.T):
            raise ValueError(f"dlqr: {name} must be symmetric, got {M.tolist()}")
    if np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ValueError(f"dlqr: Q must be positive semidefinite, got {Q.tolist()}")
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ValueError(f"dlqr: R must be positive definite, got {R.tolist()}")
    try:
        P = linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"dlqr: no stabilising solution of the Riccati equation ({err})") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if np.max(np.abs(np.linalg.eigvals(A - B @ K))) >= 1.0:
        raise ValueError("dlqr: the Riccati solution does not stabilise (A, B)")
    return K, P


@dataclass(frozen=True)
class SaturatedLinearPolicy:
    """`u(x) = clip(u_ref - K (x - x_ref), low, high)`: linear state feedback inside an action box.

    Shapes: K (m, n), x_ref (n,), u_ref, low, high (m,). Calling it with a state (n,) returns (m,).
    """

    K: np.ndarray
    low: np.ndarray
    high: np.ndarray
    x_ref: np.ndarray | None = None
    u_ref: np.ndarray | None = None
    name: str = "saturated linear feedback"

    def __post_init__(self) -> None:
        K = np.atleast_2d(np.asarray(self.K, float))
        m, n = K.shape
        low, high = np.asarray(self.low, float).reshape(-1), np.asarray(self.high, float).reshape(-1)
        if low.shape != (m,) or high.shape != (m,) or np.any(low > high):
            raise ValueError(f"action box [{low.tolist()}, {high.tolist()}] does not fit a gain of shape {K.shape}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "x_ref", np.zeros(n) if self.x_ref is None else np.asarray(self.x_ref, float))
        object.__setattr__(self, "u_ref", np.zeros(m) if self.u_ref is None else np.asarray(self.u_ref, float))

    def __call__(self, state) -> np.ndarray:
        x = np.asarray(state, float).reshape(-1)
        return np.clip(self.u_ref - self.K @ (x - self.x_ref), self.low, self.high)


def robust_admissible_set(A_cl, C, E, w_bar, max_steps: int = 300, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """The maximal robust output-admissible set of `x+ = A_cl x + E w`, `|w_j| <= w_bar_j`, for `|C x| <= 1`.

    `O = {x : c_i A_cl^t x <= 1 - sum_{s<t} |c_i A_cl^s E| w_bar  for every row +-c_i of C and t = 0..T}`
    (Gilbert and Tan 1991; Kolmanovsky and Gilbert 1998): every trajectory from O under the linear law keeps
    `|C x| <= 1` for every disturbance sequence in the box, and O is robustly invariant (`x in O` implies
    `A_cl x + E w in O`). Rows implied by the ones kept (a linear program each) are dropped; the recursion
    stops when a whole step adds none (then the remaining horizon adds none either, A_cl being stable: the
    usual finite determinedness, checked up to `max_steps`).

    Returns `(H, b)` with `O = {x : H x <= b}`. ValueError when the tightening exhausts a constraint (no
    robust set for this disturbance) or no step adds nothing within `max_steps`.

    >>> H, b = robust_admissible_set(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), [0.25])
    >>> H.ravel().tolist(), b.tolist()   # |x| <= 1: then |0.5 x + w| <= 0.75 keeps it
    ([1.0, -1.0], [1.0, 1.0])
    >>> robust_admissible_set(np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), [0.5])  # 0.5 / 0.1 > 1
    Traceback (most recent call last):
    ValueError: robust_admissible_set: the disturbance bound exhausts a constraint (no robust set)
    """
    from scipy.optimize import linprog

    A_cl, C, E = (np.atleast_2d(np.asarray(M, float)) for M in (A_cl, C, E))
    n = A_cl.shape[0]
    w_bar = np.broadcast_to(np.asarray(w_bar, float), (E.shape[1],))
    if np.max(np.abs(np.linalg.eigvals(A_cl))) >= 1.0:
        raise ValueError("robust_admissible_set: A_cl is not stable")
    rows: list[np.ndarray] = []
    offs: list[float] = []
    M = np.eye(n)
    tight = np.zeros(len(C))
    for _ in range(max_steps):
        added = False
        for i, r in enumerate(C @ M):
            b = 1.0 - tight[i]
            if b <= 0.0:
                raise ValueError("robust_admissible_set: the disturbance bound exhausts a constraint (no robust set)")
            for h in (r, -r):
                if rows:
                    res = linprog(
                        -h, A_ub=np.array(rows), b_ub=np.array(offs), bounds=[(None, None)] * n, method="highs"
                    )
                    if res.status == 0 and -res.fun <= b + tol:
                        continue
                rows.append(h)
                offs.append(b)
                added = True
        if not added and len(rows) > 0:
            return np.array(rows), np.array(offs)
        tight += np.abs(C @ M @ E) @ w_bar
        M = A_cl @ M
    raise ValueError(f"robust_admissible_set: not finitely determined within {max_steps} steps")


def box_support(G, w_lo, w_hi) -> np.ndarray:
    """`max_{w in [w_lo, w_hi]} G w` row by row: (P,) for G (P, k), the box's support function.

    >>> box_support(np.array([[1.0, -2.0]]), [-1.0, 0.0], [1.0, 0.5]).tolist()
    [1.0]
    """
    G = np.atleast_2d(np.asarray(G, float))
    lo, hi = np.asarray(w_lo, float).reshape(-1), np.asarray(w_hi, float).reshape(-1)
    return np.maximum(G * lo[None, :], G * hi[None, :]).sum(axis=1)


def action_intervals(H, b, c, B, E, w_lo, w_hi, u_low: float, u_high: float) -> tuple[np.ndarray, np.ndarray]:
    """One input: the actions `u in [u_low, u_high]` with `H (c + B u + E w) <= b` for every `w` in the box.

    `c` (N, n) the affine parts at N states (or (n,)), `B` (n,) or (n, 1) the input column, `E` (n, k) the
    disturbance directions, `[w_lo, w_hi]` (k,) the box. Each row is one linear inequality in `u`, so the
    answer is exact: an interval `[lo_i, hi_i]` per state, empty where `lo_i > hi_i`. Returns (lo (N,), hi (N,)).

    >>> H, b = np.array([[1.0], [-1.0]]), np.array([1.0, 1.0])      # |x+| <= 1 for x+ = x + u + w
    >>> lo, hi = action_intervals(H, b, np.array([[0.5]]), [1.0], [[1.0]], [-0.25], [0.25], -1.0, 1.0)
    >>> float(lo[0]), float(hi[0])
    (-1.0, 0.25)
    """
    H = np.atleast_2d(np.asarray(H, float))
    C = np.atleast_2d(np.asarray(c, float))
    g = H @ np.asarray(B, float).reshape(-1)
    r = (
        np.asarray(b, float)[None, :]
        - box_support(H @ np.atleast_2d(np.asarray(E, float)), w_lo, w_hi)[None, :]
        - C @ H.T
    )
    lo = np.full(len(C), float(u_low))
    hi = np.full(len(C), float(u_high))
    pos, neg, zero = g > 0, g < 0, g == 0
    if pos.any():
        hi = np.minimum(hi, np.min(r[:, pos] / g[pos], axis=1))
    if neg.any():
        lo = np.maximum(lo, np.max(r[:, neg] / g[neg], axis=1))
    if zero.any():
        lo = np.where(np.any(r[:, zero] < 0, axis=1), np.inf, lo)
    return lo, hi


def hull_facets(V, decimals: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """`(H, b)` with `{x : H x <= b}` the convex hull of the points V (N, n): rows of unit norm, the triangulated
    pieces of one facet merged (equal after rounding to `decimals`; qhull)."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(np.asarray(V, float)).equations  # normal . x + offset <= 0 inside
    _, keep = np.unique(np.round(eq, decimals), axis=0, return_index=True)
    eq = eq[np.sort(keep)]
    return eq[:, :-1], -eq[:, -1]


#: radial programs per round of `RobustTubeSet.contains_many`'s inner and outer polytopes
TRIAGE_BATCH = 64
#: the inner polytope is the hull of the boundary points shrunk by this fraction (room for the programs' tolerance,
#: relative to the set's own size: no state units)
TRIAGE_SHRINK = 1e-4
#: rows within this of an outer half-plane, in the units of the program's constraint rows (ten times the solver's
#: feasibility tolerance), get their own program
TRIAGE_MARGIN = 1e-6
#: a dual `lam` gives a half-plane only when `max |lam' Gc| <= DUAL_CLEAN * max(1, max lam)`
DUAL_CLEAN = 1e-9


class RobustTubeSet:
    """The feasible set of a robust tube program (Chisci, Rossiter and Zappa 2001) for `x+ = A x + B u + E w`.

    With a stabilizing gain K, the inputs `u_t = -K x_t + c_t` (`c_t` free for `t < horizon`, 0 after) and
    the disturbance box `|w_j| <= w_bar_j`, the state is `x_t = z_t + e_t`: `z_t` the nominal prediction of
    `(x, c)` and `e_t = sum_{s<t} Phi^{t-1-s} E w_s`, `Phi = A - B K`. The constraints `|C_x x_t| <= 1` and
    `u_low <= u_t <= u_high` are imposed on `z_t` with every row tightened by the largest `e_t` can add (the
    sum of `|row Phi^s E| w_bar`), for `t = 0 .. horizon + tail`. A state is in the set when some `c` meets
    them all: one linear program (`plan`). The set is robustly positively invariant under the law
    `u = -K x + c_0(x)` (the plan shifted by one step, plus K's reaction to the disturbance met, is feasible
    at the successor), provided the tail is long enough for `Phi^tail` to have made the last rows redundant
    (`tail` steps of `c = 0`; the tightening is finitely determined for a stable Phi: `robust_admissible_set`).

    >>> T = RobustTubeSet([[2.0]], [[1.0]], [[1.0]], [0.1], K=[[2.0]], C_x=[[1.0]], u_low=-1, u_high=1,
    ...                   horizon=1, tail=3)
    >>> [T.contains([x]) for x in (0.69, 0.71)]   # |x| <= 3/4 - w_bar / 2 for this deadbeat gain
    [True, False]
    """

    def __init__(self, A, B, E, w_bar, K, C_x, u_low: float, u_high: float, horizon: int = 20, tail: int = 150):
        A, B, E = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, E))
        K, C_x = np.atleast_2d(np.asarray(K, float)), np.atleast_2d(np.asarray(C_x, float))
        n = A.shape[0]
        if B.shape != (n, 1) or K.shape != (1, n) or E.shape[0] != n or C_x.shape[1] != n:
            raise ValueError(
                f"RobustTubeSet: one input; got A {A.shape}, B {B.shape}, K {K.shape}, E {E.shape}, C_x {C_x.shape}"
            )
        if horizon < 1 or tail < 0:
            raise ValueError(f"RobustTubeSet: horizon must be >= 1 and tail >= 0, got {horizon}, {tail}")
        w_bar = np.broadcast_to(np.asarray(w_bar, float), (E.shape[1],))
        Phi = A - B @ K
        if np.max(np.abs(np.linalg.eigvals(Phi))) >= 1.0:
            raise ValueError("RobustTubeSet: A - B K is not stable")
        mid, half = 0.5 * (u_high + u_low), 0.5 * (u_high - u_low)
        if half <= 0:
            raise ValueError(f"RobustTubeSet: empty input box [{u_low}, {u_high}]")
        # rows: the state constraints and the input's, the input as (u - mid) / half = (-K x + c - mid) / half
        R = np.vstack([C_x, -K / half])
        self.A, self.B, self.E, self.K, self.horizon, self.u_low, self.u_high = A, B, E, K, horizon, u_low, u_high
        self.w_bar = w_bar.copy()
        Gx, Gc, g = [], [], []
        P = np.eye(n)
        tight = np.zeros(len(R))
        resp: list[np.ndarray] = []  # Phi^s B, the nominal response to c_{t-1-s}
        for t in range(horizon + tail + 1):
            Mc = np.zeros((len(R), horizon))
            for j in range(min(t, horizon)):
                Mc[:, j] = R @ resp[t - 1 - j]
            off = np.zeros(len(R))
            if t < horizon:
                Mc[-1, t] += 1.0 / half
            off[-1] = -mid / half
            if np.any(tight >= 1.0):
                raise ValueError("RobustTubeSet: the disturbance bound exhausts a constraint (empty set)")
            for sgn in (1.0, -1.0):
                Gx.append(sgn * (R @ P))
                Gc.append(sgn * Mc)
                g.append(1.0 - tight - sgn * off)
            tight = tight + np.abs(R @ P @ E) @ w_bar
            resp.append(P @ B[:, 0])
            P = Phi @ P
        self.Gx, self.Gc, self.g = np.vstack(Gx), np.vstack(Gc), np.concatenate(g)

    def plan(self, x) -> np.ndarray | None:
        """The free inputs `c` (horizon,) of a feasible plan from state x, or None when x is outside the set."""
        from scipy.optimize import linprog

        x = np.asarray(x, float).reshape(-1)
        res = linprog(
            np.zeros(self.horizon),
            A_ub=self.Gc,
            b_ub=self.g - self.Gx @ x,
            bounds=[(None, None)] * self.horizon,
            method="highs",
        )
        return res.x if res.status == 0 else None

    def contains(self, x) -> bool:
        """Whether x is in the set (a feasible plan exists)."""
        return self.plan(x) is not None

    def contains_many(self, X, batch: int = TRIAGE_BATCH, seed: int = 0) -> np.ndarray:
        """`contains` at each row of X (N, n), with a linear program only where a polytope inside the set and one
        around it leave the answer open.

        Both grow from radial programs (`radial_points` with their duals), `batch` at a time: seeded random
        directions first, then the directions of rows still open. The set is convex and holds the origin, so the
        hull of its boundary points shrunk by `TRIAGE_SHRINK` lies inside it, and each program's dual `lam`
        (`lam' Gc = 0`, `lam >= 0`) gives a supporting half-plane `lam' Gx x <= lam' g` (kept only when
        `|lam' Gc|` is at rounding level; scaled by `sum(lam)` into the rows' units). Rows inside the first are
        inside, rows outside the second by `TRIAGE_MARGIN` are outside; when a round decides fewer than `batch` rows, the rest get their own
        program. When the origin is outside the set every row gets its own program."""
        X = np.atleast_2d(np.asarray(X, float))
        n = X.shape[1]
        out, todo = np.zeros(len(X), bool), np.ones(len(X), bool)
        if len(X) > 2 * batch and self.contains(np.zeros(n)):
            rng = np.random.default_rng(seed)
            D = rng.standard_normal((int(batch), n))
            points, normals, offsets = np.empty((0, n)), np.empty((0, n)), np.empty(0)
            while True:
                P, nr, of = self._radial(D, duals=True)
                points, normals, offsets = np.vstack([points, P]), np.vstack([normals, nr]), np.r_[offsets, of]
                inner, outer = _triage(X[todo], points, normals, offsets)
                idx = np.flatnonzero(todo)
                out[idx[inner]] = True
                todo[idx[inner | outer]] = False
                open_rows = np.flatnonzero(todo & np.any(X != 0.0, axis=1))
                if int(np.sum(inner | outer)) < batch or len(open_rows) <= batch:
                    break
                D = X[rng.choice(open_rows, int(batch), replace=False)]
        out[todo] = [self.contains(x) for x in X[todo]]
        return out

    def action(self, x) -> float | None:
        """The tube law's input at x, `-K x + c_0(x)` clipped to the input box (None outside the set)."""
        c = self.plan(x)
        if c is None:
            return None
        return float(np.clip(-(self.K @ np.asarray(x, float).reshape(-1))[0] + c[0], self.u_low, self.u_high))

    def radial_points(self, directions) -> np.ndarray:
        """The boundary point `t d` of the set along each direction d (rows of (D, n), from the origin, which must
        be inside): one linear program each, `max t` over `(t, c)`. Returns (D, n)."""
        return self._radial(directions)[0]

    def _radial(self, directions, duals: bool = False):
        """`radial_points`, and with `duals` the supporting half-planes `normals x <= offsets` of the clean duals."""
        from scipy.optimize import linprog

        D = np.atleast_2d(np.asarray(directions, float))
        out = np.empty_like(D)
        normals, offsets = [], []
        A_ub = np.hstack([np.zeros((len(self.g), 1)), self.Gc])
        for i, d in enumerate(D):
            A_ub[:, 0] = self.Gx @ d
            res = linprog(
                np.r_[-1.0, np.zeros(self.horizon)],
                A_ub=A_ub,
                b_ub=self.g,
                bounds=[(0, None)] + [(None, None)] * self.horizon,
                method="highs",
            )
            if res.status != 0:
                raise ValueError(f"RobustTubeSet.radial_points: the origin is not inside the set ({res.message})")
            out[i] = res.x[0] * d
            if duals:
                lam = np.maximum(-np.asarray(res.ineqlin.marginals, float), 0.0)
                total = float(lam.sum())
                if total > 0 and np.max(np.abs(lam @ self.Gc)) <= DUAL_CLEAN * max(1.0, float(np.max(lam))):
                    normals.append(lam @ self.Gx / total)  # a convex combination of the rows: their units
                    offsets.append(float(lam @ self.g) / total)
        if not duals:
            return out, None, None
        return out, np.reshape(normals, (-1, D.shape[1])), np.asarray(offsets, float)


def _triage(X, points, normals, offsets) -> tuple[np.ndarray, np.ndarray]:
    """(inside, outside) flags of the rows of X: inside the hull of `points` shrunk by `TRIAGE_SHRINK`, outside a
    half-plane `normals x <= offsets` by `TRIAGE_MARGIN` (`RobustTubeSet.contains_many`)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        eq = ConvexHull((1.0 - TRIAGE_SHRINK) * points).equations
        inner = np.all(X @ eq[:, :-1].T + eq[:, -1] <= 0.0, axis=1)
    except QhullError:  # the boundary points span less than the space: no inner polytope yet
        inner = np.zeros(len(X), bool)
    outer = np.any(X @ normals.T - offsets > TRIAGE_MARGIN, axis=1)
    return inner, outer & ~inner


#: successors at most this far outside the hull (unit facet normals) count as inside: a round that adds none
#: cannot certify more, and the closure gives up
CLOSED_TOL = 1e-12


def invariant_hull(
    A, B, E, w_lo, w_hi, tube: RobustTubeSet, directions, inflate: float = 1e-4, max_rounds: int = 40, progress=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """An explicit robust control-invariant polytope inside a tube set: the convex hull of points closed under
    the tube law.

    Start from the tube set's boundary points along `directions` (`RobustTubeSet.radial_points`). A hull is
    robustly control invariant for `x+ = A x + B u + E w`, `w` in the box `[w_lo, w_hi]`, when every vertex
    has an action (`action_intervals`: exact, one input) whose successors at the box's corners lie in it;
    then a convex combination of the vertices' actions serves every point of the hull (linear model). While
    some vertex has none, its successors under the tube law (which lie in the tube set: it is robustly
    invariant) are added as points, for the box widened by `inflate` on each side (room for rounding in the
    hull's facets); the closure stops as soon as every vertex is certified for the box itself (exact intervals,
    no tolerance), and gives up when a round's successors all lie in the hull already (up to `CLOSED_TOL`) or
    after `max_rounds`. `tube` must be built for at least the widened box.

    Returns `(V, H, b, rounds)`: the vertices, the facets `{H x <= b}` (unit rows) and the rounds taken.
    ValueError when a vertex has no certified action for `[w_lo, w_hi]` after the closure.
    """
    from scipy.spatial import ConvexHull

    A, E = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(E, float))
    Bv = np.asarray(B, float).reshape(-1)
    lo, hi = np.asarray(w_lo, float).reshape(-1), np.asarray(w_hi, float).reshape(-1)
    lo_i, hi_i = lo - inflate, hi + inflate
    if np.any(np.maximum(-lo_i, hi_i) > tube.w_bar + 1e-15):
        raise ValueError(
            f"invariant_hull: the tube set is built for |w| <= {tube.w_bar.tolist()}, less than the box "
            f"[{lo.tolist()}, {hi.tolist()}] widened by {inflate}"
        )
    corners = box_vertices(lo_i, hi_i)
    P = tube.radial_points(directions)
    V = P[np.sort(ConvexHull(P).vertices)]
    laws: dict[bytes, float | None] = {}  # the tube law at the vertices met so far
    for rounds in range(1, max_rounds + 1):
        H, b = hull_facets(V)
        a_lo, a_hi = action_intervals(H, b, V @ A.T, Bv, E, lo, hi, tube.u_low, tube.u_high)
        n_fail = int(np.sum(a_lo > a_hi))
        if progress is not None:
            progress(rounds, len(V), len(H), n_fail)
        if n_fail == 0:
            return V, H, b, rounds
        i_lo, i_hi = action_intervals(H, b, V @ A.T, Bv, E, lo_i, hi_i, tube.u_low, tube.u_high)
        new: list[np.ndarray] = []
        for i in np.where(i_lo > i_hi)[0]:
            key = V[i].tobytes()  # a vertex kept from an earlier round: its program's answer again
            if key not in laws:
                u = tube.action(V[i])
                if u is None:  # on the tube set's boundary up to rounding
                    u = tube.action(V[i] * (1.0 - 1e-9))
                laws[key] = u
            u = laws[key]
            if u is not None:
                new.extend(A @ V[i] + Bv * u + E @ w for w in corners)
        if not new or float(np.max(np.asarray(new) @ H.T - b[None, :])) <= CLOSED_TOL:
            break  # every successor already in the hull (up to rounding): no round can certify more
        allV = np.vstack([V, new])
        V = allV[np.sort(ConvexHull(allV).vertices)]
    raise ValueError(f"invariant_hull: {n_fail} of {len(V)} vertices have no certified action after {rounds} rounds")
