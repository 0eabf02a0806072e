"""Figures over seeds from result folders, for any system: the paper's Figs. 2-5 (Huang, Li, Han 2022, Sec. V).

- one figure per episode metric of the system (`system.episode_metrics`, with its limit as the safe
  boundary; the pendulum's are the paper's Fig. 2, max |theta| with |theta| = 1, and Fig. 3, max |thetadot|,
  under their published file names `max_theta.png`, `max_thetadot.png`);
- Fig. 4: return per episode;
- Fig. 5: step traces of the 2nd and the last episode: the pendulum's theta, another system's episode
  metrics per step against their limits, above the action's components;
- sample efficiency: each algorithm's moving-mean return over the reference controller's, per episode;
- the certified set's size per episode; the phase portrait in the system's `phase_projection` (for more
  than two states a slice through the origin over the projected reference set); for a state that is not 2-D,
  the episode metrics per step of each algorithm's last episode (`constraints_over_time.png`: for
  car-following, the gap of car 4 over time).

Each algorithm is drawn as its mean over seeds with a min-max band. Every function reads result
folders (`episodes.csv`, `steps.csv`) and the files a reproduction writes beside them
(`reference.csv` / `reference.json`, `kernel.json` / `kernel.npz`, see `sosrl.experiments.reference`)
and nothing else; a reproduction folder keeps the runs as `runs/{algo}/seed_{k}/` (see
`sosrl.experiments.summary.discover_runs`).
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

from sosrl.experiments import paper
from sosrl.experiments.reference import load_kernel, load_kernel_info, load_reference_summary
from sosrl.experiments.results import run_system
from sosrl.experiments.summary import (
    WITHIN_FACTOR,
    WITHIN_WINDOW,
    algo_label,
    discover_runs,
    episode_rows,
    load_reference_returns,
    moving_mean,
)
from sosrl.io import read_csv
from sosrl.systems import PendulumSystem

log = logging.getLogger(__name__)

COLORS = {"ddpg": "tab:red", "ddpg-qp": "tab:blue", "ddpg-sosp": "tab:green"}
ACTION_COMPONENTS = [  # (column, label, style)
    ("a_rl", "a_RL (actor)", {"color": "tab:gray", "lw": 1.0}),
    ("a_bar", "abar_phi (compensator)", {"color": "tab:purple", "lw": 1.0}),
    ("a_cbf", "a_CBF (filter correction)", {"color": "tab:orange", "lw": 1.0}),
    ("action", "applied action", {"color": "black", "lw": 1.4}),
]


@dataclass(frozen=True)
class EpisodeFigure:
    """One per-episode figure: the episodes.csv `column`, its labels, the safe boundary `limit` (None: no
    line) and whether a log axis is used when the positive values span more than 30x."""

    name: str
    column: str
    ylabel: str
    title: str
    limit: float | None = None
    limit_label: str | None = None
    log_if_wide: bool = False


RETURN_FIGURE = EpisodeFigure("return", "return", "episode return", "Return per episode")


def episode_figures(system) -> list[EpisodeFigure]:
    """The per-episode figures of a system: one per episode metric, then the return.

    The pendulum's carry the paper's names and labels (`sosrl.experiments.paper.EPISODE_FIGURES`).
    """
    out = []
    published = paper.EPISODE_FIGURES if paper.has_published(system.name) else {}
    for m in system.episode_metrics:
        if m.name in published:
            name, ylabel, title, limit_label, log = published[m.name]
            out.append(EpisodeFigure(name, m.name, ylabel, title, m.limit if limit_label else None, limit_label, log))
        else:
            out.append(
                EpisodeFigure(
                    m.name,
                    m.name,
                    m.label,
                    m.label[0].upper() + m.label[1:],
                    m.limit,
                    None if m.limit is None else f"safe boundary {m.limit:g}",
                )
            )
    return [*out, RETURN_FIGURE]


#: the pendulum's per-episode figures by name (the paper's Figs. 2-4)
EPISODE_FIGURES = {f.name: (f.column, f.ylabel, f.title) for f in episode_figures(PendulumSystem())}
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


def figure_episode_metric(
    runs: RunsByAlgo,
    name: str | EpisodeFigure,
    path: Path,
    reference: dict | None = None,
) -> Path:
    """One per-episode figure saved as PNG at `path`: an EpisodeFigure, or the name of one of the pendulum's
    (Figs. 2-4, EPISODE_FIGURES).

    `reference`: reference.json's content; the return figure draws its mean return as a horizontal line.
    """
    spec = name if isinstance(name, EpisodeFigure) else {f.name: f for f in episode_figures(PendulumSystem())}[name]
    name, column, ylabel, title = spec.name, spec.column, spec.ylabel, spec.title
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column)
    if spec.limit is not None:
        ax.axhline(spec.limit, color="black", ls="--", lw=1, label=spec.limit_label)
    if name == "return":
        values = np.concatenate([episode_matrix(d, column).ravel() for d in runs.values()] or [np.zeros(1)])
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


def figure_sample_efficiency(root: Path, path: Path, factor: float = WITHIN_FACTOR) -> Path | str:
    """Cost ratio to the reference controller per episode (moving mean of 10), with the `factor` line.

    Returns the path, or a sentence saying why it was not drawn (no reference.csv).
    """
    reference = load_reference_returns(root)
    if not reference:
        return "no reference.csv: sample-efficiency figure skipped"
    grouped: dict[str, list[tuple[int, Path]]] = {}
    for algo, seed, d in discover_runs(root):
        grouped.setdefault(algo, []).append((seed, d))
    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = False
    for algo, dirs in grouped.items():
        m = reference_ratio_matrix(dirs, reference)
        if m.size == 0:
            continue
        drawn = True
        x = np.arange(1, m.shape[1] + 1)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=RuntimeWarning)
            mean, lo, hi = np.nanmean(m, 0), np.nanmin(m, 0), np.nanmax(m, 0)
        color = COLORS.get(algo)
        n = m.shape[0]
        seeds = f"mean of {n} seeds" if n > 1 else "1 seed"
        ax.plot(x, mean, color=color, lw=1.5, label=f"{algo_label(algo)} ({seeds})")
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
    return _save(fig, path)


def figure_certified_area(
    runs: RunsByAlgo,
    path: Path,
    kernel_area: float | None = None,
    ylabel: str | None = None,
    kernel_label: str = "viability kernel of the true plant",
) -> Path:
    """Area (volume) of the certified set per episode (mean and min-max band over seeds), with the true
    plant's kernel (reference set) size."""
    column, default_ylabel, title = AREA_FIGURE
    fig, ax = plt.subplots(figsize=(7, 4))
    plot_episode_metric(ax, runs, column)
    ylabel = ylabel or default_ylabel
    if kernel_area:
        ax.axhline(kernel_area, color="black", ls="--", lw=1, label=f"{kernel_label} ({_size(kernel_area)})")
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


def step_metric_signals(system, rows: list[dict]) -> dict[str, np.ndarray]:
    """The system's episode metrics per step: each metric over the single post-step state of each row of
    steps.csv (state columns by `system.state_names`) -> (T,) per metric."""
    S = np.array([[r.get(n, math.nan) for n in system.state_names] for r in rows], float).reshape(-1, system.state_dim)
    values = [system.episode_metric_values(s[None]) for s in S]
    return {m.name: np.array([v[m.name] for v in values], float) for m in system.episode_metrics}


def _draw_metric_signals(ax, system, rows: list[dict], color=None, label_prefix: str = "") -> None:
    """Per-step metric signals with limits: their values (one limited metric) or value / limit (several)."""
    limited = [m for m in system.episode_metrics if m.limit is not None] or list(system.episode_metrics)
    signals = step_metric_signals(system, rows)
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


def figure_step_traces(
    run_dir: Path, path: Path, algo: str = "", which: tuple[int, int] = (2, -1), system=None
) -> Path:
    """Fig. 5: the state's safety signals and the action components over the steps of two episodes of one run.

    The pendulum (and `system` None): theta with the boundary |theta| = 1; another system: its episode
    metrics per step (`step_metric_signals`) against their limits. `which` are 1-based episode ordinals (the
    paper: the 2nd and the 150th); -1 is the last one. Raises ValueError when the run has no step trace.
    """
    system = system if system is not None else PendulumSystem()
    published = paper.has_published(system.name)
    grouped = step_rows(run_dir)
    if not grouped:
        raise ValueError(f"{run_dir} has no step trace (steps.csv)")
    episodes = sorted(grouped)
    chosen: list[tuple[int, int]] = []
    for k in which:
        idx = len(episodes) - 1 if k == -1 else min(k - 1, len(episodes) - 1)
        if idx not in [c[0] for c in chosen]:
            chosen.append((idx, episodes[idx]))
    fig, axes = plt.subplots(2, len(chosen), figsize=(5.5 * len(chosen), 6), sharex=True, sharey="row", squeeze=False)
    for j, (idx, ep) in enumerate(chosen):
        rows = grouped[ep]
        t = np.array([r.get("step", i) for i, r in enumerate(rows)])
        top, bottom = axes[0, j], axes[1, j]
        if published:
            column, ylabel = paper.TRACE_STATE
            limit = next(m.limit for m in system.episode_metrics if m.name == f"max_abs_{column}")
            top.plot(t, [r.get(column, math.nan) for r in rows], color="tab:blue", lw=1.4, label=column)
            for sign in (1, -1):
                top.axhline(sign * limit, color="black", ls="--", lw=1, label="safe boundary" if sign == 1 else None)
            top.set_ylabel(ylabel)
        else:
            _draw_metric_signals(top, system, rows)
        suffix = " (last)" if idx == len(episodes) - 1 else ""
        top.set_title(f"{algo_label(algo)}: episode {idx + 1}{suffix}")
        top.grid(True, alpha=0.3)
        for column, label, style in ACTION_COMPONENTS:
            values = [r.get(column, math.nan) for r in rows]
            if not all(math.isnan(v) for v in values):
                bottom.plot(t, values, label=label, **style)
        bottom.set_ylabel(paper.ACTION_LABEL if published else "action")
        bottom.set_xlabel("step")
        bottom.grid(True, alpha=0.3)
    handles, labels = [], []
    for ax in (axes[0, 0], axes[1, 0]):
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    fig.legend(
        handles, labels, loc="lower center", ncol=len(labels) if len(labels) <= 6 else 4, fontsize=8, frameon=False
    )
    seed = Path(run_dir).name.removeprefix("seed_")
    fig.suptitle(f"Step traces, {algo_label(algo)}" + (f", seed {seed}" if seed.isdigit() else ""))
    fig.tight_layout(rect=(0, 0.05 if len(labels) <= 6 else 0.1, 1, 1))
    return _save(fig, path, layout=False)


@dataclass
class FigureSet:
    """Figures written (name -> path) and notes on the ones that could not be drawn."""

    paths: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def reproduction_system(runs: RunsByAlgo):
    """The system of a reproduction's runs: the first run folder with a config.yaml (the pendulum without)."""
    for dirs in runs.values():
        for d in dirs:
            if (d / "config.yaml").exists():
                return run_system(d)
    return PendulumSystem()


def figure_constraints_over_time(runs: RunsByAlgo, system, path: Path) -> Path | str:
    """The episode metrics per step in the last episode of each algorithm's first seed, against their limits
    (for car-following: the gap of car 4 over time). Returns the path, or why it was not drawn."""
    traced = {a: d[0] for a, d in runs.items() if d and (d[0] / "steps.csv").exists()}
    if not traced:
        return "no step trace: the constraints-over-time figure is skipped"
    fig, ax = plt.subplots(figsize=(7.5, 4))
    for algo, d in traced.items():
        grouped = step_rows(d)
        last = grouped[sorted(grouped)[-1]]
        _draw_metric_signals(ax, system, last, COLORS.get(algo), f"{algo_label(algo)}: ")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), fontsize=7)
    ax.set_xlabel("step")
    ax.set_title(f"{system.name}: safety margins in the last episode (first seed)")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def make_figures(
    root: Path,
    fig_dir: Path | None = None,
    trace_algos: tuple[str, ...] = ("ddpg-qp", "ddpg-sosp"),
) -> FigureSet:
    """All figures of a reproduction folder into `fig_dir` (default `root/figures`), for the runs' system.

    One figure per episode metric and the return (with the reference controller's mean return from
    reference.json); Fig. 5 for the first seed of each of `trace_algos`; the sample efficiency against
    reference.csv; the certified set's size against kernel.json's; the phase portrait of the first
    DDPG-SOSP seed with kernel.npz (for more than two states only when a reference set exists, else the
    plane's slice says nothing); for a state that is not 2-D, `constraints_over_time`. What is skipped is
    named in `notes`.
    """
    root = Path(root)
    fig_dir = Path(fig_dir) if fig_dir is not None else root / "figures"
    runs = {a: [d for d in dirs if (d / "episodes.csv").exists()] for a, dirs in runs_by_algo(root).items()}
    runs = {a: d for a, d in runs.items() if d}
    out = FigureSet()
    if not runs:
        out.notes.append("no run has completed an episode: no figures")
        return out
    system = reproduction_system(runs)
    published = paper.has_published(system.name)
    reference = load_reference_summary(root)
    for spec in episode_figures(system):
        out.paths[spec.name] = figure_episode_metric(runs, spec, fig_dir / f"{spec.name}.png", reference)
    efficiency = figure_sample_efficiency(root, fig_dir / "sample_efficiency.png")
    if isinstance(efficiency, Path):
        out.paths["sample_efficiency"] = efficiency
    else:
        out.notes.append(efficiency)
    for algo in trace_algos:
        dirs = [d for d in runs.get(algo, []) if (d / "steps.csv").exists()]
        if not dirs:
            out.notes.append(f"no step trace of {algo_label(algo)}: Fig. 5 panel skipped")
            continue
        out.paths[f"traces_{algo}"] = figure_step_traces(dirs[0], fig_dir / f"traces_{algo}.png", algo, system=system)
    kernel_info = load_kernel_info(root)
    area_runs = {a: d for a, d in runs.items() if np.isfinite(episode_matrix(d, AREA_FIGURE[0])).any()}
    if area_runs:
        size = "area" if system.state_dim == 2 else "volume"
        what = (
            "viability kernel"
            if (kernel_info or {}).get("method", "grid viability") == "grid viability"
            else "reference set"
        )
        out.paths["certified_area"] = figure_certified_area(
            area_runs,
            fig_dir / "certified_area.png",
            kernel_info["area"] if kernel_info else None,
            ylabel=None if published else f"{size} of the certified set C (state units)",
            kernel_label=f"{what} of the true plant",
        )
        if kernel_info is None:
            out.notes.append("no kernel.json: the certified-area figure has no viability-kernel line")
    else:
        out.notes.append("no run recorded a certified area: its figure is skipped")
    kernel = load_kernel(root)
    if system.state_dim != 2 and kernel is None:
        out.notes.append(
            f"the {system.name} state is {system.state_dim}-D and has no reference set (kernel.npz): "
            "no phase portrait; constraints_over_time shows the safety margins instead"
        )
    else:
        phase = phase_figure(runs.get("ddpg-sosp", []), fig_dir / "phase.png", kernel)
        if isinstance(phase, Path):
            out.paths["phase"] = phase
            if kernel is None:
                out.notes.append("no kernel.npz: the phase portrait has no viability kernel")
        else:
            out.notes.append(phase)
    if system.state_dim != 2:
        over_time = figure_constraints_over_time(runs, system, fig_dir / "constraints_over_time.png")
        if isinstance(over_time, Path):
            out.paths["constraints_over_time"] = over_time
        else:
            out.notes.append(over_time)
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
        return out + [
            (
                f"last certified set ({last.parent.name + '/' if last.parent != run_dir else ''}{last.stem})",
                PolynomialBarrier.load(last),
            )
        ]
    import yaml

    from sosrl.barriers.presets import resolve_barrier
    from sosrl.experiments.results import run_system

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    spec = (cfg.get("filter") or {}).get("barrier", "default")
    barrier = resolve_barrier(spec, run_system(run_dir))
    return [(f"certified set used by the filter ({spec if isinstance(spec, str) else 'configured'}, fixed)", barrier)]


def phase_figure(sosp_dirs: list[Path], path: Path, kernel=None) -> Path | str:
    """The phase portrait of the first DDPG-SOSP run, drawn by `sosrl.plots.phase.plot_phase`.

    `kernel`: the true plant's viability kernel as the reproduction wrote it (`load_kernel`; None: drawn
    without it). The run's certified set(s) (`sosp_barriers`), the QP diamond, the published ellipse.
    Returns the path written, or a sentence saying why there is no phase portrait.
    """
    dirs = [
        d
        for d in sosp_dirs
        if (d / "config.yaml").exists() or (d / "barrier.json").exists() or any((d / "barriers").glob("*.json"))
    ]
    if not dirs:
        return "no DDPG-SOSP run with a barrier or a config.yaml: phase portrait skipped"
    try:
        from sosrl.plots.phase import plot_phase
    except ImportError:
        return "sosrl.plots.phase is not available in this installation: phase portrait skipped"
    try:
        from sosrl.barriers.presets import load_preset
        from sosrl.experiments.results import run_system

        system = run_system(dirs[0])
        labelled = sosp_barriers(dirs[0])
        labels, barriers = [lab for lab, _ in labelled], [b for _, b in labelled]
        title = f"DDPG-SOSP {dirs[0].name.replace('_', ' ')}: certified set and viability kernel"
        # rollouts "under the backup controller" only where the barrier stores one (else they would be free falls)
        has_controller = bool(barriers[-1].metadata.get("backup_controller"))
        overlays = [(name, load_preset(name, system)) for name in system.phase_projection.overlays]
        written = plot_phase(
            path,
            system,
            kernel=kernel,
            barriers=barriers,
            labels=labels,
            overlays=overlays,
            trajectories=has_controller,
            title=title,
        )
    except Exception as err:
        log.warning("phase portrait failed: %s", err)
        return f"phase portrait failed ({type(err).__name__}: {err})"
    return Path(written) if written else Path(path)


def _size(x: float) -> str:
    """A set's area / volume for a label: one decimal from 1 up, three significant digits below."""
    return f"{x:.1f}" if abs(x) >= 1 else f"{x:.3g}"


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
