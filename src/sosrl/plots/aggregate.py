"""Figures over seeds of a reproduction folder, for any system: the paper's Figs. 2-5 (Huang, Li, Han 2022, Sec. V).

- one figure per episode metric of the system (`sosrl.plots.episodes`, with its limit as the safe boundary; the
  pendulum's are the paper's Fig. 2, max |theta| with |theta| = 1, and Fig. 3, max |thetadot|, under their
  published file names `max_theta.png`, `max_thetadot.png`);
- Fig. 4: return per episode;
- Fig. 5: step traces of the 2nd and the last episode (`sosrl.plots.traces`): the pendulum's theta, another
  system's episode metrics per step against their limits, above the action's components;
- sample efficiency (`sosrl.plots.efficiency`): each algorithm's moving-mean return over the reference
  controller's, per episode;
- the certified set's size per episode; the phase portrait in the system's `phase_projection`
  (`sosrl.plots.phase`; for more than two states a slice through the origin over the projected reference set);
  for a state that is not 2-D, the episode metrics per step of each algorithm's last episode
  (`constraints_over_time.png`: for car-following, the gap of car 4 over time).

Each algorithm is drawn as its mean over seeds with a min-max band. Every function reads result folders
(`episodes.csv`, `steps.csv`), the files a reproduction writes beside them (`reference.csv` / `reference.json`,
`kernel.json`, see `sosrl.experiments.reference`) and the figures' inputs (`figure_inputs.json`, `phase.npz`,
`step_metrics.npz`, see `sosrl.formats.figures`, written by `sosrl.experiments.figure_data.write_figure_inputs`),
and nothing else: the plots import no system, model or barrier.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from sosrl.formats.figures import RETURN_FIGURE, EpisodeFigure, FigureInputs, StepSignals  # noqa: F401 - re-exported
from sosrl.formats.folders import load_kernel_info, load_reference_summary, step_rows  # noqa: F401 - re-exported
from sosrl.plots.common import (  # noqa: F401 - re-exported
    COLORS,
    FigureSet,
    RunsByAlgo,
    episode_matrix,
    plot_episode_metric,
)
from sosrl.plots.efficiency import figure_sample_efficiency, reference_ratio_matrix  # noqa: F401 - re-exported
from sosrl.plots.episodes import AREA_FIGURE, figure_certified_area, figure_episode_metric
from sosrl.plots.phase import plot_phase
from sosrl.plots.traces import (  # noqa: F401 - re-exported
    ACTION_COMPONENTS,
    EpisodeSignals,
    figure_constraints_over_time,
    figure_step_traces,
)

log = logging.getLogger(__name__)


def runs_by_algo(root: Path) -> RunsByAlgo:
    """The result folders of a reproduction grouped by algorithm, seeds in order (as figure_inputs.json lists)."""
    return {a: [d for _, d in dirs] for a, dirs in FigureInputs.load(root).run_dirs(root).items()}


def _run_signals(root: Path, inputs: FigureInputs, runs: RunsByAlgo) -> dict[Path, EpisodeSignals]:
    """Each run's per-step metrics from step_metrics.npz ({} per run when the system's traces need none)."""
    signals = StepSignals.load(root / inputs.step_metrics) if inputs.step_metrics else StepSignals()
    return {d: signals.runs.get(d.relative_to(root).as_posix(), {}) for dirs in runs.values() for d in dirs}


def _area_figure(root: Path, inputs: FigureInputs, runs: RunsByAlgo, fig_dir: Path, out: FigureSet) -> None:
    kernel_info = load_kernel_info(root)
    area_runs = {a: d for a, d in runs.items() if np.isfinite(episode_matrix(d, AREA_FIGURE[0])).any()}
    if not area_runs:
        out.notes.append("no run recorded a certified area: its figure is skipped")
        return
    size = "area" if inputs.state_dim == 2 else "volume"
    method = (kernel_info or {}).get("method", "grid viability")
    what = "viability kernel" if method == "grid viability" else "reference set"
    out.paths["certified_area"] = figure_certified_area(
        area_runs,
        fig_dir / "certified_area.png",
        kernel_info["area"] if kernel_info else None,
        ylabel=None if inputs.published else f"{size} of the certified set C (state units)",
        kernel_label=f"{what} of the true plant",
        labels=inputs.algo_labels,
    )
    if kernel_info is None:
        out.notes.append("no kernel.json: the certified-area figure has no viability-kernel line")


def phase_figure(root: Path, inputs: FigureInputs, path: Path) -> Path | str:
    """The phase portrait from the reproduction's phase.npz (`sosrl.plots.phase.plot_phase`); returns the path
    written, or a sentence saying why there is none."""
    if inputs.phase_file is None:
        return "; ".join(inputs.phase_notes) or "no phase.npz: phase portrait skipped"
    try:
        return plot_phase(path, Path(root) / inputs.phase_file)
    except Exception as err:
        log.warning("phase portrait failed: %s", err)
        return f"phase portrait failed ({type(err).__name__}: {err})"


def make_figures(
    root: Path,
    fig_dir: Path | None = None,
    trace_algos: tuple[str, ...] = ("ddpg-qp", "ddpg-sosp"),
) -> FigureSet:
    """All figures of a reproduction folder into `fig_dir` (default `root/figures`), for the runs' system.

    One figure per episode metric and the return (with the reference controller's mean return from
    reference.json); Fig. 5 for the first seed of each of `trace_algos`; the sample efficiency against
    reference.csv; the certified set's size against kernel.json's; the phase portrait of the first DDPG-SOSP seed
    (phase.npz); for a state that is not 2-D, `constraints_over_time`. What is skipped is named in `notes`.
    Reads the figures' inputs (`figure_inputs.json`: FileNotFoundError when they were not written).
    """
    root = Path(root)
    fig_dir = Path(fig_dir) if fig_dir is not None else root / "figures"
    inputs = FigureInputs.load(root)
    runs = {a: [d for _, d in dirs if (d / "episodes.csv").exists()] for a, dirs in inputs.run_dirs(root).items()}
    runs = {a: d for a, d in runs.items() if d}
    out = FigureSet()
    if not runs:
        out.notes.append("no run has completed an episode: no figures")
        return out
    reference = load_reference_summary(root)
    for spec in inputs.episode_figures:
        path = fig_dir / f"{spec.name}.png"
        out.paths[spec.name] = figure_episode_metric(runs, spec, path, reference, inputs.algo_labels)
    efficiency = figure_sample_efficiency(root, fig_dir / "sample_efficiency.png", inputs)
    if isinstance(efficiency, Path):
        out.paths["sample_efficiency"] = efficiency
    else:
        out.notes.append(efficiency)
    signals = _run_signals(root, inputs, runs)
    for algo in trace_algos:
        dirs = [d for d in runs.get(algo, []) if (d / "steps.csv").exists()]
        if not dirs:
            out.notes.append(f"no step trace of {inputs.label(algo)}: Fig. 5 panel skipped")
            continue
        path = fig_dir / f"traces_{algo}.png"
        out.paths[f"traces_{algo}"] = figure_step_traces(dirs[0], path, inputs, algo, signals=signals[dirs[0]])
    _area_figure(root, inputs, runs, fig_dir, out)
    phase = phase_figure(root, inputs, fig_dir / "phase.png")
    if isinstance(phase, Path):
        out.paths["phase"] = phase
        out.notes += inputs.phase_notes
    else:
        out.notes.append(phase)
    if inputs.state_dim != 2:
        over_time = figure_constraints_over_time(runs, inputs, fig_dir / "constraints_over_time.png", signals)
        if isinstance(over_time, Path):
            out.paths["constraints_over_time"] = over_time
        else:
            out.notes.append(over_time)
    return out
