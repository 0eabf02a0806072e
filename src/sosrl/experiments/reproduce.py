"""`sosrl reproduce`: the paper's comparison (DDPG, DDPG-QP, DDPG-SOSP) over seeds, with figures and a report.

Every algorithm runs on the same pendulum and, for a given seed, the same sequence of initial states,
into `DIR/runs/{algo}/seed_{k}/` (the result folders of `sosrl.experiments.runner.run`). Runs go in
parallel over local cores (one process per run, one torch thread each), or as Ray tasks on a local
instance or a cluster (`--backend ray`, see `sosrl.experiments.backends`). Running the same command again
skips the finished runs and resumes the others; a reproduction is defined by its episodes, learning
recipe (`--recipe`, the same for every algorithm) and `--set` overrides (`DIR/reproduction.json`), and
more seeds or algorithms may be added to it later. Then the references (`DIR/reference.csv`,
`DIR/reference.json`: the system's reference controller from every run's initial states;
`DIR/kernel.json`, `DIR/kernel.npz`: the true plant's viability kernel), `DIR/summary.csv`, the figures'
inputs (`DIR/figure_inputs.json`, `DIR/phase.npz`, `DIR/step_metrics.npz`, `sosrl.experiments.figure_data`),
`DIR/figures/*.png` and `DIR/report.md` are written from the result folders.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sosrl.experiments.backends import (
    Backend,
    RunOutcome,
    RunsResult,
    RunTask,
    make_backend,
    run_task,  # noqa: F401 - part of this module's interface
    show_progress,  # noqa: F401 - part of this module's interface
)
from sosrl.experiments.config import ALGOS, DEFAULT_RECIPE, RECIPES, make_config
from sosrl.experiments.summary import read_run_json, run_dir_for, summarize_reproduction
from sosrl.lock import LOCK_NAME, FolderLock

log = logging.getLogger(__name__)

MANIFEST = "reproduction.json"
#: `--quick`: one seed, a few episodes: the whole pipeline in a few minutes
QUICK = {"seeds": 1, "episodes": 6}
DEFAULTS = {"seeds": 3, "episodes": 150}


@dataclass(frozen=True)
class Reproduction:
    """What a reproduction runs: algorithms x seeds, each for `episodes` episodes of `recipe` with `overrides`.

    `recipe` names the learning recipe (experiments.config.RECIPES) of every algorithm; None is the
    default recipe. `overrides` maps config keys to values for every algorithm; a key `ALGO:key`
    applies to ALGO only (e.g. `ddpg-qp:filter.gamma_b`).
    """

    algos: tuple[str, ...] = ALGOS
    seeds: tuple[int, ...] = (0, 1, 2)
    episodes: int = 150
    overrides: dict = field(default_factory=dict)
    quick: bool = False
    recipe: str | None = None

    def __post_init__(self) -> None:
        if self.recipe is None:
            object.__setattr__(self, "recipe", DEFAULT_RECIPE)
        if self.recipe not in RECIPES:
            raise ValueError(f"unknown recipe {self.recipe!r}; choose from {', '.join(RECIPES)}")
        if not self.algos:
            raise ValueError("--algos names no algorithm")
        for a in self.algos:
            if a not in ALGOS:
                raise ValueError(f"unknown algorithm {a!r}; choose from {', '.join(ALGOS)}")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {list(self.seeds)}")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be a positive integer, got {self.episodes}")
        for key in self.overrides:
            prefix = key.split(":", 1)[0] if ":" in key else None
            if prefix is not None and prefix not in ALGOS:
                raise ValueError(f"override {key!r}: {prefix!r} is not an algorithm ({', '.join(ALGOS)})")

    def overrides_for(self, algo: str) -> dict:
        """The overrides that apply to one algorithm (scoped `ALGO:key` ones win over global ones)."""
        out = {k: v for k, v in self.overrides.items() if ":" not in k}
        out.update({k.split(":", 1)[1]: v for k, v in self.overrides.items() if k.startswith(f"{algo}:")})
        return out

    def config(self, algo: str, seed: int):
        """The resolved RunConfig of one run (raises ValueError on a bad override)."""
        return make_config(
            algo, seed=seed, episodes=self.episodes, overrides=self.overrides_for(algo), recipe=self.recipe
        )

    def identity(self) -> dict:
        """What must agree for two invocations to be the same reproduction."""
        return json.loads(
            json.dumps({"episodes": self.episodes, "recipe": self.recipe, "overrides": self.overrides}, sort_keys=True)
        )

    def to_json(self) -> dict:
        return {
            "algos": list(self.algos),
            "seeds": list(self.seeds),
            "episodes": self.episodes,
            "recipe": self.recipe,
            "overrides": self.overrides,
            "quick": self.quick,
        }

    def merged(self, other: Reproduction) -> Reproduction:
        """This reproduction extended by `other`'s algorithms and seeds (same identity)."""
        algos = tuple(a for a in ALGOS if a in self.algos or a in other.algos)
        seeds = tuple(sorted(set(self.seeds) | set(other.seeds)))
        return Reproduction(algos, seeds, self.episodes, dict(self.overrides), self.quick and other.quick, self.recipe)


@dataclass(frozen=True)
class ReproductionResult(RunsResult):
    root: Path
    reproduction: Reproduction
    outcomes: list[RunOutcome]
    summary_rows: list[dict]
    figures: dict[str, Path]
    figure_notes: list[str]
    report_path: Path
    wall_time_s: float

    @property
    def elsewhere(self) -> list[RunOutcome]:
        """The runs another process held (not run here) that were not complete when the summary was written."""
        return runs_elsewhere(self.outcomes, self.summary_rows)


def runs_elsewhere(outcomes: list[RunOutcome], rows: list[dict]) -> list[RunOutcome]:
    """The "in-use" outcomes whose summary row (`rows`, summary.csv's) is not complete."""
    complete = {(r["algo"], int(r["seed"])) for r in rows if r.get("status") == "complete"}
    return [o for o in outcomes if o.status == "in-use" and (o.algo, o.seed) not in complete]


# -- the reproduction folder ---------------------------------------------------------------------------
def load_manifest(root: Path) -> Reproduction | None:
    path = Path(root) / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        # a manifest written before recipes existed holds a run of the paper's recipe
        return Reproduction(
            tuple(data["algos"]),
            tuple(int(s) for s in data["seeds"]),
            int(data["episodes"]),
            dict(data.get("overrides", {})),
            bool(data.get("quick", False)),
            str(data.get("recipe", "paper")),
        )
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{path} is not a reproduction manifest ({err}); choose another --out") from None


def prepare_folder(root: Path, wanted: Reproduction) -> Reproduction:
    """Check `root` can hold `wanted` and return the reproduction it will hold (old runs plus new ones).

    Raises FileExistsError when `root` is a non-empty folder that is not a reproduction, or holds a
    reproduction with other episodes or overrides.
    """
    root = Path(root)
    old = load_manifest(root)
    if old is None:
        if root.exists() and (not root.is_dir() or any(p.name != LOCK_NAME for p in root.iterdir())):
            raise FileExistsError(f"{root} exists and holds no reproduction ({MANIFEST}); choose another --out")
        return wanted
    if old.identity() != wanted.identity():
        diffs = [
            f"{k}: {old.identity()[k]!r} there, {wanted.identity()[k]!r} now"
            for k in ("episodes", "recipe", "overrides")
            if old.identity()[k] != wanted.identity()[k]
        ]
        raise FileExistsError(
            f"{root} holds a different reproduction ({'; '.join(diffs)}); it is left "
            f"untouched: rerun with the same settings to resume it, or choose another --out"
        )
    return old.merged(wanted)


def top_level_lock(root: Path) -> FolderLock:
    """The lock of a reproduction folder itself, for its own files (manifest, summary, references, figures,
    report), waited for as long as it takes.

    Two reproductions in one folder share the runs (each run's own folder lock gives a run to one of them)
    and take turns at the top-level files: each writes them all from the result folders as they are when
    its turn comes, so the one that finishes last leaves them complete and consistent.
    """
    return FolderLock(root, what="reproduction folder", wait=None)


def plan(root: Path, repro: Reproduction) -> tuple[list[RunTask], list[RunOutcome]]:
    """Resolve every run's config (all errors before any work) and split them into to-do and done.

    A run is done when its run.json says "complete" with this config's hash. A run folder holding
    another config raises FileExistsError.
    """
    todo, done = [], []
    # seed-major: a reproduction stopped part-way holds whole seeds (every algorithm), not whole algorithms
    for seed in repro.seeds:
        for algo in repro.algos:
            cfg = repro.config(algo, seed)
            out = run_dir_for(root, algo, seed)
            meta = read_run_json(out)
            if meta and meta.get("config_hash") not in (None, cfg.config_hash):
                raise FileExistsError(
                    f"{out} holds a run of another configuration (config {meta.get('config_hash')}, now "
                    f"{cfg.config_hash}); the code's defaults may have changed: choose another --out"
                )
            if meta.get("status") == "complete" and meta.get("config_hash") == cfg.config_hash:
                done.append(
                    RunOutcome(
                        algo,
                        seed,
                        out,
                        "skipped",
                        float(meta.get("wall_time_s", 0.0)),
                        int(meta.get("episodes_done", repro.episodes)),
                    )
                )
            else:
                todo.append(RunTask(algo, seed, out, cfg))
    return todo, done


# -- running -------------------------------------------------------------------------------------------
def with_tensorboard(tasks: list[RunTask], tensorboard: Path | None) -> list[RunTask]:
    """The tasks with their TensorBoard folders `tensorboard/{algo}/seed_{k}` (unchanged when None)."""
    if tensorboard is None:
        return tasks
    return [dataclasses.replace(t, tensorboard_dir=Path(tensorboard) / t.algo / f"seed_{t.seed}") for t in tasks]


def execute(
    tasks: list[RunTask],
    jobs: int = 1,
    runner: Callable | None = None,
    progress: bool | None = None,
    backend: Backend | None = None,
) -> list[RunOutcome]:
    """Run the tasks on `backend` (default: in this process when jobs == 1, else a local pool of `jobs`).

    `runner(config, out_dir, resume=True, progress=bool)` defaults to `sosrl.experiments.runner.run`;
    on a pool or Ray it must be picklable (a module-level function). KeyboardInterrupt stops the running
    runs at their last finished episode (each saves its own folder) and is raised again.
    """
    backend = backend or make_backend("local", jobs, n_tasks=len(tasks))
    return backend.run(tasks, runner, progress)


def resolve_backend(backend: str | Backend, jobs: int | None, address: str | None, n_tasks: int) -> Backend:
    """A Backend instance as given, or the one named ("local", "ray") for `n_tasks` runs."""
    if isinstance(backend, Backend):
        return backend
    return make_backend(backend, jobs, address, n_tasks=n_tasks)


def run_planned(
    todo: list[RunTask],
    done: list[RunOutcome],
    before_runs: Callable[[Backend], None],
    backend: str | Backend = "local",
    jobs: int | None = None,
    address: str | None = None,
    runner: Callable | None = None,
    progress: bool | None = None,
) -> list[RunOutcome]:
    """Run the planned tasks on the backend (as `resolve_backend`); the outcomes of `done` and of the runs.

    `before_runs(engine)` writes the manifests once the backend is ready (a Ray cluster reachable) and before
    any run starts. KeyboardInterrupt as `execute`.
    """
    engine = resolve_backend(backend, jobs, address, len(todo))
    with engine.session() if todo else contextlib.nullcontext():
        before_runs(engine)
        return done + execute(todo, runner=runner, progress=progress, backend=engine)


def summary_rows(root: Path, repro: Reproduction, outcomes: list[RunOutcome]) -> list[dict]:
    """summary.csv's rows for a reproduction folder; a run that failed before writing run.json is "failed"."""
    rows = summarize_reproduction(root, list(repro.algos), list(repro.seeds))
    ended = {(o.algo, o.seed): o.status for o in outcomes}
    for row in rows:
        if row["status"] != "complete" and ended.get((row["algo"], row["seed"])) == "failed":
            row["status"] = "failed"
    return rows
