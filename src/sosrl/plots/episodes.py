"""Per-episode figures over seeds: one per episode metric and the return (the paper's Figs. 2-4), and the
certified set's size."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sosrl.formats.figures import EpisodeFigure
from sosrl.plots.common import RunsByAlgo, episode_matrix, plot_episode_metric, save_figure, size_text

#: the certified set's growth: drawn for the runs that re-synthesize their barrier (DDPG-SOSP)
AREA_FIGURE = ("certified_area", "area of the certified set C (rad^2/s)", "Certified safe set as the model learns")


def _values(runs: RunsByAlgo, column: str) -> np.ndarray:
    return np.concatenate([episode_matrix(d, column).ravel() for d in runs.values()] or [np.zeros(1)])


def figure_episode_metric(
    runs: RunsByAlgo,
    spec: EpisodeFigure,
    path: Path,
    reference: dict | None = None,
    labels: dict[str, str] | None = None,
) -> Path:
    """One per-episode figure saved as PNG at `path` (`labels`: the algorithms' display names).

    `reference`: reference.json's content; the return figure draws its mean return as a horizontal line.
    """
    name, column, ylabel, title = spec.name, spec.column, spec.ylabel, spec.title
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column, labels)
    if spec.limit is not None:
        ax.axhline(spec.limit, color="black", ls="--", lw=1, label=spec.limit_label)
    if name == "return":
        values = _values(runs, column)
        values = values[np.isfinite(values)]
        # Returns span -1000 (unfiltered) to -1 (filtered): a symmetric log axis keeps both readable.
        if values.size and values.min() < -100 and np.abs(values).max() / max(np.abs(values).min(), 1) > 50:
            ax.set_yscale("symlog", linthresh=10)
            ylabel += " (symmetric log scale)"
        if reference and np.isfinite(reference.get("mean_return", math.nan)):
            ax.axhline(
                reference["mean_return"],
                color="black",
                ls=":",
                lw=1.2,
                label=f"reference: {reference.get('controller', 'reference controller')} "
                f"(mean {reference['mean_return']:.2f})",
            )
    if spec.log_if_wide:
        values = _values(runs, column)
        values = values[np.isfinite(values) & (values > 0)]
        # an unfiltered run spins at the speed limit (60) while filtered ones stay near 1
        if values.size and values.max() / values.min() > 30:
            ax.set_yscale("log")
            ylabel += " (log scale)"
    n_seeds = max((len(d) for d in runs.values()), default=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title + (" (band: min-max over seeds)" if n_seeds > 1 else ""))
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def figure_certified_area(
    runs: RunsByAlgo,
    path: Path,
    kernel_area: float | None = None,
    ylabel: str | None = None,
    kernel_label: str = "viability kernel of the true plant",
    labels: dict[str, str] | None = None,
) -> Path:
    """Area (volume) of the certified set per episode (mean and min-max band over seeds), with the true
    plant's kernel (reference set) size."""
    column, default_ylabel, title = AREA_FIGURE
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column, labels)
    ylabel = ylabel or default_ylabel
    if kernel_area:
        ax.axhline(kernel_area, color="black", ls="--", lw=1, label=f"{kernel_label} ({size_text(kernel_area)})")
    ax.set_ylim(bottom=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)
