"""`sosrl reproduce`: the paper's comparison (DDPG, DDPG-QP, DDPG-SOSP) over seeds, with figures and a report.

Every algorithm runs on the same pendulum and, for a given seed, the same sequence of initial states,
into `DIR/runs/{algo}/seed_{k}/` (the result folders of `sosrl.experiments.runner.run`). Runs go in
parallel over local cores (one process per run, one torch thread each). Running the same command again
skips the finished runs and resumes the others; a reproduction is defined by its episodes, learning
recipe (`--recipe`, the same for every algorithm) and `--set` overrides (`DIR/reproduction.json`), and
more seeds or algorithms may be added to it later. Then the references (`DIR/reference.csv`,
`DIR/reference.json`: the system's reference controller from every run's initial states;
`DIR/kernel.json`, `DIR/kernel.npz`: the true plant's viability kernel), `DIR/summary.csv`,
`DIR/figures/*.png` and `DIR/report.md` are written from the result folders.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import json
import logging
import multiprocessing
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sosrl.experiments.results import atomic_write_text
from sosrl.experiments.summary import (
    ALGOS,
    algo_label,
    read_run_json,
    run_dir_for,
    summarize_reproduction,
    write_summary_csv,
)

log = logging.getLogger(__name__)

HELP = "run DDPG, DDPG-QP and DDPG-SOSP over seeds; write summary.csv, figures and report.md"
MANIFEST = "reproduction.json"
#: `--quick`: one seed, a few episodes: the whole pipeline in a few minutes
QUICK = {"seeds": 1, "episodes": 6}
DEFAULTS = {"seeds": 3, "episodes": 150}
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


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
        from sosrl.experiments.config import DEFAULT_RECIPE, RECIPES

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
        from sosrl.experiments.config import make_config

        return make_config(algo, seed=seed, episodes=self.episodes, overrides=self.overrides_for(algo),
                           recipe=self.recipe)

    def identity(self) -> dict:
        """What must agree for two invocations to be the same reproduction."""
        return json.loads(json.dumps({"episodes": self.episodes, "recipe": self.recipe, "overrides": self.overrides},
                                     sort_keys=True))

    def to_json(self) -> dict:
        return {"algos": list(self.algos), "seeds": list(self.seeds), "episodes": self.episodes,
                "recipe": self.recipe, "overrides": self.overrides, "quick": self.quick}

    def merged(self, other: Reproduction) -> Reproduction:
        """This reproduction extended by `other`'s algorithms and seeds (same identity)."""
        algos = tuple(a for a in ALGOS if a in self.algos or a in other.algos)
        seeds = tuple(sorted(set(self.seeds) | set(other.seeds)))
        return Reproduction(algos, seeds, self.episodes, dict(self.overrides), self.quick and other.quick,
                            self.recipe)


@dataclass(frozen=True)
class RunTask:
    algo: str
    seed: int
    out_dir: Path
    config: object  # RunConfig


@dataclass(frozen=True)
class RunOutcome:
    """How one run of a reproduction ended: "complete", "skipped" (complete before), "interrupted", "failed"."""

    algo: str
    seed: int
    out_dir: Path
    status: str
    wall_time_s: float = 0.0
    episodes_done: int = 0
    error: str = ""


@dataclass(frozen=True)
class ReproductionResult:
    root: Path
    reproduction: Reproduction
    outcomes: list[RunOutcome]
    summary_rows: list[dict]
    figures: dict[str, Path]
    figure_notes: list[str]
    report_path: Path
    wall_time_s: float

    @property
    def failed(self) -> list[RunOutcome]:
        return [o for o in self.outcomes if o.status not in ("complete", "skipped")]


# -- the reproduction folder ---------------------------------------------------------------------------
def load_manifest(root: Path) -> Reproduction | None:
    path = Path(root) / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        # a manifest written before recipes existed holds a run of the paper's recipe
        return Reproduction(tuple(data["algos"]), tuple(int(s) for s in data["seeds"]), int(data["episodes"]),
                            dict(data.get("overrides", {})), bool(data.get("quick", False)),
                            str(data.get("recipe", "paper")))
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
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise FileExistsError(f"{root} exists and holds no reproduction ({MANIFEST}); choose another --out")
        return wanted
    if old.identity() != wanted.identity():
        diffs = [f"{k}: {old.identity()[k]!r} there, {wanted.identity()[k]!r} now"
                 for k in ("episodes", "recipe", "overrides") if old.identity()[k] != wanted.identity()[k]]
        raise FileExistsError(f"{root} holds a different reproduction ({'; '.join(diffs)}); it is left "
                              f"untouched: rerun with the same settings to resume it, or choose another --out")
    return old.merged(wanted)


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
                    f"{cfg.config_hash}); the code's defaults may have changed: choose another --out")
            if meta.get("status") == "complete" and meta.get("config_hash") == cfg.config_hash:
                done.append(RunOutcome(algo, seed, out, "skipped", float(meta.get("wall_time_s", 0.0)),
                                       int(meta.get("episodes_done", repro.episodes))))
            else:
                todo.append(RunTask(algo, seed, out, cfg))
    return todo, done


# -- running -------------------------------------------------------------------------------------------
def _default_runner():
    from sosrl.experiments.runner import run

    return run


def run_task(task: RunTask, runner: Callable | None = None, progress: bool = False) -> RunOutcome:
    """One run with resume; failures become a "failed" outcome (the other runs go on)."""
    runner = runner or _default_runner()
    try:
        result = runner(task.config, task.out_dir, resume=True, progress=progress)
    except KeyboardInterrupt:
        meta = read_run_json(task.out_dir)
        return RunOutcome(task.algo, task.seed, task.out_dir, "interrupted", float(meta.get("wall_time_s", 0.0)),
                          int(meta.get("episodes_done", 0)))
    except Exception as err:  # noqa: BLE001 - one broken run must not lose the others
        log.debug("%s seed %d failed:\n%s", task.algo, task.seed, traceback.format_exc())
        meta = read_run_json(task.out_dir)
        return RunOutcome(task.algo, task.seed, task.out_dir, "failed", float(meta.get("wall_time_s", 0.0)),
                          int(meta.get("episodes_done", 0)), f"{type(err).__name__}: {err}")
    return RunOutcome(task.algo, task.seed, task.out_dir, result.status, float(result.wall_time_s),
                      len(result.episodes))


def _worker_init() -> None:
    """Each worker: one thread for BLAS and torch; Ctrl-C interrupts only a running run (see _worker_run)."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    torch.set_num_threads(1)


def _worker_run(task: RunTask, runner: Callable | None) -> RunOutcome:
    def interrupt(signum, frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # one interrupt is enough: let the run save
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    try:
        return run_task(task, runner, progress=False)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _single_thread_env():
    """Spawned workers inherit os.environ: one BLAS/OpenMP thread each before numpy is imported there."""
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: "1" for v in _THREAD_VARS})
    try:
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


def show_progress() -> bool:
    """Progress bars on a terminal, never under CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


class _ProgressBars:
    """One tqdm bar per run, fed from the runs' run.json (the workers draw nothing)."""

    def __init__(self, tasks: list[RunTask], enabled: bool):
        self.tasks = tasks
        self.bars = []
        if enabled:
            from tqdm import tqdm

            self.bars = [tqdm(total=t.config.episodes, desc=f"{t.algo} seed {t.seed}", unit="ep", position=i,
                              leave=True, dynamic_ncols=True) for i, t in enumerate(tasks)]

    def refresh(self) -> None:
        for task, bar in zip(self.tasks, self.bars):
            done = int(read_run_json(task.out_dir).get("episodes_done", 0))
            if done > bar.n:
                bar.update(done - bar.n)

    def close(self) -> None:
        self.refresh()
        for bar in self.bars:
            bar.close()


def execute(tasks: list[RunTask], jobs: int = 1, runner: Callable | None = None,
            progress: bool | None = None) -> list[RunOutcome]:
    """Run the tasks: in this process when jobs == 1, else on a spawn-context process pool of `jobs`.

    `runner(config, out_dir, resume=True, progress=bool)` defaults to `sosrl.experiments.runner.run`;
    with jobs > 1 it must be picklable (a module-level function). KeyboardInterrupt stops the running
    runs at their last finished episode (each saves its own folder) and is raised again.
    """
    progress = show_progress() if progress is None else progress
    outcomes: list[RunOutcome] = []
    if not tasks:
        return outcomes
    if jobs <= 1:
        for task in tasks:
            outcome = run_task(task, runner, progress)
            _log_outcome(outcome)
            outcomes.append(outcome)
            if outcome.status == "interrupted":
                raise KeyboardInterrupt
        return outcomes
    ctx = multiprocessing.get_context("spawn")
    bars = _ProgressBars(tasks, progress)
    redirect = contextlib.nullcontext()
    if bars.bars:  # log lines above the bars, not through them
        from tqdm.contrib.logging import logging_redirect_tqdm

        redirect = logging_redirect_tqdm()
    with _single_thread_env():
        pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init)
    futures: dict = {}
    try:
        redirect.__enter__()
        futures = {pool.submit(_worker_run, t, runner): t for t in tasks}
        pending = set(futures)
        while pending:
            finished, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            bars.refresh()
            for fut in finished:
                task = futures[fut]
                try:
                    outcome = fut.result()
                except Exception as err:  # noqa: BLE001 - the worker process died
                    outcome = RunOutcome(task.algo, task.seed, task.out_dir, "failed",
                                         error=f"{type(err).__name__}: {err}")
                _log_outcome(outcome)
                outcomes.append(outcome)
        if any(o.status == "interrupted" for o in outcomes):
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        log.warning("interrupted: stopping the running runs at their last finished episode")
        for fut in futures:
            fut.cancel()
        _interrupt_workers(pool)
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        bars.close()
        redirect.__exit__(None, None, None)
        pool.shutdown(wait=True, cancel_futures=True)
    return outcomes


def _interrupt_workers(pool: cf.ProcessPoolExecutor) -> None:
    """SIGINT to the busy workers (idle ones ignore it) when only this process was interrupted."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        if proc.is_alive():
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(proc.pid, signal.SIGINT)


def _log_outcome(o: RunOutcome) -> None:
    text = f"{algo_label(o.algo)} seed {o.seed}: {o.status}, {o.episodes_done} episodes, {o.wall_time_s:.1f} s"
    (log.error if o.status == "failed" else log.info)(text + (f" ({o.error})" if o.error else ""))


def reproduce(root: Path, wanted: Reproduction, jobs: int | None = None, runner: Callable | None = None,
              progress: bool | None = None) -> ReproductionResult:
    """Run (or resume) a reproduction into `root`, then write summary.csv, figures/ and report.md.

    Raises ValueError on a bad setting and FileExistsError on a folder holding something else, both
    before any run starts; KeyboardInterrupt leaves every finished run and episode on disk.
    """
    from sosrl.experiments.reference import evaluate_reference, write_kernel
    from sosrl.experiments.report import write_report
    from sosrl.plots.aggregate import make_figures

    t0 = time.perf_counter()
    root = Path(root)
    repro = prepare_folder(root, wanted)
    todo, done = plan(root, repro)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    atomic_write_text(root / MANIFEST, json.dumps(repro.to_json(), indent=2))
    log.info("%d runs in %s: %d complete already, %d to run on %d process%s", len(todo) + len(done), root,
             len(done), len(todo), jobs, "" if jobs == 1 else "es")
    outcomes = done + execute(todo, jobs, runner, progress)
    reference = evaluate_reference(root, list(repro.algos), list(repro.seeds))
    if reference is not None:
        log.info("reference (%s): mean return %.3f over %d seeds", reference.controller, reference.mean_return,
                 len(reference.seeds))
    if "ddpg-sosp" in repro.algos and write_kernel(root) is None:
        log.info("no run config yet: viability kernel files not written")
    rows = summarize_reproduction(root, list(repro.algos), list(repro.seeds))
    ended = {(o.algo, o.seed): o.status for o in outcomes}
    for row in rows:  # a run that failed before writing run.json is "failed", not "missing"
        if row["status"] != "complete" and ended.get((row["algo"], row["seed"])) == "failed":
            row["status"] = "failed"
    write_summary_csv(rows, root / "summary.csv")
    figures = make_figures(root, root / "figures")
    for note in figures.notes:
        log.info("figures: %s", note)
    report = write_report(root, rows, figures, repro, outcomes)
    return ReproductionResult(root, repro, outcomes, rows, figures.paths, figures.notes, report,
                              time.perf_counter() - t0)


# -- command -------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="reproduction folder (created, or resumed)")
    parser.add_argument("--seeds", type=int, default=None,
                        help=f"number of seeds, 0..N-1 (default {DEFAULTS['seeds']}; --quick: {QUICK['seeds']})")
    parser.add_argument("--episodes", type=int, default=None,
                        help=f"episodes per run (default {DEFAULTS['episodes']}; --quick: {QUICK['episodes']})")
    parser.add_argument("--jobs", type=int, default=None, help="parallel runs (default: the number of cores)")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK['seeds']} seed, {QUICK['episodes']} episodes: the whole pipeline in minutes")
    parser.add_argument("--algos", default=",".join(ALGOS), help=f"comma-separated subset of {','.join(ALGOS)}")
    from sosrl.experiments.config import DEFAULT_RECIPE, RECIPES

    parser.add_argument("--recipe", default=None, choices=tuple(RECIPES),
                        help=f"learning recipe of every algorithm (default {DEFAULT_RECIPE}; 'paper': the paper's "
                             "DDPG settings, to rerun the published experiment)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for every run (repeatable); ALGO:KEY=VALUE for one algorithm")
    parser.add_argument("--resume", action="store_true",
                        help="continue the reproduction in --out (the default whenever its settings match)")


def settings_from_args(args: argparse.Namespace) -> Reproduction:
    from sosrl.experiments.config import parse_overrides

    preset = QUICK if args.quick else DEFAULTS
    n_seeds = preset["seeds"] if args.seeds is None else args.seeds
    episodes = preset["episodes"] if args.episodes is None else args.episodes
    if n_seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {n_seeds}")
    algos = tuple(dict.fromkeys(a.strip() for a in args.algos.split(",") if a.strip()))
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be a positive integer, got {args.jobs}")
    return Reproduction(algos, tuple(range(n_seeds)), episodes, parse_overrides(args.overrides), args.quick,
                        getattr(args, "recipe", None))


def run(args: argparse.Namespace) -> int:
    wanted = settings_from_args(args)
    if args.resume and load_manifest(args.out) is None:
        raise ValueError(f"--resume: {args.out} holds no reproduction ({MANIFEST})")
    try:
        result = reproduce(args.out, wanted, jobs=args.jobs)
    except KeyboardInterrupt:
        print(f"sosrl reproduce: interrupted; finished runs and episodes are saved in {args.out}: "
              f"run the same command again to finish", file=sys.stderr)
        return 130
    print(f"report:  {result.report_path}")
    print(f"summary: {result.root / 'summary.csv'}")
    print(f"figures: {len(result.figures)} in {result.root / 'figures'}")
    if result.failed:
        for o in result.failed:
            print(f"sosrl reproduce: {o.algo} seed {o.seed} {o.status}: {o.error or 'see the log'}",
                  file=sys.stderr)
        return 1
    return 0
