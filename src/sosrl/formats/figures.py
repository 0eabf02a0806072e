"""The inputs of a reproduction's figures, written beside its runs so that the figures read files only.

- `figure_inputs.json` (`FigureInputs`): what the system says about its figures (the episode metrics with their
  labels and limits, the state's names, the paper's figure names for a system with published numbers, the
  action's columns), the runs to draw (`runs/{algo}/seed_{k}`, in the algorithms' order) and where the other
  inputs are;
- `phase.npz` (`PhaseData`): the phase portrait on its grid: the viability kernel's plane, the values of the
  certified set(s), the reference sets, the QP polytope and the constraints at every grid node, and the true
  plant's trajectories under the backup controller;
- `step_metrics.npz` (`StepSignals`): the episode metrics per step (each over the single post-step state) of the
  runs whose steps are traced, for a system whose traces show its metrics.

`sosrl.experiments.figure_data` writes them from the runs, the system and the barriers; `sosrl.plots` reads them.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sosrl.io import atomic_write_bytes, atomic_write_text

FIGURE_INPUTS = "figure_inputs.json"
PHASE_NPZ = "phase.npz"
STEP_METRICS_NPZ = "step_metrics.npz"
#: the action's components in steps.csv, as the figures draw them
ACTION_PARTS = ("a_rl", "a_bar", "a_cbf", "action")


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


@dataclass(frozen=True)
class Metric:
    """An episode metric as the figures show it: its episodes.csv column, its label and its limit (None: none)."""

    name: str
    label: str
    limit: float | None = None


@dataclass(frozen=True)
class FigureInputs:
    """What `figure_inputs.json` holds (see the module docstring).

    `trace_state`: (steps.csv column, axis label, limit) of the state drawn signed in the step traces of a system
    with published figures (the pendulum's theta), None for the others (their traces show the metrics per step).
    `runs`: algorithm -> ((seed, run folder relative to the reproduction folder), ...). `phase_file`: the phase
    portrait's data file (None: no portrait); `phase_notes`: why there is none, or what it lacks.
    """

    system: str
    state_dim: int
    state_names: tuple[str, ...]
    metrics: tuple[Metric, ...]
    episode_figures: tuple[EpisodeFigure, ...] = ()
    published: bool = False
    trace_state: tuple[str, str, float] | None = None
    action_label: str = "action"
    action_columns: dict[str, tuple[str, ...]] = field(default_factory=dict)
    algo_labels: dict[str, str] = field(default_factory=dict)
    runs: dict[str, tuple[tuple[int, str], ...]] = field(default_factory=dict)
    phase_file: str | None = None
    phase_notes: tuple[str, ...] = ()
    step_metrics: str | None = None

    def label(self, algo: str) -> str:
        """The algorithm's display name (its key when it has none)."""
        return self.algo_labels.get(algo, algo)

    def run_dirs(self, root: Path) -> dict[str, list[tuple[int, Path]]]:
        """algorithm -> (seed, run folder) under `root`, seeds in order."""
        return {a: [(seed, Path(root) / rel) for seed, rel in runs] for a, runs in self.runs.items()}

    def to_json(self) -> dict:
        return {
            "system": self.system,
            "state_dim": self.state_dim,
            "state_names": list(self.state_names),
            "metrics": [vars(m) for m in self.metrics],
            "episode_figures": [vars(f) for f in self.episode_figures],
            "published": self.published,
            "trace_state": None if self.trace_state is None else list(self.trace_state),
            "action_label": self.action_label,
            "action_columns": {k: list(v) for k, v in self.action_columns.items()},
            "algo_labels": dict(self.algo_labels),
            "runs": {a: [[seed, rel] for seed, rel in runs] for a, runs in self.runs.items()},
            "phase_file": self.phase_file,
            "phase_notes": list(self.phase_notes),
            "step_metrics": self.step_metrics,
        }

    @classmethod
    def from_json(cls, data: dict) -> FigureInputs:
        trace = data.get("trace_state")
        return cls(
            system=data["system"],
            state_dim=int(data["state_dim"]),
            state_names=tuple(data["state_names"]),
            metrics=tuple(Metric(**m) for m in data["metrics"]),
            episode_figures=tuple(EpisodeFigure(**f) for f in data.get("episode_figures", [])),
            published=bool(data.get("published", False)),
            trace_state=None if trace is None else (str(trace[0]), str(trace[1]), float(trace[2])),
            action_label=data.get("action_label", "action"),
            action_columns={k: tuple(v) for k, v in data.get("action_columns", {}).items()},
            algo_labels=dict(data.get("algo_labels", {})),
            runs={a: tuple((int(seed), str(rel)) for seed, rel in runs) for a, runs in data.get("runs", {}).items()},
            phase_file=data.get("phase_file"),
            phase_notes=tuple(data.get("phase_notes", [])),
            step_metrics=data.get("step_metrics"),
        )

    def save(self, root: Path) -> Path:
        """Write `root/figure_inputs.json`; returns its path."""
        path = Path(root) / FIGURE_INPUTS
        atomic_write_text(path, json.dumps(self.to_json(), indent=2))
        return path

    @classmethod
    def load(cls, root: Path) -> FigureInputs:
        """Read `root/figure_inputs.json`; FileNotFoundError (naming the file and its writer) when there is none,
        ValueError when it is not a figure-inputs file."""
        path = Path(root) / FIGURE_INPUTS
        if not path.exists():
            raise FileNotFoundError(
                f"{path} does not exist: the figures' inputs are written from the runs by "
                "sosrl.experiments.figure_data.write_figure_inputs (as `sosrl reproduce` does)"
            )
        try:
            return cls.from_json(json.loads(path.read_text()))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path} is not a figure-inputs file ({type(err).__name__}: {err})") from None


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def _load_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is not a {what} file ({type(err).__name__}: {err})") from None


@dataclass(frozen=True)
class PhaseData:
    """The phase portrait in one plane, as `phase.npz` holds it.

    `x` (nx,), `y` (ny,): the grid of the plane (its ends are the axis limits). Every surface is (ny, nx), its
    zero level the curve drawn: `barriers` (legend label, values of h) the certified sets, `overlays` the
    reference sets (dotted), `qp` min_i (b_i - H_i s) of the QP filter's polytope (None: the system has none),
    `constraints` the constraint polynomials. `kernel`: the viability kernel's plane (projected: any node along
    the other coordinates) on the axes `kernel_x`, `kernel_y`, with its legend label. `trajectories` (N, T, 2):
    the true plant under the backup controller, in the plane (None: not drawn).
    """

    title: str
    labels: tuple[str, str]
    x: np.ndarray
    y: np.ndarray
    barriers: tuple[tuple[str, np.ndarray], ...] = ()
    overlays: tuple[tuple[str, np.ndarray], ...] = ()
    constraints: tuple[np.ndarray, ...] = ()
    qp: np.ndarray | None = None
    kernel: np.ndarray | None = None
    kernel_x: np.ndarray | None = None
    kernel_y: np.ndarray | None = None
    kernel_label: str = ""
    trajectories: np.ndarray | None = None

    def save(self, path: Path) -> Path:
        """Write the portrait's data to `path` (compressed npz, written atomically); returns the path."""
        shape = (len(self.y), len(self.x))
        meta = {
            "title": self.title,
            "labels": list(self.labels),
            "barrier_labels": [lab for lab, _ in self.barriers],
            "overlay_labels": [lab for lab, _ in self.overlays],
            "kernel_label": self.kernel_label,
        }
        arrays = {
            "meta": np.array(json.dumps(meta)),
            "x": np.asarray(self.x, float),
            "y": np.asarray(self.y, float),
            "barriers": _stack([v for _, v in self.barriers], shape),
            "overlays": _stack([v for _, v in self.overlays], shape),
            "constraints": _stack(list(self.constraints), shape),
        }
        optional = {
            "qp": self.qp,
            "kernel": self.kernel,
            "kernel_x": self.kernel_x,
            "kernel_y": self.kernel_y,
            "trajectories": self.trajectories,
        }
        arrays.update({k: np.asarray(v) for k, v in optional.items() if v is not None})
        atomic_write_bytes(Path(path), _npz_bytes(arrays))
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> PhaseData:
        """Read a `phase.npz`; ValueError when the file is not one."""
        data = _load_npz(path, "phase-portrait")
        try:
            meta = json.loads(str(data["meta"]))
            return cls(
                title=meta["title"],
                labels=tuple(meta["labels"]),
                x=data["x"],
                y=data["y"],
                barriers=tuple(zip(meta["barrier_labels"], data["barriers"])),
                overlays=tuple(zip(meta["overlay_labels"], data["overlays"])),
                constraints=tuple(data["constraints"]),
                qp=data.get("qp"),
                kernel=data.get("kernel"),
                kernel_x=data.get("kernel_x"),
                kernel_y=data.get("kernel_y"),
                kernel_label=meta["kernel_label"],
                trajectories=data.get("trajectories"),
            )
        except (KeyError, TypeError, json.JSONDecodeError) as err:
            raise ValueError(f"{path} is not a phase-portrait file (missing {err})") from None


def _stack(surfaces: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    return np.stack([np.asarray(s, float) for s in surfaces]) if surfaces else np.zeros((0, *shape))


@dataclass(frozen=True)
class StepSignals:
    """The episode metrics per step of traced runs: run folder (relative to the reproduction) -> episode ->
    metric -> (T,) values over the episode's steps in step order (as `sosrl.formats.folders.step_rows` orders
    them)."""

    runs: dict[str, dict[float, dict[str, np.ndarray]]] = field(default_factory=dict)

    def of(self, run: str, episode: float) -> dict[str, np.ndarray]:
        """The signals of one episode of one run; KeyError naming them when they were not written."""
        try:
            return self.runs[run][episode]
        except KeyError:
            raise KeyError(f"no step metrics of {run} episode {episode:g} in {STEP_METRICS_NPZ}") from None

    def save(self, path: Path) -> Path:
        index: list[list] = []
        arrays: dict[str, np.ndarray] = {}
        for run, episodes in self.runs.items():
            for episode, signals in episodes.items():
                for metric, values in signals.items():
                    key = f"a{len(index)}"
                    index.append([run, float(episode), metric, key])
                    arrays[key] = np.asarray(values, float)
        arrays["index"] = np.array(json.dumps(index))
        atomic_write_bytes(Path(path), _npz_bytes(arrays))
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> StepSignals:
        data = _load_npz(path, "step-metrics")
        runs: dict[str, dict[float, dict[str, np.ndarray]]] = {}
        try:
            for run, episode, metric, key in json.loads(str(data["index"])):
                runs.setdefault(run, {}).setdefault(float(episode), {})[metric] = data[key]
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"{path} is not a step-metrics file ({type(err).__name__}: {err})") from None
        return cls(runs)
