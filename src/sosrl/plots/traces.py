"""Step traces (the paper's Fig. 5: the state's safety signals above the action's components over two episodes of
one run) and, for a state that is not 2-D, the safety margins per step of each algorithm's last episode."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sosrl.formats.figures import FigureInputs
from sosrl.formats.folders import step_rows
from sosrl.plots.common import COLORS, RunsByAlgo, save_figure

ACTION_COMPONENTS = [  # (column, label, style)
    ("a_rl", "a_RL (actor)", {"color": "tab:gray", "lw": 1.0}),
    ("a_bar", "abar_phi (compensator)", {"color": "tab:purple", "lw": 1.0}),
    ("a_cbf", "a_CBF (filter correction)", {"color": "tab:orange", "lw": 1.0}),
    ("action", "applied action", {"color": "black", "lw": 1.4}),
]
#: per episode of a run: metric -> (T,) values per step (`sosrl.formats.figures.StepSignals`)
EpisodeSignals = dict[float, dict[str, np.ndarray]]


def _draw_metric_signals(
    ax, inputs: FigureInputs, rows: list[dict], signals: dict[str, np.ndarray], color=None, label_prefix: str = ""
) -> None:
    """Per-step metric signals with limits: their values (one limited metric) or value / limit (several)."""
    limited = [m for m in inputs.metrics if m.limit is not None] or list(inputs.metrics)
    missing = [m.name for m in limited if m.name not in signals]
    if missing:
        raise ValueError(
            f"no per-step values of {', '.join(missing)} (step_metrics.npz, written by "
            "sosrl.experiments.figure_data.write_figure_inputs)"
        )
    t = np.array([r.get("step", i) for i, r in enumerate(rows)])
    scaled = len(limited) > 1 and all(m.limit for m in limited)
    for k, m in enumerate(limited):
        y = signals[m.name] / m.limit if scaled else signals[m.name]
        label = label_prefix + (f"{m.name} / {m.limit:g}" if scaled else m.name)
        ax.plot(t, y, lw=1.3, color=color, ls=["-", "--", ":", "-."][k % 4] if color else "-", label=label)
    boundary = 1.0 if scaled else limited[0].limit
    if boundary is not None:
        ax.axhline(boundary, color="black", ls="--", lw=1, label="safe boundary")
    ax.set_ylabel("metric / limit" if scaled else limited[0].label.replace(" per episode", ""))


def _chosen_episodes(episodes: list[float], which: tuple[int, ...]) -> list[tuple[int, float]]:
    """(index, episode) of the 1-based ordinals `which` (-1: the last), each once, in the order given."""
    chosen: list[tuple[int, float]] = []
    for k in which:
        idx = len(episodes) - 1 if k == -1 else min(k - 1, len(episodes) - 1)
        if idx not in [c[0] for c in chosen]:
            chosen.append((idx, episodes[idx]))
    return chosen


def _draw_top(ax, inputs: FigureInputs, rows: list[dict], signals: dict[str, np.ndarray]) -> None:
    """The upper panel: the published state signed against its limit, else the metrics per step."""
    if inputs.trace_state is None:
        _draw_metric_signals(ax, inputs, rows, signals)
        return
    column, ylabel, limit = inputs.trace_state
    t = np.array([r.get("step", i) for i, r in enumerate(rows)])
    ax.plot(t, [r.get(column, math.nan) for r in rows], color="tab:blue", lw=1.4, label=column)
    for sign in (1, -1):
        ax.axhline(sign * limit, color="black", ls="--", lw=1, label="safe boundary" if sign == 1 else None)
    ax.set_ylabel(ylabel)


def _draw_actions(ax, inputs: FigureInputs, rows: list[dict]) -> None:
    t = np.array([r.get("step", i) for i, r in enumerate(rows)])
    for column, label, style in ACTION_COMPONENTS:
        values = [r.get(column, math.nan) for r in rows]
        if not all(math.isnan(v) for v in values):
            ax.plot(t, values, label=label, **style)
    ax.set_ylabel(inputs.action_label)
    ax.set_xlabel("step")
    ax.grid(True, alpha=0.3)


def figure_step_traces(
    run_dir: Path,
    path: Path,
    inputs: FigureInputs,
    algo: str = "",
    which: tuple[int, int] = (2, -1),
    signals: EpisodeSignals | None = None,
) -> Path:
    """Fig. 5: the state's safety signals and the action components over the steps of two episodes of one run.

    A system with published figures (`inputs.trace_state`, the pendulum's theta with the boundary |theta| = 1):
    that state; another system: its episode metrics per step (`signals`, from step_metrics.npz) against their
    limits. `which` are 1-based episode ordinals (the paper: the 2nd and the 150th); -1 is the last one. Raises
    ValueError when the run has no step trace.
    """
    grouped = step_rows(run_dir)
    if not grouped:
        raise ValueError(f"{run_dir} has no step trace (steps.csv)")
    episodes = sorted(grouped)
    chosen = _chosen_episodes(episodes, which)
    fig, axes = plt.subplots(2, len(chosen), figsize=(5.5 * len(chosen), 6), sharex=True, sharey="row", squeeze=False)
    label = inputs.label(algo)
    for j, (idx, ep) in enumerate(chosen):
        top = axes[0, j]
        _draw_top(top, inputs, grouped[ep], (signals or {}).get(ep, {}))
        suffix = " (last)" if idx == len(episodes) - 1 else ""
        top.set_title(f"{label}: episode {idx + 1}{suffix}")
        top.grid(True, alpha=0.3)
        _draw_actions(axes[1, j], inputs, grouped[ep])
    handles, labels = [], []
    for ax in (axes[0, 0], axes[1, 0]):
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    fig.legend(
        handles, labels, loc="lower center", ncol=len(labels) if len(labels) <= 6 else 4, fontsize=8, frameon=False
    )
    seed = Path(run_dir).name.removeprefix("seed_")
    fig.suptitle(f"Step traces, {label}" + (f", seed {seed}" if seed.isdigit() else ""))
    fig.tight_layout(rect=(0, 0.05 if len(labels) <= 6 else 0.1, 1, 1))
    return save_figure(fig, path, layout=False)


def figure_constraints_over_time(
    runs: RunsByAlgo, inputs: FigureInputs, path: Path, signals: dict[Path, EpisodeSignals]
) -> Path | str:
    """The episode metrics per step in the last episode of each algorithm's first seed, against their limits
    (for car-following: the gap of car 4 over time; `signals`: each run's, from step_metrics.npz). Returns the
    path, or why it was not drawn."""
    traced = {a: d[0] for a, d in runs.items() if d and (d[0] / "steps.csv").exists()}
    if not traced:
        return "no step trace: the constraints-over-time figure is skipped"
    fig, ax = plt.subplots(figsize=(7.5, 4))
    for algo, d in traced.items():
        grouped = step_rows(d)
        last = sorted(grouped)[-1]
        _draw_metric_signals(ax, inputs, grouped[last], signals[d][last], COLORS.get(algo), f"{inputs.label(algo)}: ")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), fontsize=7)
    ax.set_xlabel("step")
    ax.set_title(f"{inputs.system}: safety margins in the last episode (first seed)")
    ax.grid(True, alpha=0.3)
    return save_figure(fig, path)
