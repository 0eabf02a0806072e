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
over seeds of the key metrics (`SWEEP_METRICS`, each as `sosrl.experiments.summary` defines it).

The grid is validated before any run starts (`sosrl.experiments.sweep_grid`): unknown keys, empty axes or
cells, duplicate values or names, an axis key set elsewhere too, and every cell's configuration (bad config keys
or values) are errors that name what is wrong.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sosrl.experiments.backends import Backend, RunOutcome, RunsResult, RunTask
from sosrl.experiments.episode_logger import require_tensorboard
from sosrl.experiments.formatting import FILTER_METRICS
from sosrl.experiments.reproduce import (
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
from sosrl.experiments.sweep_grid import (  # noqa: F401 - part of this module's interface
    CELL_KEYS,
    GRID_KEYS,
    MAX_NAME_BYTES,
    Grid,
    SweepCell,
    load_grid,
    parse_grid,
)
from sosrl.io import atomic_write_text, rows_to_csv
from sosrl.lock import LOCK_NAME, FolderLock

log = logging.getLogger(__name__)

SWEEP_MANIFEST = "sweep.json"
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


# -- running -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepResult(RunsResult):
    root: Path
    grid: Grid
    cells: list[SweepCell]
    outcomes: list[RunOutcome]
    rows: list[dict]
    wall_time_s: float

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
