"""`sosrl sweep`: a grid of config overrides x algorithms x seeds, each cell one reproduction folder.

A grid file (YAML) names the algorithms, the seeds and the episodes, overrides common to every cell,
and the cells: the cartesian product of `axes` (config keys and their values), the named override
sets of `cells`, or both (every named cell at every point of the axes)::

    algos: [ddpg-qp, ddpg-sosp]     # default: all three
    seeds: 3                        # 0..2; or a list, e.g. [0, 4, 7]
    episodes: 150
    set:                            # every cell (a named cell's own `set` wins over it)
      agent.noise_sigma: 0.3
    axes:                           # the cartesian product of these values
      model.k_delta: [1.5, 2.0]
      ddpg-qp:filter.gamma_b: [0.3, 0.5]   # ALGO:key applies to one algorithm
    cells:                          # named override sets
      - name: paper
        set: {}
      - name: applied-action
        set: {agent.replay_action: applied}

Cell `c` runs into `DIR/cells/<c>/` exactly as `sosrl reproduce` would (`runs/{algo}/seed_{k}/`,
`reproduction.json`, `summary.csv`), on the same machinery (`Reproduction`, `plan`, an execution
backend) with the same resume rules: running the sweep again skips complete runs and continues
unfinished ones, and a cell folder holding other settings is refused. All runs of the grid go to one
backend, seed-major over the cells (a sweep stopped part-way holds whole seeds of every cell). Then
`DIR/sweep.csv` and `DIR/sweep.md` tabulate, per cell and algorithm, the mean and standard deviation
over seeds of the key metrics (`SWEEP_METRICS`, defined in `sosrl.experiments.summary`).

The grid is validated before any run starts: unknown keys, empty axes or cells, duplicate values or
names, an axis key set elsewhere too, and every cell's configuration (bad config keys or values) are
errors that name what is wrong.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from sosrl.experiments.backends import Backend, RunOutcome, RunTask, failed_outcomes
from sosrl.experiments.config import ALGOS, load_yaml
from sosrl.experiments.episode_logger import require_tensorboard
from sosrl.experiments.formatting import FILTER_METRICS
from sosrl.experiments.reproduce import (
    DEFAULTS,
    MANIFEST,
    Reproduction,
    plan,
    prepare_folder,
    run_planned,
    summary_rows,
    top_level_lock,
    with_tensorboard,
)
from sosrl.experiments.summary import Spread, aggregate, algo_label, read_run_json, write_summary_csv
from sosrl.io import atomic_write_text, rows_to_csv
from sosrl.lock import LOCK_NAME, FolderLock

log = logging.getLogger(__name__)

SWEEP_MANIFEST = "sweep.json"
GRID_KEYS = ("algos", "seeds", "episodes", "set", "axes", "cells")
CELL_KEYS = ("name", "set")
#: per cell and algorithm, mean and std over seeds of these summary.csv metrics
SWEEP_METRICS = (
    "mean_return_last10",
    "unsafe_steps",
    "violating_episodes",
    "intervention_rate",
    "uncertified_rate",
    "filter_time_ms_mean",
    "wall_time_s",
)
MAX_NAME_BYTES = 200  # file systems allow 255 bytes per folder name
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=,@+-]*$")


@dataclass(frozen=True)
class SweepCell:
    """One cell of the grid: its folder name, its overrides, and its point on the axes (key -> value)."""

    name: str
    overrides: dict
    axis_values: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Grid:
    """A validated grid file (see the module docstring)."""

    algos: tuple[str, ...]
    seeds: tuple[int, ...]
    episodes: int
    common: dict
    axes: dict
    named: tuple[tuple[str, dict], ...]

    def cells(self) -> list[SweepCell]:
        """Every cell: each named cell (or one unnamed) at each point of the axes, in file order."""
        named = list(self.named) or [("", {})]
        keys = list(self.axes)
        points = list(itertools.product(*(self.axes[k] for k in keys))) if keys else [()]
        out = []
        for (cell_name, cell_set), point in itertools.product(named, points):
            values = dict(zip(keys, point))
            parts = ([cell_name] if cell_name else []) + [f"{_slug(k)}={_slug(v)}" for k, v in values.items()]
            out.append(SweepCell(",".join(parts) or "base", {**self.common, **cell_set, **values}, values))
        return out

    def reproduction(self, cell: SweepCell) -> Reproduction:
        return Reproduction(self.algos, self.seeds, self.episodes, dict(cell.overrides))

    def to_json(self) -> dict:
        return {
            "algos": list(self.algos),
            "seeds": list(self.seeds),
            "episodes": self.episodes,
            "set": self.common,
            "axes": self.axes,
            "cells": [{"name": n, "set": s} for n, s in self.named],
        }


def _slug(value) -> str:
    """A value as part of a folder name: 1.5, true, 16x16, ddpg-qp@filter.gamma_b."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "null"
    elif isinstance(value, (list, tuple)):
        text = "x".join(_slug(v) for v in value)
    elif isinstance(value, dict):
        text = json.dumps(value, sort_keys=True)
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9._=@+-]", "-", text.replace(":", "@"))


def _mapping(where: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a mapping of config keys to values, got {value!r}")
    for k in value:
        if not isinstance(k, str) or not k.strip():
            raise ValueError(f"{where}: config keys must be non-empty strings, got {k!r}")
    return dict(value)


def parse_grid(data, source: str = "grid") -> Grid:
    """Validate a grid (the parsed YAML) and resolve every cell's configuration; ValueError names the fault."""
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold a mapping with the keys {', '.join(GRID_KEYS)}")
    unknown = [k for k in data if k not in GRID_KEYS]
    if unknown:
        raise ValueError(f"{source}: unknown key {unknown[0]!r}; known: {', '.join(GRID_KEYS)}")
    algos = data.get("algos", list(ALGOS))
    if isinstance(algos, str) or not isinstance(algos, list) or not algos:
        raise ValueError(f"{source}: algos must be a non-empty list of {', '.join(ALGOS)}; got {algos!r}")
    for a in algos:
        if a not in ALGOS:
            raise ValueError(f"{source}: unknown algorithm {a!r} in algos; choose from {', '.join(ALGOS)}")
    if len(set(algos)) != len(algos):
        raise ValueError(f"{source}: algos lists an algorithm twice: {algos!r}")
    seeds = data.get("seeds", DEFAULTS["seeds"])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"{source}: seeds must be a positive number of seeds or a list of seeds, got {seeds}")
        seeds = list(range(seeds))
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
    ):
        raise ValueError(
            f"{source}: seeds must be a positive integer or a non-empty list of non-negative integers, got {seeds!r}"
        )
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{source}: seeds lists a seed twice: {seeds!r}")
    episodes = data.get("episodes", DEFAULTS["episodes"])
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"{source}: episodes must be a positive integer, got {episodes!r}")
    common = _mapping(f"{source}: set", data.get("set"))

    axes = {}
    if "axes" in data:
        raw = _mapping(f"{source}: axes", data["axes"])
        if not raw:
            raise ValueError(f"{source}: axes is empty; give each config key a list of values, or drop axes")
        for key, values in raw.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"{source}: axis {key!r} must be a non-empty list of values, got {values!r}")
            if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
                raise ValueError(f"{source}: axis {key!r} lists a value twice: {values!r}")
            if key in common:
                raise ValueError(f"{source}: {key!r} is an axis and is also under set; keep it in one place")
            scope = key.split(":", 1)[0] if ":" in key else None
            if scope is not None and scope in ALGOS and scope not in algos:
                raise ValueError(f"{source}: axis {key!r} applies to {scope}, which is not in algos {algos}")
            axes[key] = list(values)

    named = []
    if "cells" in data:
        cells = data["cells"]
        if not isinstance(cells, list) or not cells:
            raise ValueError(f"{source}: cells must be a non-empty list of {{name: ..., set: {{...}}}}, got {cells!r}")
        for i, cell in enumerate(cells):
            if not isinstance(cell, dict):
                raise ValueError(f"{source}: cells[{i}] must be a mapping with name and set, got {cell!r}")
            bad = [k for k in cell if k not in CELL_KEYS]
            if bad:
                raise ValueError(f"{source}: cells[{i}]: unknown key {bad[0]!r}; known: {', '.join(CELL_KEYS)}")
            name = cell.get("name")
            if not isinstance(name, str) or not _NAME.match(name):
                raise ValueError(
                    f"{source}: cells[{i}]: name must be a folder name of letters, digits and "
                    f"._=,@+- (not starting with a symbol), got {name!r}"
                )
            if any(name == n for n, _ in named):
                raise ValueError(f"{source}: two cells are named {name!r}")
            cell_set = _mapping(f"{source}: cell {name!r}: set", cell.get("set"))
            for key in cell_set:
                if key in axes:
                    raise ValueError(
                        f"{source}: {key!r} is an axis and is also set by cell {name!r}; keep it in one place"
                    )
            named.append((name, cell_set))

    grid = Grid(tuple(algos), tuple(seeds), episodes, common, axes, tuple(named))
    names: dict[str, SweepCell] = {}
    for cell in grid.cells():
        if cell.name in names:
            raise ValueError(f"{source}: two cells get the folder name {cell.name!r}; rename a named cell")
        if len(cell.name.encode()) > MAX_NAME_BYTES:
            raise ValueError(
                f"{source}: the cell folder name {cell.name[:60]!r}... is longer than "
                f"{MAX_NAME_BYTES} bytes; use fewer axes or named cells"
            )
        names[cell.name] = cell
        try:
            repro = grid.reproduction(cell)
            for algo in repro.algos:
                repro.config(algo, repro.seeds[0])
        except ValueError as err:
            raise ValueError(f"{source}: cell {cell.name!r}: {err}") from None
    return grid


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file (YAML); ValueError names the file and the fault."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"grid file {p} does not exist")
    try:
        data = load_yaml(p.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"grid file {p} is not valid YAML: {err}") from None
    return parse_grid(data, f"grid file {p}")


# -- running -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepResult:
    root: Path
    grid: Grid
    cells: list[SweepCell]
    outcomes: list[RunOutcome]
    rows: list[dict]
    wall_time_s: float

    @property
    def failed(self) -> list[RunOutcome]:
        return failed_outcomes(self.outcomes)

    @property
    def elsewhere(self) -> list[RunOutcome]:
        """The runs another process held (not run here) that are not complete yet."""
        return [
            o for o in self.outcomes if o.status == "in-use" and read_run_json(o.out_dir).get("status") != "complete"
        ]


def cell_dir(root: Path, cell: SweepCell) -> Path:
    """Where a sweep keeps one cell: `root/cells/<name>` (a reproduction folder)."""
    return Path(root) / "cells" / cell.name


def _check_root(root: Path) -> None:
    if (root / SWEEP_MANIFEST).exists():
        return
    if root.exists() and (not root.is_dir() or any(p.name != LOCK_NAME for p in root.iterdir())):
        raise FileExistsError(f"{root} exists and holds no sweep ({SWEEP_MANIFEST}); choose another --out")


def plan_sweep(
    root: Path,
    grid: Grid,
    tensorboard: Path | None = None,
) -> tuple[list[tuple[SweepCell, Reproduction]], list[RunTask], list[RunOutcome]]:
    """Every cell's reproduction and the runs still to do, seed-major over the grid; nothing is written.

    With `tensorboard`, each run to do logs into `tensorboard/<cell>/{algo}/seed_{k}`. Raises
    FileExistsError when `root` or a cell folder holds something else.
    """
    root = Path(root)
    _check_root(root)
    cells, todo, done = [], [], []
    for i, cell in enumerate(grid.cells()):
        repro = prepare_folder(cell_dir(root, cell), grid.reproduction(cell))
        cell_todo, cell_done = plan(cell_dir(root, cell), repro)
        if tensorboard is not None:
            cell_todo = with_tensorboard(cell_todo, Path(tensorboard) / cell.name)
        cells.append((cell, repro))
        todo += [(i, t) for t in cell_todo]
        done += cell_done
    seed_pos = {s: k for k, s in enumerate(grid.seeds)}
    todo.sort(key=lambda it: (seed_pos.get(it[1].seed, len(seed_pos)), it[0]))  # stable: algos stay in order
    return cells, [t for _, t in todo], done


def run_sweep(
    root: Path,
    grid: Grid,
    jobs: int | None = None,
    runner: Callable | None = None,
    progress: bool | None = None,
    backend: str | Backend = "local",
    address: str | None = None,
    tensorboard: Path | None = None,
) -> SweepResult:
    """Run (or resume) every cell of `grid` under `root`, then write sweep.csv and sweep.md.

    Backend and TensorBoard options as `sosrl.experiments.reproduce.reproduce` (TensorBoard folders
    `tensorboard/<cell>/{algo}/seed_{k}`). Raises ValueError, MissingExtraError or FileExistsError
    before any run starts; KeyboardInterrupt leaves every finished run and episode on disk.
    """
    t0 = time.perf_counter()
    root = Path(root)
    if tensorboard is not None:
        require_tensorboard()
    with sweep_lock(root):  # another sweep may be writing its manifests right now
        cells, todo, done = plan_sweep(root, grid, tensorboard)

    def write_manifests(engine: Backend) -> None:
        with sweep_lock(root):
            atomic_write_text(root / SWEEP_MANIFEST, json.dumps(grid.to_json(), indent=2))
            for k, (cell, repro) in enumerate(cells):
                with top_level_lock(cell_dir(root, cell)):
                    cells[k] = (cell, prepare_folder(cell_dir(root, cell), repro))  # what others added since
                    atomic_write_text(cell_dir(root, cell) / MANIFEST, json.dumps(cells[k][1].to_json(), indent=2))
        log.info(
            "sweep %s: %d cells, %d runs: %d complete already, %d to run on %s",
            root,
            len(cells),
            len(todo) + len(done),
            len(done),
            len(todo),
            engine.describe(),
        )

    outcomes = run_planned(todo, done, write_manifests, backend, jobs, address, runner, progress)
    rows = []
    with sweep_lock(root):  # the tables from the run folders as they are now (see top_level_lock)
        for cell, repro in cells:
            with top_level_lock(cell_dir(root, cell)):
                runs = summary_rows(cell_dir(root, cell), repro, outcomes_in(outcomes, cell_dir(root, cell)))
                write_summary_csv(runs, cell_dir(root, cell) / "summary.csv")
            rows += sweep_rows(cell, runs, len(repro.seeds))
        write_sweep_tables(root, grid, rows)
    return SweepResult(root, grid, [c for c, _ in cells], outcomes, rows, time.perf_counter() - t0)


def sweep_lock(root: Path) -> FolderLock:
    """The lock of a sweep folder itself (sweep.json, sweep.csv, sweep.md), as `top_level_lock` for a reproduction."""
    return FolderLock(root, what="sweep folder", wait=None)


def outcomes_in(outcomes: list[RunOutcome], folder: Path) -> list[RunOutcome]:
    folder = Path(folder).resolve()
    return [o for o in outcomes if Path(o.out_dir).resolve().is_relative_to(folder)]


# -- the table over the grid -----------------------------------------------------------------------------
def sweep_rows(cell: SweepCell, runs: list[dict], n_seeds: int) -> list[dict]:
    """Per algorithm of one cell: its axis values, run counts, and mean/std over seeds of SWEEP_METRICS."""
    spreads = aggregate(runs)
    out = []
    for algo in dict.fromkeys(r["algo"] for r in runs):
        s = spreads.get(algo, {})
        mine = [r for r in runs if r["algo"] == algo]
        row = {
            "cell": cell.name,
            "algo": algo,
            "overrides": json.dumps(cell.overrides, sort_keys=True),
            "filter": ",".join(sorted({r.get("filter") or "" for r in mine} - {""})),
            "seeds": n_seeds,
            "runs_complete": sum(1 for r in mine if r["status"] == "complete"),
        }
        # a scoped axis (ALGO:key) is blank in the other algorithms' rows: it does not apply to them
        row.update(
            {
                k: _cell_value(v) if ":" not in k or k.split(":", 1)[0] == algo else ""
                for k, v in cell.axis_values.items()
            }
        )
        for m in SWEEP_METRICS:
            spread = s.get(m, Spread.of([]))
            row[f"{m}_mean"], row[f"{m}_std"] = spread.mean, spread.std
        out.append(row)
    return out


def _cell_value(v):
    return json.dumps(v) if isinstance(v, (list, dict, bool)) or v is None else v


def sweep_columns(grid: Grid) -> list[str]:
    return (
        ["cell", "algo", *grid.axes, "filter", "seeds", "runs_complete"]
        + [f"{m}_{s}" for m in SWEEP_METRICS for s in ("mean", "std")]
        + ["overrides"]
    )


_MD_METRICS = {  # metric -> (column title, format of one number)
    "mean_return_last10": ("return, last 10", "{:.2f}"),
    "unsafe_steps": ("unsafe steps", "{:.1f}"),
    "violating_episodes": ("violating episodes", "{:.1f}"),
    "intervention_rate": ("intervention rate", "{:.2%}"),
    "uncertified_rate": ("uncertified rate", "{:.2%}"),
    "filter_time_ms_mean": ("filter ms/step", "{:.3f}"),
    "wall_time_s": ("wall time/run (s)", "{:.0f}"),
}


def _pm(mean: float, std: float, fmt: str) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    return f"{fmt.format(mean)} ± {fmt.format(std)}"


def render_sweep_md(grid: Grid, rows: list[dict]) -> str:
    seeds = ", ".join(map(str, grid.seeds))
    n_cells = len({r["cell"] for r in rows})
    lines = [
        "# Sweep",
        "",
        (
            f"{n_cells} cells x {len(grid.algos)} algorithms x {len(grid.seeds)} seeds ({seeds}), "
            f"{grid.episodes} episodes per run; mean ± std over seeds (sample std, 0 for one seed)."
        ),
        "",
    ]
    if grid.common:
        lines += ["Every cell: " + ", ".join(f"`{k}={v}`" for k, v in grid.common.items()), ""]
    head = ["cell", "algorithm", "runs", *(_MD_METRICS[m][0] for m in SWEEP_METRICS)]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"`{r['cell']}`", algo_label(r["algo"]), f"{r['runs_complete']}/{r['seeds']}"]
        # a pass-through filter neither intervenes nor certifies: its filter metrics are not shown
        cells += [
            "–"
            if r["filter"] == "none" and m in FILTER_METRICS
            else _pm(r[f"{m}_mean"], r[f"{m}_std"], _MD_METRICS[m][1])
            for m in SWEEP_METRICS
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        (
            "Metrics as in `summary.csv` (see `sosrl.experiments.summary`); runs: complete runs of the "
            "cell's seeds (an incomplete run counts with its finished episodes)."
        ),
        "",
    ]
    return "\n".join(lines)


def write_sweep_tables(root: Path, grid: Grid, rows: list[dict]) -> None:
    atomic_write_text(Path(root) / "sweep.csv", rows_to_csv(rows, sweep_columns(grid)))
    atomic_write_text(Path(root) / "sweep.md", render_sweep_md(grid, rows))


# -- command -------------------------------------------------------------------------------------------
