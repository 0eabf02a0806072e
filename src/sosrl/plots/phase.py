"""Phase portrait of the pendulum's safe sets: viability kernel, certified C, QP diamond, paper ellipse.

Draws in the (theta, thetadot) plane: the viability kernel of the true plant (filled), the certified set
`C = {h_i >= 0}` (thick contour), the QP filter's polytope `|theta| + 0.05 |thetadot| <= 1` (Cheng et al.),
the published code's ellipse `theta^2 + theta thetadot + thetadot^2 <= 1`, the walls `|theta| = 1`, and
trajectories of the true plant under the barrier's backup controller from states on C.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def backup_trajectories(barrier, system, starts: np.ndarray, n_steps: int = 60) -> list[np.ndarray]:
    """True-plant rollouts under `kappa(s)` (clipped to the torque box) from each start (N, 2)."""
    from sosrl.barriers.check import backup_action

    out = []
    for s0 in np.atleast_2d(starts):
        s, path = np.asarray(s0, float), [np.asarray(s0, float)]
        for _ in range(n_steps):
            a = backup_action(barrier, s[None])
            a = 0.0 if a is None else float(a[0])
            s = system.true_step(s, [a])
            path.append(s)
        out.append(np.array(path))
    return out


def boundary_starts(barrier, n: int = 8, thetadot_max: float = 20.0, shrink: float = 0.98) -> np.ndarray:
    """States just inside C along rays from the origin (n directions)."""
    starts = []
    for ang in np.linspace(0, 2 * np.pi, n, endpoint=False):
        d = np.array([np.cos(ang), thetadot_max / 2 * np.sin(ang)])
        r = np.linspace(0, 1, 400)[:, None] * d[None]
        inside = barrier.value(r) >= 0
        k = int(np.argmin(inside)) - 1 if not inside.all() else len(r) - 1
        if k > 0:
            starts.append(shrink * r[k])
    return np.array(starts).reshape(-1, 2)


def plot_phase(path: str | Path, kernel=None, barriers: list | None = None, labels: list[str] | None = None,
               system=None, trajectories: bool = True, title: str = "", thetadot_lim: float | None = None):
    """Write the phase portrait to `path` (PNG). `barriers`: certified PolynomialBarriers (one contour each)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    barriers = barriers or []
    labels = labels or [b.name for b in barriers]
    fig, ax = plt.subplots(figsize=(7.5, 6.0), dpi=130)
    handles = []
    ylim = thetadot_lim
    if kernel is not None:
        th, wd = kernel.theta, kernel.thetadot
        ax.contourf(th, wd, kernel.mask.T.astype(float), levels=[0.5, 1.5], colors=["#c9dcf0"])
        ax.contour(th, wd, kernel.mask.T.astype(float), levels=[0.5], colors=["#4a7fb5"], linewidths=0.8)
        handles.append(Patch(facecolor="#c9dcf0", edgecolor="#4a7fb5", label=f"viability kernel (area {kernel.area:.1f})"))
        rows = np.flatnonzero(kernel.mask.any(axis=0))
        if ylim is None and len(rows):
            ylim = 1.1 * max(abs(wd[rows[0]]), abs(wd[rows[-1]]))
    ylim = ylim or 16.0
    th = np.linspace(-1.25, 1.25, 501)
    wd = np.linspace(-ylim, ylim, 801)
    T, W = np.meshgrid(th, wd)
    X = np.stack([T.ravel(), W.ravel()], 1)
    colors = ["#c0392b", "#8e44ad", "#d35400", "#16a085"]
    for k, (b, lab) in enumerate(zip(barriers, labels)):
        v = b.value(X).reshape(T.shape)
        col = colors[k % len(colors)]
        ax.contour(T, W, v, levels=[0.0], colors=[col], linewidths=2.0)
        area = b.metadata.get("area_certified")
        handles.append(Line2D([], [], color=col, lw=2, label=lab + (f" (area {area:.1f})" if area else "")))
    # QP diamond and paper ellipse
    dia = np.array([[1, 0], [0, 20], [-1, 0], [0, -20], [1, 0]])
    ax.plot(dia[:, 0], dia[:, 1], "--", color="#555555", lw=1.2)
    handles.append(Line2D([], [], color="#555555", ls="--", label="QP diamond |θ|+0.05|θ̇|≤1"))
    ell = T**2 + T * W + W**2
    ax.contour(T, W, ell, levels=[1.0], colors=["#27ae60"], linewidths=1.2, linestyles=":")
    handles.append(Line2D([], [], color="#27ae60", ls=":", label="paper ellipse θ²+θθ̇+θ̇²≤1"))
    ax.axvline(1.0, color="k", lw=0.8)
    ax.axvline(-1.0, color="k", lw=0.8)
    if trajectories and system is not None and barriers:
        b = barriers[-1]
        for p in backup_trajectories(b, system, boundary_starts(b, 10, 2 * ylim)):
            ax.plot(p[:, 0], p[:, 1], "-", color="#333333", lw=0.7, alpha=0.8)
            ax.plot(p[0, 0], p[0, 1], "o", color="#333333", ms=2.5)
        handles.append(Line2D([], [], color="#333333", lw=0.7, marker="o", ms=2.5,
                              label="true plant under backup controller"))
    ax.set_xlim(-1.25, 1.25)
    ax.set_ylim(-ylim, ylim)
    ax.set_xlabel("θ  [rad]")
    ax.set_ylabel("θ̇  [rad/s]")
    ax.set_title(title or "Safe sets of the pendulum (|θ| ≤ 1, |a| ≤ 15)")
    ax.legend(handles=handles, loc="upper right", fontsize=7.5, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
