"""The figures' inputs of a reproduction, written from its runs, its system and its barriers (`sosrl.formats.figures`).

`write_figure_inputs(root)` writes `figure_inputs.json` (the system's figure names, labels and limits, the runs to
draw), `phase.npz` (the phase portrait of the first DDPG-SOSP run on its grid: its certified set(s) from
`barriers/*.json` or `barrier.json`, else the fixed barrier its filter was configured with, the kernel from
`kernel.npz`, the reference sets, the QP polytope, the backup controller's trajectories) and, for a system whose
step traces show its metrics, `step_metrics.npz` (the metrics per step of the traced runs). The figures
(`sosrl.plots.aggregate.make_figures`) read these files and the result folders, nothing else.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.presets import load_preset, resolve_barrier
from sosrl.experiments import paper
from sosrl.experiments.phase_data import phase_data
from sosrl.experiments.reference import load_kernel
from sosrl.experiments.results import action_columns, run_system
from sosrl.experiments.summary import ALGO_LABELS, discover_runs
from sosrl.formats.figures import (
    ACTION_PARTS,
    PHASE_NPZ,
    RETURN_FIGURE,
    STEP_METRICS_NPZ,
    EpisodeFigure,
    FigureInputs,
    Metric,
    StepSignals,
)
from sosrl.formats.folders import step_rows
from sosrl.systems import PendulumSystem

log = logging.getLogger(__name__)


def episode_figures(system) -> list[EpisodeFigure]:
    """The per-episode figures of a system: one per episode metric, then the return.

    The pendulum's carry the paper's names and labels (`sosrl.experiments.paper.EPISODE_FIGURES`).
    """
    out = []
    published = paper.EPISODE_FIGURES if paper.has_published(system.name) else {}
    for m in system.episode_metrics:
        if m.name in published:
            name, ylabel, title, limit_label, log_wide = published[m.name]
            out.append(
                EpisodeFigure(name, m.name, ylabel, title, m.limit if limit_label else None, limit_label, log_wide)
            )
        else:
            limit_label = None if m.limit is None else f"safe boundary {m.limit:g}"
            out.append(EpisodeFigure(m.name, m.name, m.label, m.label[0].upper() + m.label[1:], m.limit, limit_label))
    return [*out, RETURN_FIGURE]


#: the pendulum's per-episode figures by name (the paper's Figs. 2-4): name -> (column, y label, title)
EPISODE_FIGURES = {f.name: (f.column, f.ylabel, f.title) for f in episode_figures(PendulumSystem())}


def system_figure_inputs(system) -> FigureInputs:
    """What the figures need from a system (no runs): its metrics, states, action columns, published names."""
    published = paper.has_published(system.name)
    trace_state = None
    if published:
        column, ylabel = paper.TRACE_STATE
        limit = next(m.limit for m in system.episode_metrics if m.name == f"max_abs_{column}")
        trace_state = (column, ylabel, float(limit))
    return FigureInputs(
        system=system.name,
        state_dim=int(system.state_dim),
        state_names=tuple(system.state_names),
        metrics=tuple(Metric(m.name, m.label, m.limit) for m in system.episode_metrics),
        episode_figures=tuple(episode_figures(system)),
        published=published,
        trace_state=trace_state,
        action_label=paper.ACTION_LABEL if published else "action",
        action_columns={part: tuple(action_columns(system, part)) for part in ACTION_PARTS},
        algo_labels=dict(ALGO_LABELS),
    )


def run_figure_inputs(run_dir: Path) -> FigureInputs:
    """What the figures of one result folder need from its system (rebuilt from its config.yaml)."""
    return system_figure_inputs(run_system(run_dir))


def step_metric_signals(system, rows: list[dict]) -> dict[str, np.ndarray]:
    """The system's episode metrics per step: each metric over the single post-step state of each row of
    steps.csv (state columns by `system.state_names`) -> (T,) per metric."""
    S = np.array([[r.get(n, np.nan) for n in system.state_names] for r in rows], float).reshape(-1, system.state_dim)
    values = [system.episode_metric_values(s[None]) for s in S]
    return {m.name: np.array([v[m.name] for v in values], float) for m in system.episode_metrics}


def sosp_barriers(run_dir: Path) -> list[tuple[str, object]]:
    """(label, PolynomialBarrier) of a DDPG-SOSP run: its first and last re-synthesised barriers
    (`barriers/*.json`, `barrier.json`), else the fixed barrier its filter was configured with."""
    run_dir = Path(run_dir)
    files = sorted((run_dir / "barriers").glob("*.json"))
    if (run_dir / "barrier.json").exists():
        files.append(run_dir / "barrier.json")
    if files:
        first, last = files[0], files[-1]
        out = [] if first == last else [(f"first certified set ({first.stem})", PolynomialBarrier.load(first))]
        where = last.parent.name + "/" if last.parent != run_dir else ""
        return [*out, (f"last certified set ({where}{last.stem})", PolynomialBarrier.load(last))]
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    spec = (cfg.get("filter") or {}).get("barrier", "default")
    barrier = resolve_barrier(spec, run_system(run_dir))
    return [(f"certified set used by the filter ({spec if isinstance(spec, str) else 'configured'}, fixed)", barrier)]


def run_phase_data(sosp_dirs: list[Path], kernel=None):
    """The phase portrait's data of the first DDPG-SOSP run with a barrier or a config.yaml (`phase_data`).

    `kernel`: the true plant's viability kernel as the reproduction wrote it (`load_kernel`; None: without it).
    The run's certified set(s) (`sosp_barriers`), the QP polytope, the system's reference sets. Returns the
    PhaseData, or a sentence saying why there is no phase portrait.
    """
    dirs = [
        d
        for d in sosp_dirs
        if (d / "config.yaml").exists() or (d / "barrier.json").exists() or any((d / "barriers").glob("*.json"))
    ]
    if not dirs:
        return "no DDPG-SOSP run with a barrier or a config.yaml: phase portrait skipped"
    try:
        system = run_system(dirs[0])
        labelled = sosp_barriers(dirs[0])
        labels = [lab for lab, _ in labelled]
        barriers: list[Any] = [b for _, b in labelled]
        # rollouts "under the backup controller" only where the barrier stores one (else they would be free falls)
        return phase_data(
            system,
            kernel=kernel,
            barriers=barriers,
            labels=labels,
            overlays=[(name, load_preset(name, system)) for name in system.phase_projection.overlays],
            trajectories=bool(barriers[-1].metadata.get("backup_controller")),
            title=f"DDPG-SOSP {dirs[0].name.replace('_', ' ')}: certified set and viability kernel",
        )
    except Exception as err:
        log.warning("phase portrait failed: %s", err)
        return f"phase portrait failed ({type(err).__name__}: {err})"


def _figure_system(runs: dict[str, list[Path]]):
    """The system of a reproduction's runs: the first run folder with a config.yaml (the pendulum without)."""
    for dirs in runs.values():
        for d in dirs:
            if (d / "config.yaml").exists():
                return run_system(d)
    return PendulumSystem()


def _write_phase(root: Path, system, runs: dict[str, list[Path]]) -> tuple[str | None, tuple[str, ...]]:
    """phase.npz of the first DDPG-SOSP run: (its file name or None, the notes on what is missing)."""
    kernel = load_kernel(root)
    if system.state_dim != 2 and kernel is None:
        return None, (
            f"the {system.name} state is {system.state_dim}-D and has no reference set (kernel.npz): "
            "no phase portrait; constraints_over_time shows the safety margins instead",
        )
    data = run_phase_data(runs.get("ddpg-sosp", []), kernel)
    if isinstance(data, str):
        return None, (data,)
    data.save(Path(root) / PHASE_NPZ)
    return PHASE_NPZ, ("no kernel.npz: the phase portrait has no viability kernel",) if kernel is None else ()


def _write_step_metrics(root: Path, system, runs: dict[str, list[Path]]) -> str | None:
    """step_metrics.npz of each algorithm's traced runs (its first run, and its first with a steps.csv)."""
    signals: dict[str, dict[float, dict[str, np.ndarray]]] = {}
    for dirs in runs.values():
        with_steps = [d for d in dirs if (d / "steps.csv").exists()]
        for d in dict.fromkeys(with_steps[:1] + [d for d in dirs[:1] if d in with_steps]):
            rel = d.relative_to(root).as_posix()
            signals[rel] = {ep: step_metric_signals(system, rows) for ep, rows in step_rows(d).items()}
    if not signals:
        return None
    StepSignals(signals).save(Path(root) / STEP_METRICS_NPZ)
    return STEP_METRICS_NPZ


def write_figure_inputs(root: Path) -> FigureInputs:
    """Write the figures' inputs of a reproduction folder (see the module docstring) and return them.

    Stale `phase.npz` / `step_metrics.npz` of an earlier call are removed when there is nothing to write now.
    """
    root = Path(root)
    found = discover_runs(root)
    listed: dict[str, list[tuple[int, str]]] = {}
    for algo, seed, d in found:
        listed.setdefault(algo, []).append((seed, d.relative_to(root).as_posix()))
    runs = {a: [root / rel for _, rel in dirs if (root / rel / "episodes.csv").exists()] for a, dirs in listed.items()}
    runs = {a: d for a, d in runs.items() if d}
    system = _figure_system(runs)
    phase_file, step_metrics = None, None
    phase_notes: tuple[str, ...] = ()
    if runs:
        phase_file, phase_notes = _write_phase(root, system, runs)
        if not paper.has_published(system.name) or system.state_dim != 2:
            step_metrics = _write_step_metrics(root, system, runs)
    for name, kept in ((PHASE_NPZ, phase_file), (STEP_METRICS_NPZ, step_metrics)):
        if kept is None:
            (root / name).unlink(missing_ok=True)
    inputs = dataclasses.replace(
        system_figure_inputs(system),
        runs={a: tuple(dirs) for a, dirs in listed.items()},
        phase_file=phase_file,
        phase_notes=phase_notes,
        step_metrics=step_metrics,
    )
    inputs.save(root)
    return inputs
