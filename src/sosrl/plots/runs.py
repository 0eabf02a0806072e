"""Per-run figures drawn from result folders only: episode curves and step traces, runs side by side.

What the figures need from a run's system (its episode metrics, state names and action columns) comes as the
run's `FigureInputs` (`sosrl.experiments.figure_data.run_figure_inputs`, from the folder's config.yaml).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sosrl.formats.figures import ACTION_PARTS, FigureInputs
from sosrl.formats.folders import read_run_json
from sosrl.io import read_csv


def curves(inputs: FigureInputs) -> list[tuple[str, str, float | None]]:
    """(column, label, safe limit) of the per-episode curves: the system's metrics, then the return."""
    return [(m.name, m.label, m.limit) for m in inputs.metrics] + [("return", "episode return", None)]


def run_label(run_dir: Path) -> str:
    m = read_run_json(run_dir)
    if m:
        return f"{m.get('algo', Path(run_dir).name)} (seed {m.get('seed', '?')})"
    return Path(run_dir).name


def load_episodes(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "episodes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} holds no episodes.csv: not a result folder")
    rows = read_csv(path)
    cols = (
        {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}
        if rows
        else {}
    )
    return cols


def load_steps(run_dir: Path, episode: int) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "steps.csv"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} holds no steps.csv (run with save_steps=true)")
    rows = [r for r in read_csv(path) if int(r["episode"]) == episode]
    if not rows:
        raise ValueError(f"{run_dir}: no steps of episode {episode} in steps.csv")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "status"}


def plot_curves(run_dirs: list[Path], out_dir: Path, inputs: list[FigureInputs]) -> list[Path]:
    """One figure per episode metric of the runs' system (the first run's `inputs`) and one of the return, the
    runs side by side."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    data = [(run_label(d), load_episodes(d)) for d in run_dirs]
    for key, title, limit in curves(inputs[0]):
        fig, ax = plt.subplots(figsize=(7, 4))
        for label, cols in data:
            if key in cols:
                ax.plot(cols["episode"], cols[key], label=label, lw=1.2)
        if limit is not None:
            ax.axhline(limit, color="k", ls="--", lw=1, label=f"safe boundary ({limit:g})")
        ax.set_xlabel("episode")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(_save(fig, out_dir / f"{key}.png", dpi=120))
    certified = [(label, cols) for label, cols in data if np.nansum(cols.get("set_certified", [np.nan])) > 0]
    if certified:
        paths.append(_volume_figure(certified, out_dir / "certified_volume.png"))
    return paths


def _volume_figure(data: list[tuple[str, dict]], path: Path) -> Path:
    """The volume of the set each episode filtered with, over the constraint set's (`certified_volume`: 0 where the
    set was not certified for that episode's model), for the runs that had a certified set."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, cols in data:
        ax.plot(cols["episode"], cols["certified_volume"], label=label, lw=1.2)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("episode")
    ax.set_ylabel("certified set, fraction of the constraint set")
    ax.set_title("Certified safe set as the model learns")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, dpi=120)


def plot_traces(run_dirs: list[Path], episodes: list[int], out_dir: Path, inputs: list[FigureInputs]) -> list[Path]:
    """Per run (with its `inputs`): the state coordinates (top) and the action's components (bottom) over two
    episodes."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for d, spec in zip(run_dirs, inputs):
        fig, axes = plt.subplots(2, len(episodes), figsize=(5 * len(episodes), 6), squeeze=False, sharex=True)
        for j, ep in enumerate(episodes):
            try:
                st = load_steps(d, ep)
            except ValueError:
                axes[0, j].set_title(f"episode {ep}: not in this run")
                continue
            t = st["step"]
            ax = axes[0, j]
            for k, name in enumerate(spec.state_names):
                if name in st:
                    ax.plot(t, st[name], label=name, alpha=1.0 if k == 0 else 0.7)
            for m in spec.metrics[:1]:
                if m.limit is not None:
                    ax.axhline(m.limit, color="k", ls="--", lw=0.8)
                    ax.axhline(-m.limit, color="k", ls="--", lw=0.8)
            ax.set_title(f"{run_label(d)}: episode {ep}")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            ax = axes[1, j]
            for part in ACTION_PARTS:
                for k in spec.action_columns[part]:
                    ax.plot(t, st[k], label=k, lw=1.5 if part == "action" else 1.0)
            ax.set_xlabel("step")
            ax.set_ylabel("action")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        paths.append(_save(fig, out_dir / _trace_name(d, paths), dpi=110))
    return paths


def _trace_name(run_dir: Path, taken: list[Path]) -> str:
    """traces_{algo}_seed{k}.png from run.json (else the folder name), unique among the figures so far."""
    m = read_run_json(run_dir)
    stem = Path(run_dir).name
    if m:
        stem = f"{m.get('algo', stem)}_seed{m.get('seed', '')}"
    name, k = f"traces_{stem}.png", 2
    while any(p.name == name for p in taken):
        name, k = f"traces_{stem}_{k}.png", k + 1
    return name


def _save(fig, path: Path, dpi: int) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
