"""Phase portrait of a system's safe sets, drawn from its data file (`phase.npz`, `sosrl.formats.figures.PhaseData`).

The viability kernel of the true plant (filled; projected onto the plane), the certified sets `C = {h_i >= 0}`
(thick contours), the QP filter's polytope `H s <= b` (Cheng et al.), the system's reference sets (dotted, e.g. the
published code's ellipse), the constraint set's boundary, and trajectories of the true plant under the barrier's
backup controller from states on C. What is drawn is computed by `sosrl.experiments.phase_data`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from sosrl.formats.figures import PhaseData

BARRIER_COLORS = ["#c0392b", "#8e44ad", "#d35400", "#16a085"]
OVERLAY_COLORS = ["#27ae60", "#7f8c8d"]


def _draw_kernel(ax, data: PhaseData) -> list:
    if data.kernel is None:
        return []
    xs, ys, plane = data.kernel_x, data.kernel_y, np.asarray(data.kernel)
    ax.contourf(xs, ys, plane.T.astype(float), levels=[0.5, 1.5], colors=["#c9dcf0"])
    ax.contour(xs, ys, plane.T.astype(float), levels=[0.5], colors=["#4a7fb5"], linewidths=0.8)
    return [Patch(facecolor="#c9dcf0", edgecolor="#4a7fb5", label=data.kernel_label)]


def _draw_curves(ax, data: PhaseData, T: np.ndarray, W: np.ndarray) -> list:
    """The certified sets, the QP polytope, the reference sets and the constraints; their legend handles."""
    handles = []
    for k, (lab, v) in enumerate(data.barriers):
        col = BARRIER_COLORS[k % len(BARRIER_COLORS)]
        ax.contour(T, W, v, levels=[0.0], colors=[col], linewidths=2.0)
        handles.append(Line2D([], [], color=col, lw=2, label=lab))
    if data.qp is not None:  # the QP filter's polytope b - H s >= 0
        ax.contour(T, W, data.qp, levels=[0.0], colors=["#555555"], linewidths=1.2, linestyles="--")
        handles.append(Line2D([], [], color="#555555", ls="--", label="QP filter's polytope H s <= b"))
    for k, (lab, v) in enumerate(data.overlays):
        col = OVERLAY_COLORS[k % 2]
        ax.contour(T, W, v, levels=[0.0], colors=[col], linewidths=1.2, linestyles=":")
        handles.append(Line2D([], [], color=col, ls=":", label=lab))
    for c in data.constraints:  # the constraint set's boundary
        ax.contour(T, W, c, levels=[0.0], colors=["k"], linewidths=0.8)
    return handles


def _draw_trajectories(ax, data: PhaseData) -> list:
    if data.trajectories is None:
        return []
    for p in data.trajectories:
        ax.plot(p[:, 0], p[:, 1], "-", color="#333333", lw=0.7, alpha=0.8)
        ax.plot(p[0, 0], p[0, 1], "o", color="#333333", ms=2.5)
    return [Line2D([], [], color="#333333", lw=0.7, marker="o", ms=2.5, label="true plant under backup controller")]


def plot_phase(path: str | Path, data: PhaseData | str | Path) -> Path:
    """Write the phase portrait to `path` (PNG) from its data (a PhaseData or the path of its `phase.npz`)."""
    data = data if isinstance(data, PhaseData) else PhaseData.load(Path(data))
    fig, ax = plt.subplots(figsize=(7.5, 6.0), dpi=130)
    T, W = np.meshgrid(data.x, data.y)
    handles = _draw_kernel(ax, data) + _draw_curves(ax, data, T, W) + _draw_trajectories(ax, data)
    ax.set_xlim(data.x[0], data.x[-1])
    ax.set_ylim(data.y[0], data.y[-1])
    ax.set_xlabel(data.labels[0])
    ax.set_ylabel(data.labels[1])
    ax.set_title(data.title)
    ax.legend(handles=handles, loc="upper right", fontsize=7.5, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
