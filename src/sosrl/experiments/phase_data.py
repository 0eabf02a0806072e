"""The phase portrait's data: everything `sosrl.plots.phase.plot_phase` draws, computed on its grid.

In the system's phase plane (`system.phase_projection`; for more than two states the slice through the origin of
the other coordinates): the viability kernel of the true plant (projected onto the plane), the certified sets
`C = {h_i >= 0}`, the QP filter's polytope `H s <= b` (the system's half-planes and offsets, Cheng et al.), the
system's reference sets (`phase_projection.overlays`, e.g. the published code's ellipse), the constraint set, and
trajectories of the true plant under the barrier's backup controller from states on C. Saved as `phase.npz`
(`sosrl.formats.figures.PhaseData`).
"""

from __future__ import annotations

import numpy as np

from sosrl.barriers.check import backup_action
from sosrl.formats.figures import PhaseData
from sosrl.systems.base import NotAvailable

#: grid nodes of the plane along its horizontal and vertical axes
GRID = (501, 801)


def backup_trajectories(barrier, system, starts: np.ndarray, n_steps: int = 60) -> list[np.ndarray]:
    """True-plant rollouts under `kappa(s)` (clipped to the action box) from each start (N, n)."""
    out = []
    for s0 in np.atleast_2d(starts):
        s, path = np.asarray(s0, float), [np.asarray(s0, float)]
        for _ in range(n_steps):
            a = backup_action(barrier, s[None])
            a = np.zeros(system.action_dim) if a is None else np.atleast_1d(float(a[0]))
            s = system.true_step(s, a)
            path.append(s)
        out.append(np.array(path))
    return out


def boundary_starts(barrier, system, n: int = 8, shrink: float = 0.98) -> np.ndarray:
    """States just inside C along rays from the origin in the phase plane (n directions)."""
    proj = system.phase_projection
    i, j = proj.axes
    (x0, x1), (y0, y1) = proj.limits
    starts = []
    for ang in np.linspace(0, 2 * np.pi, n, endpoint=False):
        d = np.zeros(system.state_dim)
        d[i], d[j] = max(abs(x0), abs(x1)) * np.cos(ang), max(abs(y0), abs(y1)) * np.sin(ang)
        r = np.linspace(0, 1, 400)[:, None] * d[None]
        inside = barrier.value(r) >= 0
        k = int(np.argmin(inside)) - 1 if not inside.all() else len(r) - 1
        if k > 0:
            starts.append(shrink * r[k])
    return np.array(starts).reshape(-1, system.state_dim)


def _kernel_plane(kernel, system) -> dict:
    """The kernel's plane (projected along the other coordinates), its axes and legend label."""
    ia, ja = system.phase_projection.axes
    mask = kernel.mask
    other = tuple(k for k in range(mask.ndim) if k not in (ia, ja))
    plane = mask.any(axis=other) if other else mask
    if ia > ja:
        plane = plane.T
    what = "viability kernel" + (" (projection)" if other else "")
    size = "area" if mask.ndim == 2 else "volume"
    return {
        "kernel": plane,
        "kernel_x": kernel.axis(ia),
        "kernel_y": kernel.axis(ja),
        "kernel_label": f"{what} ({size} {kernel.area:.1f})",
    }


def _vertical_limits(plane: dict | None, system) -> tuple[float, float]:
    """The plane's vertical limits: the projection's, or 1.1x the kernel's extent when a kernel is drawn."""
    (ylo, yhi) = system.phase_projection.limits[1]
    if plane is not None:
        ys = plane["kernel_y"]
        rows = np.flatnonzero(plane["kernel"].any(axis=0))
        if len(rows):
            ext = 1.1 * max(abs(ys[rows[0]]), abs(ys[rows[-1]]))
            ylo, yhi = -ext, ext
    return ylo, yhi


def _qp_surface(system, X: np.ndarray, shape) -> np.ndarray | None:
    """min_i (b_i - H_i s) of the QP filter's polytope on the grid, None when the system has none."""
    try:
        H, b0 = system.default_qp_halfplanes(), system.default_qp_offsets()
    except NotAvailable:
        return None
    return np.min(b0[None, :] - X @ H.T, axis=1).reshape(shape)


def phase_data(
    system,
    kernel=None,
    barriers: list | None = None,
    labels: list[str] | None = None,
    overlays: list | None = None,
    trajectories: bool = True,
    title: str = "",
) -> PhaseData:
    """The phase portrait's data. `kernel`: the true plant's ViabilityKernel (None: not drawn); `barriers`:
    certified PolynomialBarriers (one curve each, labelled by `labels`, default their names, with their certified
    area); `overlays`: (label, PolynomialBarrier) reference sets; `trajectories`: rollouts of the last barrier's
    backup controller (when it stores one) from states just inside its set."""
    proj = system.phase_projection
    ia, ja = proj.axes
    barriers = barriers or []
    labels = labels or [b.name for b in barriers]
    plane = _kernel_plane(kernel, system) if kernel is not None else None
    (xlo, xhi), (ylo, yhi) = proj.limits[0], _vertical_limits(plane, system)
    xg = np.linspace(xlo, xhi, GRID[0])
    yg = np.linspace(ylo, yhi, GRID[1])
    T, W = np.meshgrid(xg, yg)
    X = np.zeros((T.size, system.state_dim))
    X[:, ia], X[:, ja] = T.ravel(), W.ravel()
    curves = []
    for b, lab in zip(barriers, labels):
        area = b.metadata.get("area_certified")
        curves.append((lab + (f" (area {area:.1f})" if area else ""), b.value(X).reshape(T.shape)))
    paths = None
    if trajectories and barriers and barriers[-1].metadata.get("backup_controller"):
        b = barriers[-1]
        rollouts = backup_trajectories(b, system, boundary_starts(b, system, 10))
        paths = np.array([p[:, [ia, ja]] for p in rollouts]) if rollouts else np.empty((0, 0, 2))
    return PhaseData(
        title=title or f"Safe sets of the {system.name}",
        labels=tuple(proj.labels),
        x=xg,
        y=yg,
        barriers=tuple(curves),
        overlays=tuple((lab, b.value(X).reshape(T.shape)) for lab, b in overlays or []),
        constraints=tuple(c(X).reshape(T.shape) for c in system.constraints),
        qp=_qp_surface(system, X, T.shape),
        trajectories=paths,
        **(plane or {}),
    )
