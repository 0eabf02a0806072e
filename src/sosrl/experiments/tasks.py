"""One run of a reproduction or a sweep as a task: `RunTask` in, `RunOutcome` out (`run_task`), and the worker set-up
every backend gives a run (one BLAS/OpenMP thread and one torch thread, `THREAD_VARS`).

`run_task` holds the run folder's lock (`sosrl.lock.FolderLock`) for the run: a run whose folder another process
holds is not run twice but reported "in-use"; a failure becomes a "failed" outcome, an interrupt "interrupted".
"""

from __future__ import annotations

import contextlib
import logging
import os
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sosrl.experiments.episode_logger import TensorBoardLogger
from sosrl.experiments.summary import algo_label, read_run_json
from sosrl.lock import FolderInUseError, FolderLock

log = logging.getLogger(__name__)

#: environment variables that fix the BLAS/OpenMP threads of a worker (set before numpy is imported there)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
#: outcomes that are not failures: run here, complete before, or run by another process
NOT_FAILED = ("complete", "skipped", "in-use")


@dataclass(frozen=True)
class RunTask:
    """One run of a reproduction: its algorithm, seed, result folder and resolved RunConfig.

    `tensorboard_dir`, when set, is where the run logs its per-episode scalars (`--tensorboard`).
    """

    algo: str
    seed: int
    out_dir: Path
    config: Any  # RunConfig
    tensorboard_dir: Path | None = None


@dataclass(frozen=True)
class RunOutcome:
    """How one run of a reproduction ended: "complete", "skipped" (complete before), "interrupted", "failed",
    or "in-use" (its folder was held by another process, which runs it: not run here)."""

    algo: str
    seed: int
    out_dir: Path
    status: str
    wall_time_s: float = 0.0
    episodes_done: int = 0
    error: str = ""


def failed_outcomes(outcomes: list[RunOutcome]) -> list[RunOutcome]:
    """The outcomes that failed or were interrupted (not complete, skipped or run elsewhere)."""
    return [o for o in outcomes if o.status not in NOT_FAILED]


class RunsResult:
    """What the result of many runs (a reproduction, a sweep) answers from its `outcomes`."""

    outcomes: list[RunOutcome]

    @property
    def failed(self) -> list[RunOutcome]:
        """The runs that failed or were interrupted."""
        return failed_outcomes(self.outcomes)


def _default_runner():
    from sosrl.experiments.runner import run

    return run


def outcome_from_folder(task: RunTask, status: str, error: str = "") -> RunOutcome:
    """The outcome `status` of a task with the wall time and episodes its run.json records."""
    meta = read_run_json(task.out_dir)
    return RunOutcome(
        task.algo,
        task.seed,
        task.out_dir,
        status,
        float(meta.get("wall_time_s", 0.0)),
        int(meta.get("episodes_done", 0)),
        error,
    )


def run_task(task: RunTask, runner: Callable | None = None, progress: bool = False) -> RunOutcome:
    """One run with resume; failures become a "failed" outcome (the other runs go on).

    `runner(config, out_dir, resume=True, progress=bool[, episode_logger=...])` defaults to
    `sosrl.experiments.runner.run`; `episode_logger` is passed only when the task has a TensorBoard folder.
    The run folder's lock is held around the runner: a folder held by another process (another
    reproduction, sweep or `sosrl train`, on any node) is not run here: outcome "in-use"; a run that
    another process completed since the plan is "skipped".
    """
    try:
        # a pool or Ray worker's own command line says nothing: the lock file names the run instead
        with FolderLock(task.out_dir, command=f"the {task.algo} seed {task.seed} run of a reproduction or sweep"):
            meta = read_run_json(task.out_dir)
            if meta.get("status") == "complete" and meta.get("config_hash") == task.config.config_hash:
                return outcome_from_folder(task, "skipped")
            return _run_task(task, runner, progress)
    except FolderInUseError as err:
        return RunOutcome(task.algo, task.seed, task.out_dir, "in-use", error=str(err))


def _run_task(task: RunTask, runner: Callable | None, progress: bool) -> RunOutcome:
    runner = runner or _default_runner()
    kwargs = {}
    tb = None
    try:
        if task.tensorboard_dir is not None:
            tb = kwargs["episode_logger"] = TensorBoardLogger(task.tensorboard_dir)
        result = runner(task.config, task.out_dir, resume=True, progress=progress, **kwargs)
    except KeyboardInterrupt:
        return outcome_from_folder(task, "interrupted")
    except Exception as err:
        log.debug("%s seed %d failed:\n%s", task.algo, task.seed, traceback.format_exc())
        return outcome_from_folder(task, "failed", f"{type(err).__name__}: {err}")
    finally:
        if tb is not None:
            tb.close()
    return RunOutcome(
        task.algo, task.seed, task.out_dir, result.status, float(result.wall_time_s), len(result.episodes)
    )


def log_outcome(o: RunOutcome) -> None:
    if o.status == "in-use":
        log.warning("%s seed %d: not run here: %s", algo_label(o.algo), o.seed, o.error)
        return
    text = f"{algo_label(o.algo)} seed {o.seed}: {o.status}, {o.episodes_done} episodes, {o.wall_time_s:.1f} s"
    (log.error if o.status == "failed" else log.info)(text + (f" ({o.error})" if o.error else ""))


# -- worker set-up, shared by the pool and Ray -----------------------------------------------------------
def one_thread() -> None:
    """One BLAS/OpenMP thread (for libraries loaded from now on) and one torch thread."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    import torch

    torch.set_num_threads(1)


@contextlib.contextmanager
def single_thread_env(extra: dict[str, str] | None = None):
    """Processes started inside inherit one BLAS/OpenMP thread (and `extra`); os.environ is restored after."""
    values = {**dict.fromkeys(THREAD_VARS, "1"), **(extra or {})}
    saved = {v: os.environ.get(v) for v in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old
