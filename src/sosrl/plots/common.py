"""What the figures over seeds share: the algorithms' colours, the runs grouped by algorithm, the mean-and-band
curve over seeds, the figure set and saving a figure."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt
import numpy as np

from sosrl.formats.folders import episode_rows

COLORS = {"ddpg": "tab:red", "ddpg-qp": "tab:blue", "ddpg-sosp": "tab:green"}

RunsByAlgo = dict[str, list[Path]]


@dataclass
class FigureSet:
    """Figures written (name -> path) and notes on the ones that could not be drawn."""

    paths: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def episode_matrix(run_dirs: list[Path], column: str) -> np.ndarray:
    """(n_runs, n_episodes) values of one episodes.csv column, NaN-padded where a run is shorter."""
    series = [[r.get(column, math.nan) for r in episode_rows(d)] for d in run_dirs]
    series = [s for s in series if s]
    if not series:
        return np.empty((0, 0))
    n = max(len(s) for s in series)
    out = np.full((len(series), n), np.nan)
    for i, s in enumerate(series):
        out[i, : len(s)] = s
    return out


def mean_band(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max over the runs (rows) per episode, ignoring NaN (all-NaN columns where seeds are ragged)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        return np.nanmean(m, 0), np.nanmin(m, 0), np.nanmax(m, 0)


def plot_episode_metric(ax, runs: RunsByAlgo, column: str, labels: dict[str, str] | None = None) -> None:
    """Mean over seeds per episode (line) and the min-max band (shaded) for each algorithm (`labels`: their
    display names)."""
    labels = labels or {}
    for algo, dirs in runs.items():
        m = episode_matrix(dirs, column)
        if m.size == 0:
            continue
        x = np.arange(1, m.shape[1] + 1)
        mean, lo, hi = mean_band(m)
        color = COLORS.get(algo)
        n = m.shape[0]
        name = labels.get(algo, algo)
        label = f"{name} (mean of {n} seeds)" if n > 1 else f"{name} (1 seed)"
        ax.plot(x, mean, color=color, lw=1.5, label=label, marker="o" if m.shape[1] <= 20 else None, ms=3)
        if n > 1:
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
    ax.set_xlabel("episode")
    ax.grid(True, alpha=0.3)


def size_text(x: float) -> str:
    """A set's area / volume for a label: one decimal from 1 up, three significant digits below."""
    return f"{x:.1f}" if abs(x) >= 1 else f"{x:.3g}"


def save_figure(fig, path: Path, layout: bool = True) -> Path:
    """Save as PNG (120 dpi; its folder created) and close; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if layout:
        fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
