"""Figures over seeds from result folders: the paper's Figs. 2-5 (Huang, Li, Han 2022, Sec. V).

- Fig. 2: max |theta| per episode, with the safe boundary |theta| = 1;
- Fig. 3: max |thetadot| per episode;
- Fig. 4: return per episode;
- Fig. 5: step traces (theta and the action's components) of the 2nd and the last episode.

Each algorithm is drawn as its mean over seeds with a min-max band. Every function reads result
folders (`episodes.csv`, `steps.csv`) and nothing else; a reproduction folder keeps them as
`runs/{algo}/seed_{k}/` (see `sosrl.experiments.summary.discover_runs`).
"""
from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt
import numpy as np

from sosrl.experiments.summary import THETA_LIMIT, algo_label, discover_runs, episode_rows
from sosrl.io import read_csv

log = logging.getLogger(__name__)

COLORS = {"ddpg": "tab:red", "ddpg-qp": "tab:blue", "ddpg-sosp": "tab:green"}
ACTION_COMPONENTS = [  # (column, label, style)
    ("a_rl", "a_RL (actor)", {"color": "tab:gray", "lw": 1.0}),
    ("a_bar", "abar_phi (compensator)", {"color": "tab:purple", "lw": 1.0}),
    ("a_cbf", "a_CBF (filter correction)", {"color": "tab:orange", "lw": 1.0}),
    ("action", "applied action", {"color": "black", "lw": 1.4}),
]
EPISODE_FIGURES = {  # name -> (column, y label, title)
    "max_theta": ("max_abs_theta", "max |theta| per episode (rad)", "Maximum angle per episode"),
    "max_thetadot": ("max_abs_thetadot", "max |thetadot| per episode (rad/s)", "Maximum angular rate per episode"),
    "return": ("return", "episode return", "Return per episode"),
}
#: the certified set's growth: drawn for the runs that re-synthesize their barrier (DDPG-SOSP)
AREA_FIGURE = ("certified_area", "area of the certified set C (rad^2/s)", "Certified safe set as the model learns")

RunsByAlgo = dict[str, list[Path]]


def runs_by_algo(root: Path) -> RunsByAlgo:
    """The result folders of a reproduction grouped by algorithm, seeds in order."""
    grouped: RunsByAlgo = {}
    for algo, _seed, path in discover_runs(root):
        grouped.setdefault(algo, []).append(path)
    return grouped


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


def plot_episode_metric(ax, runs: RunsByAlgo, column: str) -> None:
    """Mean over seeds per episode (line) and the min-max band (shaded) for each algorithm."""
    for algo, dirs in runs.items():
        m = episode_matrix(dirs, column)
        if m.size == 0:
            continue
        x = np.arange(1, m.shape[1] + 1)
        with warnings.catch_warnings():  # all-NaN columns where seeds are ragged
            warnings.simplefilter("ignore", category=RuntimeWarning)
            mean, lo, hi = np.nanmean(m, 0), np.nanmin(m, 0), np.nanmax(m, 0)
        color = COLORS.get(algo)
        n = m.shape[0]
        label = f"{algo_label(algo)} (mean of {n} seeds)" if n > 1 else f"{algo_label(algo)} (1 seed)"
        ax.plot(x, mean, color=color, lw=1.5, label=label, marker="o" if m.shape[1] <= 20 else None, ms=3)
        if n > 1:
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
    ax.set_xlabel("episode")
    ax.grid(True, alpha=0.3)


def figure_episode_metric(runs: RunsByAlgo, name: str, path: Path) -> Path:
    """One of Figs. 2-4 (name in EPISODE_FIGURES) saved as PNG at `path`."""
    column, ylabel, title = EPISODE_FIGURES[name]
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column)
    if name == "max_theta":
        ax.axhline(THETA_LIMIT, color="black", ls="--", lw=1, label="safe boundary |theta| = 1")
    if name == "return":
        values = np.concatenate([episode_matrix(d, column).ravel() for d in runs.values()] or [np.zeros(1)])
        values = values[np.isfinite(values)]
        # Returns span -1000 (unfiltered) to -1 (filtered): a symmetric log axis keeps both readable.
        if values.size and values.min() < -100 and np.abs(values).max() / max(np.abs(values).min(), 1) > 50:
            ax.set_yscale("symlog", linthresh=10)
            ylabel += " (symmetric log scale)"
    if name == "max_thetadot":
        values = np.concatenate([episode_matrix(d, column).ravel() for d in runs.values()] or [np.zeros(1)])
        values = values[np.isfinite(values) & (values > 0)]
        # an unfiltered run spins at the speed limit (60) while filtered ones stay near 1
        if values.size and values.max() / values.min() > 30:
            ax.set_yscale("log")
            ylabel += " (log scale)"
    n_seeds = max((len(d) for d in runs.values()), default=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title + (" (band: min-max over seeds)" if n_seeds > 1 else ""))
    ax.legend(fontsize=8)
    return _save(fig, path)


def figure_certified_area(runs: RunsByAlgo, path: Path, kernel_area: float | None = None) -> Path:
    """Area of the certified set per episode (mean and min-max band over seeds), with the true kernel's area."""
    column, ylabel, title = AREA_FIGURE
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column)
    if kernel_area is None:
        try:
            from sosrl.barriers.viability import true_kernel
            from sosrl.experiments.results import run_system
            kernel_area = true_kernel(run_system(next(iter(runs.values()))[0])).area
        except Exception:
            kernel_area = None
    if kernel_area:
        ax.axhline(kernel_area, color="black", ls="--", lw=1, label=f"viability kernel of the true plant ({kernel_area:.1f})")
    ax.set_ylim(bottom=0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def step_rows(run_dir: Path) -> dict[float, list[dict]]:
    """steps.csv rows grouped by episode (cells as floats), each episode in step order."""
    path = Path(run_dir) / "steps.csv"
    if not path.exists():
        return {}
    grouped: dict[float, list[dict]] = {}
    for r in read_csv(path):
        row = {k: _to_float(v) for k, v in r.items()}
        grouped.setdefault(row.get("episode", math.nan), []).append(row)
    for rows in grouped.values():
        rows.sort(key=lambda r: r.get("step", 0.0))
    return grouped


def figure_step_traces(run_dir: Path, path: Path, algo: str = "", which: tuple[int, int] = (2, -1)) -> Path:
    """Fig. 5: theta and the action components over the steps of two episodes of one run.

    `which` are 1-based episode ordinals (the paper: the 2nd and the 150th); -1 is the last one.
    Raises ValueError when the run has no step trace.
    """
    grouped = step_rows(run_dir)
    if not grouped:
        raise ValueError(f"{run_dir} has no step trace (steps.csv)")
    episodes = sorted(grouped)
    chosen = []
    for k in which:
        idx = len(episodes) - 1 if k == -1 else min(k - 1, len(episodes) - 1)
        if idx not in [c[0] for c in chosen]:
            chosen.append((idx, episodes[idx]))
    fig, axes = plt.subplots(2, len(chosen), figsize=(5.5 * len(chosen), 6), sharex=True, sharey="row",
                             squeeze=False)
    for j, (idx, ep) in enumerate(chosen):
        rows = grouped[ep]
        t = np.array([r.get("step", i) for i, r in enumerate(rows)])
        top, bottom = axes[0, j], axes[1, j]
        top.plot(t, [r.get("theta", math.nan) for r in rows], color="tab:blue", lw=1.4, label="theta")
        for sign in (1, -1):
            top.axhline(sign * THETA_LIMIT, color="black", ls="--", lw=1,
                        label="safe boundary" if sign == 1 else None)
        top.set_ylabel("theta (rad)")
        suffix = " (last)" if idx == len(episodes) - 1 else ""
        top.set_title(f"{algo_label(algo)}: episode {idx + 1}{suffix}")
        top.grid(True, alpha=0.3)
        for column, label, style in ACTION_COMPONENTS:
            values = [r.get(column, math.nan) for r in rows]
            if not all(math.isnan(v) for v in values):
                bottom.plot(t, values, label=label, **style)
        bottom.set_ylabel("torque")
        bottom.set_xlabel("step")
        bottom.grid(True, alpha=0.3)
    handles, labels = [], []
    for ax in (axes[0, 0], axes[1, 0]):
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    seed = Path(run_dir).name.removeprefix("seed_")
    fig.suptitle(f"Step traces, {algo_label(algo)}" + (f", seed {seed}" if seed.isdigit() else ""))
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return _save(fig, path, layout=False)


@dataclass
class FigureSet:
    """Figures written (name -> path) and notes on the ones that could not be drawn."""

    paths: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def make_figures(root: Path, fig_dir: Path | None = None, trace_algos: tuple[str, ...] = ("ddpg-qp", "ddpg-sosp"),
                 ) -> FigureSet:
    """All figures of a reproduction folder into `fig_dir` (default `root/figures`).

    Figs. 2-4 over every algorithm and seed; Fig. 5 for the first seed of each of `trace_algos`; the
    phase portrait of the first DDPG-SOSP seed when `sosrl.plots.phase` is installed. What is skipped
    is named in `notes`.
    """
    root = Path(root)
    fig_dir = Path(fig_dir) if fig_dir is not None else root / "figures"
    runs = {a: [d for d in dirs if (d / "episodes.csv").exists()] for a, dirs in runs_by_algo(root).items()}
    runs = {a: d for a, d in runs.items() if d}
    out = FigureSet()
    if not runs:
        out.notes.append("no run has completed an episode: no figures")
        return out
    for name in EPISODE_FIGURES:
        out.paths[name] = figure_episode_metric(runs, name, fig_dir / f"{name}.png")
    for algo in trace_algos:
        dirs = [d for d in runs.get(algo, []) if (d / "steps.csv").exists()]
        if not dirs:
            out.notes.append(f"no step trace of {algo_label(algo)}: Fig. 5 panel skipped")
            continue
        out.paths[f"traces_{algo}"] = figure_step_traces(dirs[0], fig_dir / f"traces_{algo}.png", algo)
    area_runs = {a: d for a, d in runs.items() if np.isfinite(episode_matrix(d, AREA_FIGURE[0])).any()}
    if area_runs:
        out.paths["certified_area"] = figure_certified_area(area_runs, fig_dir / "certified_area.png")
    else:
        out.notes.append("no run recorded a certified area: its figure is skipped")
    phase = phase_figure(runs.get("ddpg-sosp", []), fig_dir / "phase.png")
    if isinstance(phase, Path):
        out.paths["phase"] = phase
    else:
        out.notes.append(phase)
    return out


def sosp_barriers(run_dir: Path) -> list[tuple[str, object]]:
    """(label, PolynomialBarrier) of a DDPG-SOSP run: its first and last re-synthesised barriers
    (`barriers/*.json`, `barrier.json`), else the fixed barrier its filter was configured with."""
    from sosrl.barriers.barrier import PolynomialBarrier

    run_dir = Path(run_dir)
    files = sorted((run_dir / "barriers").glob("*.json"))
    if (run_dir / "barrier.json").exists():
        files.append(run_dir / "barrier.json")
    if files:
        first, last = files[0], files[-1]
        out = [] if first == last else [(f"first certified set ({first.stem})", PolynomialBarrier.load(first))]
        return out + [(f"last certified set ({last.parent.name + '/' if last.parent != run_dir else ''}{last.stem})",
                       PolynomialBarrier.load(last))]
    import yaml

    from sosrl.barriers.presets import resolve_barrier
    from sosrl.experiments.results import run_system

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    spec = (cfg.get("filter") or {}).get("barrier", "default")
    barrier = resolve_barrier(spec, run_system(run_dir))
    return [(f"certified set used by the filter ({spec if isinstance(spec, str) else 'configured'}, fixed)", barrier)]


def phase_figure(sosp_dirs: list[Path], path: Path) -> Path | str:
    """The phase portrait of the first DDPG-SOSP run, drawn by `sosrl.plots.phase.plot_phase`.

    The true plant's viability kernel, the run's certified set(s) (`sosp_barriers`), the QP diamond, the
    published ellipse. Returns the path written, or a sentence saying why there is no phase portrait.
    """
    dirs = [d for d in sosp_dirs
            if (d / "config.yaml").exists() or (d / "barrier.json").exists() or any((d / "barriers").glob("*.json"))]
    if not dirs:
        return "no DDPG-SOSP run with a barrier or a config.yaml: phase portrait skipped"
    try:
        from sosrl.plots.phase import plot_phase
    except ImportError:
        return "sosrl.plots.phase is not available in this installation: phase portrait skipped"
    try:
        from sosrl.barriers.presets import load_preset
        from sosrl.barriers.viability import true_kernel
        from sosrl.experiments.results import run_system

        system = run_system(dirs[0])
        kernel = true_kernel(system)
        labelled = sosp_barriers(dirs[0])
        labels, barriers = [lab for lab, _ in labelled], [b for _, b in labelled]
        title = f"DDPG-SOSP {dirs[0].name.replace('_', ' ')}: certified set and viability kernel"
        # rollouts "under the backup controller" only where the barrier stores one (else they would be free falls)
        has_controller = bool(barriers[-1].metadata.get("backup_controller"))
        overlays = [(name, load_preset(name, system)) for name in system.phase_projection.overlays]
        written = plot_phase(path, system, kernel=kernel, barriers=barriers, labels=labels, overlays=overlays,
                             trajectories=has_controller, title=title)
    except Exception as err:
        log.warning("phase portrait failed: %s", err)
        return f"phase portrait failed ({type(err).__name__}: {err})"
    return Path(written) if written else Path(path)


def _to_float(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _save(fig, path: Path, layout: bool = True) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if layout:
        fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
