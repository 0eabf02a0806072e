"""Per-run figures drawn from result folders only: episode curves and step traces, runs side by side."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sosrl.io import read_csv

CURVES = [("max_abs_theta", "max |theta| per episode [rad]"), ("max_abs_thetadot", "max |thetadot| per episode [rad/s]"),
          ("return", "episode return")]


def run_label(run_dir: Path) -> str:
    import json
    meta = Path(run_dir) / "run.json"
    if meta.exists():
        m = json.loads(meta.read_text())
        return f"{m.get('algo', Path(run_dir).name)} (seed {m.get('seed', '?')})"
    return Path(run_dir).name


def load_episodes(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "episodes.csv"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} holds no episodes.csv: not a result folder")
    rows = read_csv(path)
    cols = {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]} if rows else {}
    return cols


def load_steps(run_dir: Path, episode: int) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "steps.csv"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} holds no steps.csv (run with save_steps=true)")
    rows = [r for r in read_csv(path) if int(r["episode"]) == episode]
    if not rows:
        raise ValueError(f"{run_dir}: no steps of episode {episode} in steps.csv")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "status"}


def plot_curves(run_dirs: list[Path], out_dir: Path, theta_limit: float = 1.0) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    data = [(run_label(d), load_episodes(d)) for d in run_dirs]
    for key, title in CURVES:
        fig, ax = plt.subplots(figsize=(7, 4))
        for label, cols in data:
            if key in cols:
                ax.plot(cols["episode"], cols[key], label=label, lw=1.2)
        if key == "max_abs_theta":
            ax.axhline(theta_limit, color="k", ls="--", lw=1, label="safe boundary |theta| = 1")
        ax.set_xlabel("episode")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(_save(fig, out_dir / f"{key}.png", dpi=120))
    return paths


def plot_traces(run_dirs: list[Path], episodes: list[int], out_dir: Path, theta_limit: float = 1.0) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for d in run_dirs:
        fig, axes = plt.subplots(2, len(episodes), figsize=(5 * len(episodes), 6), squeeze=False, sharex=True)
        for j, ep in enumerate(episodes):
            try:
                st = load_steps(d, ep)
            except ValueError:
                axes[0, j].set_title(f"episode {ep}: not in this run")
                continue
            t = st["step"]
            ax = axes[0, j]
            ax.plot(t, st["theta"], label="theta")
            ax.plot(t, st["thetadot"], label="thetadot", alpha=0.7)
            ax.axhline(theta_limit, color="k", ls="--", lw=0.8)
            ax.axhline(-theta_limit, color="k", ls="--", lw=0.8)
            ax.set_title(f"{run_label(d)}: episode {ep}")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            ax = axes[1, j]
            for k in ("a_rl", "a_bar", "a_cbf", "action"):
                ax.plot(t, st[k], label=k, lw=1.5 if k == "action" else 1.0)
            ax.set_xlabel("step")
            ax.set_ylabel("torque")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        paths.append(_save(fig, out_dir / _trace_name(d, paths), dpi=110))
    return paths


def _trace_name(run_dir: Path, taken: list[Path]) -> str:
    """traces_{algo}_seed{k}.png from run.json (else the folder name), unique among the figures so far."""
    import json
    meta = Path(run_dir) / "run.json"
    stem = Path(run_dir).name
    if meta.exists():
        m = json.loads(meta.read_text())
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
