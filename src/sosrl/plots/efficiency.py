"""The sample-efficiency figure: each algorithm's moving-mean return over the reference controller's, per episode."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sosrl.formats.figures import FigureInputs
from sosrl.formats.folders import WITHIN_FACTOR, WITHIN_WINDOW, episode_rows, load_reference_returns, moving_mean
from sosrl.plots.common import COLORS, mean_band, save_figure


def reference_ratio_matrix(
    run_dirs: list[tuple[int, Path]], reference: dict[int, dict[int, float]], window: int = WITHIN_WINDOW
) -> np.ndarray:
    """(n_runs, n_episodes): moving-mean return over the reference's moving mean (1 = as good as the reference).

    `run_dirs`: (seed, folder); `reference`: seed -> episode -> reference return. Runs without a
    reference for every episode are left out; NaN-padded where a run is shorter.
    """
    series = []
    for seed, d in run_dirs:
        rows = episode_rows(d)
        ref = reference.get(seed, {})
        eps = [int(r["episode"]) for r in rows]
        if not rows or any(e not in ref for e in eps):
            continue
        ours = moving_mean([r["return"] for r in rows], window)
        theirs = moving_mean([ref[e] for e in eps], window)
        series.append([o / t if t < 0 else math.nan for o, t in zip(ours, theirs)])
    if not series:
        return np.empty((0, 0))
    out = np.full((len(series), max(len(x) for x in series)), np.nan)
    for i, x in enumerate(series):
        out[i, : len(x)] = x
    return out


def figure_sample_efficiency(root: Path, path: Path, inputs: FigureInputs, factor: float = WITHIN_FACTOR) -> Path | str:
    """Cost ratio to the reference controller per episode (moving mean of 10), with the `factor` line, for the
    runs `inputs` lists.

    Returns the path, or a sentence saying why it was not drawn (no reference.csv).
    """
    reference = load_reference_returns(root)
    if not reference:
        return "no reference.csv: sample-efficiency figure skipped"
    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = False
    for algo, dirs in inputs.run_dirs(root).items():
        m = reference_ratio_matrix(dirs, reference)
        if m.size == 0:
            continue
        drawn = True
        x = np.arange(1, m.shape[1] + 1)
        mean, lo, hi = mean_band(m)
        color = COLORS.get(algo)
        n = m.shape[0]
        seeds = f"mean of {n} seeds" if n > 1 else "1 seed"
        ax.plot(x, mean, color=color, lw=1.5, label=f"{inputs.label(algo)} ({seeds})")
        if n > 1:
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
    if not drawn:
        plt.close(fig)
        return "no run has a reference return for each of its episodes: sample-efficiency figure skipped"
    ax.axhline(factor, color="black", ls="--", lw=1, label=f"{factor:g}x the reference's cost")
    ax.axhline(1.0, color="black", ls=":", lw=1, label="the reference")
    ax.set_yscale("log")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"return / reference (mean of {WITHIN_WINDOW} episodes)")
    ax.set_title("Sample efficiency: cost relative to the reference controller")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return save_figure(fig, path)
