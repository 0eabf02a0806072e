"""The local backends: the runs one after the other in this process (`InProcess`), or in a spawn-context process
pool (`LocalPool`), and what every backend shares: the `Backend` base class (SIGTERM as Ctrl-C, progress bars fed
from the runs' run.json). See `sosrl.experiments.backends`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from typing import Self

from sosrl.experiments.summary import read_run_json
from sosrl.experiments.tasks import RunOutcome, RunTask, log_outcome, one_thread, run_task, single_thread_env

log = logging.getLogger(__name__)


def show_progress() -> bool:
    """Progress bars on a terminal, never under CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


class ProgressBars:
    """One tqdm bar per run, fed from the runs' run.json (the workers draw nothing)."""

    def __init__(self, tasks: list[RunTask], enabled: bool):
        self.tasks = tasks
        self.bars = []
        self._redirect = contextlib.nullcontext()
        if enabled and tasks:
            from tqdm import tqdm
            from tqdm.contrib.logging import logging_redirect_tqdm

            self.bars = [
                tqdm(
                    total=t.config.episodes,
                    desc=f"{t.algo} seed {t.seed}",
                    unit="ep",
                    position=i,
                    leave=True,
                    dynamic_ncols=True,
                )
                for i, t in enumerate(tasks)
            ]
            self._redirect = logging_redirect_tqdm()  # log lines above the bars, not through them

    def __enter__(self) -> Self:
        self._redirect.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.refresh()
        for bar in self.bars:
            bar.close()
        self._redirect.__exit__(None, None, None)

    def refresh(self) -> None:
        for task, bar in zip(self.tasks, self.bars):
            done = int(read_run_json(task.out_dir).get("episodes_done", 0))
            if done > bar.n:
                bar.update(done - bar.n)


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM (`kill`, a cluster scheduler's stop) stops the runs as Ctrl-C does; main thread only."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        old, installed = signal.signal(signal.SIGTERM, handler), True
    except ValueError:  # not the main thread: leave signals alone
        old, installed = None, False
    try:
        yield
    finally:
        if installed:
            signal.signal(signal.SIGTERM, old if old is not None else signal.SIG_DFL)


class Backend:
    """Runs RunTasks (see the module docstring); subclasses implement `_run`."""

    name = "backend"

    def describe(self) -> str:
        """Where the runs go, for the log."""
        return self.name

    def run(
        self, tasks: list[RunTask], runner: Callable | None = None, progress: bool | None = None
    ) -> list[RunOutcome]:
        """Run `tasks`; return their outcomes (in the order they ended). KeyboardInterrupt: see the module."""
        if not tasks:
            return []
        progress = show_progress() if progress is None else progress
        with sigterm_as_interrupt():
            return self._run(list(tasks), runner, progress)

    @contextlib.contextmanager
    def session(self):
        """Hold what the runs need (a Ray connection) for a block; nothing for the local backends.

        Entering it checks that the backend can run (e.g. connects to the cluster) before the caller
        writes anything.
        """
        yield self

    def _run(self, tasks, runner, progress):  # pragma: no cover - abstract
        raise NotImplementedError


class InProcess(Backend):
    """The runs one after the other in this process (`--jobs 1`); the runner draws its own progress bar."""

    name = "in-process"

    def describe(self) -> str:
        return "this process"

    def _run(self, tasks, runner, progress):
        outcomes = []
        for task in tasks:
            outcome = run_task(task, runner, progress)
            log_outcome(outcome)
            outcomes.append(outcome)
            if outcome.status == "interrupted":
                raise KeyboardInterrupt
        return outcomes


def _pool_worker_init() -> None:
    """Each pool worker: one thread; Ctrl-C interrupts only a running run (see _pool_worker_run)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    one_thread()


def _pool_worker_run(task: RunTask, runner: Callable | None) -> RunOutcome:
    def interrupt(signum, frame):
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # one interrupt is enough: let the run save
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    try:
        return run_task(task, runner, progress=False)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalPool(Backend):
    """A spawn-context process pool of `jobs` workers on this machine (the default backend).

    The runner must be picklable (a module-level function).
    """

    name = "local"

    def __init__(self, jobs: int):
        if jobs < 1:
            raise ValueError(f"--jobs must be a positive integer, got {jobs}")
        self.jobs = jobs

    def describe(self) -> str:
        return f"{self.jobs} local process{'' if self.jobs == 1 else 'es'}"

    def _run(self, tasks, runner, progress):
        outcomes: list[RunOutcome] = []
        ctx = multiprocessing.get_context("spawn")
        pool = cf.ProcessPoolExecutor(max_workers=self.jobs, mp_context=ctx, initializer=_pool_worker_init)
        futures: dict = {}
        with ProgressBars(tasks, progress) as bars:
            try:
                # the workers are spawned by submit() and inherit os.environ: one BLAS/OpenMP thread each
                # before they import numpy (sosrl's package import does, before the initializer runs)
                with single_thread_env():
                    futures = {pool.submit(_pool_worker_run, t, runner): t for t in tasks}
                pending = set(futures)
                while pending:
                    finished, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
                    bars.refresh()
                    for fut in finished:
                        task = futures[fut]
                        try:
                            outcome = fut.result()
                        except Exception as err:
                            outcome = RunOutcome(
                                task.algo, task.seed, task.out_dir, "failed", error=f"{type(err).__name__}: {err}"
                            )
                        log_outcome(outcome)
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
                pool.shutdown(wait=True, cancel_futures=True)
        return outcomes


def _interrupt_workers(pool: cf.ProcessPoolExecutor) -> None:
    """SIGINT to the busy workers (idle ones ignore it) when only this process was interrupted."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        if proc.is_alive():
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(proc.pid, signal.SIGINT)
