"""Phase portrait of a system's safe sets: viability kernel, certified C, the QP polytope, reference sets.

Draws in the system's phase plane (`system.phase_projection`; for more than two states, the slice through
the origin of the other coordinates): the viability kernel of the true plant (filled; projected onto the
plane), the certified sets `C = {h_i >= 0}` (thick contours), the QP filter's polytope `H s <= b` (the system's half-planes and offsets)
(Cheng et al.), the system's reference sets (`phase_projection.overlays`, e.g. the published code's
ellipse), and trajectories of the true plant under the barrier's backup controller from states on C.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sosrl.barriers.check import backup_action
from sosrl.systems.base import NotAvailable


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


def plot_phase(
    path: str | Path,
    system,
    kernel=None,
    barriers: list | None = None,
    labels: list[str] | None = None,
    overlays: list | None = None,
    trajectories: bool = True,
    title: str = "",
):
    """Write the phase portrait to `path` (PNG). `barriers`: certified PolynomialBarriers (one contour each);
    `overlays`: (label, PolynomialBarrier) reference sets drawn dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    proj = system.phase_projection
    ia, ja = proj.axes
    barriers = barriers or []
    labels = labels or [b.name for b in barriers]
    fig, ax = plt.subplots(figsize=(7.5, 6.0), dpi=130)
    handles = []
    (xlo, xhi), (ylo, yhi) = proj.limits
    if kernel is not None:
        mask = kernel.mask
        other = tuple(k for k in range(mask.ndim) if k not in (ia, ja))
        plane = mask.any(axis=other) if other else mask
        if ia > ja:
            plane = plane.T
        xs, ys = kernel.axis(ia), kernel.axis(ja)
        ax.contourf(xs, ys, plane.T.astype(float), levels=[0.5, 1.5], colors=["#c9dcf0"])
        ax.contour(xs, ys, plane.T.astype(float), levels=[0.5], colors=["#4a7fb5"], linewidths=0.8)
        what = "viability kernel" + (" (projection)" if other else "")
        size = "area" if mask.ndim == 2 else "volume"
        handles.append(Patch(facecolor="#c9dcf0", edgecolor="#4a7fb5", label=f"{what} ({size} {kernel.area:.1f})"))
        rows = np.flatnonzero(plane.any(axis=0))
        if len(rows):
            ext = 1.1 * max(abs(ys[rows[0]]), abs(ys[rows[-1]]))
            ylo, yhi = -ext, ext
    xg = np.linspace(xlo, xhi, 501)
    yg = np.linspace(ylo, yhi, 801)
    T, W = np.meshgrid(xg, yg)
    X = np.zeros((T.size, system.state_dim))
    X[:, ia], X[:, ja] = T.ravel(), W.ravel()
    colors = ["#c0392b", "#8e44ad", "#d35400", "#16a085"]
    for k, (b, lab) in enumerate(zip(barriers, labels)):
        v = b.value(X).reshape(T.shape)
        col = colors[k % len(colors)]
        ax.contour(T, W, v, levels=[0.0], colors=[col], linewidths=2.0)
        area = b.metadata.get("area_certified")
        handles.append(Line2D([], [], color=col, lw=2, label=lab + (f" (area {area:.1f})" if area else "")))
    try:
        H, b0 = system.default_qp_halfplanes(), system.default_qp_offsets()
    except NotAvailable:
        H = None
    if H is not None:  # the QP filter's polytope b - H s >= 0
        qp = np.min(b0[None, :] - X @ H.T, axis=1).reshape(T.shape)
        ax.contour(T, W, qp, levels=[0.0], colors=["#555555"], linewidths=1.2, linestyles="--")
        handles.append(Line2D([], [], color="#555555", ls="--", label="QP filter's polytope H s <= b"))
    for k, (lab, b) in enumerate(overlays or []):
        col = ["#27ae60", "#7f8c8d"][k % 2]
        ax.contour(T, W, b.value(X).reshape(T.shape), levels=[0.0], colors=[col], linewidths=1.2, linestyles=":")
        handles.append(Line2D([], [], color=col, ls=":", label=lab))
    for c in system.constraints:  # the constraint set's boundary
        ax.contour(T, W, c(X).reshape(T.shape), levels=[0.0], colors=["k"], linewidths=0.8)
    if trajectories and barriers and barriers[-1].metadata.get("backup_controller"):
        b = barriers[-1]
        for p in backup_trajectories(b, system, boundary_starts(b, system, 10)):
            ax.plot(p[:, ia], p[:, ja], "-", color="#333333", lw=0.7, alpha=0.8)
            ax.plot(p[0, ia], p[0, ja], "o", color="#333333", ms=2.5)
        handles.append(
            Line2D([], [], color="#333333", lw=0.7, marker="o", ms=2.5, label="true plant under backup controller")
        )
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(ylo, yhi)
    ax.set_xlabel(proj.labels[0])
    ax.set_ylabel(proj.labels[1])
    ax.set_title(title or f"Safe sets of the {system.name}")
    ax.legend(handles=handles, loc="upper right", fontsize=7.5, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
