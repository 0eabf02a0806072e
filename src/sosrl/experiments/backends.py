"""Execution backends for reproductions and sweeps: in this process, a local process pool, or Ray tasks.

A backend runs a list of `RunTask`s (one (algorithm, seed) run each, into its own result folder) and
returns one `RunOutcome` per task. Every backend

- gives each run one BLAS/OpenMP thread and one torch thread (`THREAD_VARS`, `torch.set_num_threads(1)`);
- starts the runs in the order given (the callers plan them seed-major, so a stopped reproduction holds
  whole seeds) with at most `jobs` running at once;
- on KeyboardInterrupt (Ctrl-C, or SIGTERM to this process) stops the running runs at their last
  finished episode (each saves its own folder), waits for them, and raises KeyboardInterrupt again;
- holds each run folder's lock (`sosrl.lock.FolderLock`) for the run (`run_task`): a run whose folder
  another process holds is not run twice but reported "in-use".

Which runs are complete and which are resumed is decided before, from the result folders alone
(`sosrl.experiments.reproduce.plan`), so every backend resumes the same way: a run is always called
with `resume=True` and continues from its checkpoint.

`RayBackend` runs each run as a Ray task with `num_cpus=1`: on a local Ray instance that it starts (and
shuts down) itself, or on an existing cluster given by its address. Ray is an optional dependency
(`pip install 'sosrl[ray]'`), imported only when this backend is built.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import pickle
import signal
import socket
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from sosrl.experiments.episode_logger import TensorBoardLogger
from sosrl.experiments.summary import algo_label, read_run_json
from sosrl.extras import require
from sosrl.lock import FolderInUseError, FolderLock

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
#: environment variables that fix the BLAS/OpenMP threads of a worker (set before numpy is imported there)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class RunTask:
    """One run of a reproduction: its algorithm, seed, result folder and resolved RunConfig.

    `tensorboard_dir`, when set, is where the run logs its per-episode scalars (`--tensorboard`).
    """

    algo: str
    seed: int
    out_dir: Path
    config: object  # RunConfig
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


def _default_runner():
    from sosrl.experiments.runner import run

    return run


def _outcome_from_folder(task: RunTask, status: str, error: str = "") -> RunOutcome:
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
                return _outcome_from_folder(task, "skipped")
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
        return _outcome_from_folder(task, "interrupted")
    except Exception as err:
        log.debug("%s seed %d failed:\n%s", task.algo, task.seed, traceback.format_exc())
        return _outcome_from_folder(task, "failed", f"{type(err).__name__}: {err}")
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
def _one_thread() -> None:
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


def show_progress() -> bool:
    """Progress bars on a terminal, never under CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


class _ProgressBars:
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
def _sigterm_as_interrupt():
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


# -- backends ------------------------------------------------------------------------------------------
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
        with _sigterm_as_interrupt():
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
    _one_thread()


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
        with _ProgressBars(tasks, progress) as bars:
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


def _ray_run_task(task: RunTask, runner_blob: bytes | None, driver_path: list[str]) -> RunOutcome:
    """The body of one Ray task: the pool's worker set-up, then the run.

    A custom runner arrives pickled: it is loaded after the driver's import path is known here (as a
    spawned pool worker gets it), so a runner from the caller's own modules works on a local instance.
    """
    _one_thread()
    for entry in driver_path:
        if entry not in sys.path and os.path.isdir(entry):
            sys.path.append(entry)
    runner = pickle.loads(runner_blob) if runner_blob is not None else None
    return run_task(task, runner, progress=False)


class RayBackend(Backend):
    """Each run one Ray task (`num_cpus=1`, one BLAS/torch thread), at most `jobs` running at once.

    With `address=None` a local Ray instance of `jobs` CPUs is started for the runs (dashboard off, Ray's
    own logging at WARNING, usage statistics off unless set otherwise) and shut down after them; Ray keeps
    its session files in its own temporary folder (`/tmp/ray` unless RAY_TMPDIR says otherwise), never in
    the result folder. With an address (`auto`, or the head node's `HOST:PORT`) the runs go to that
    cluster; `jobs=None` then means as many at once as the cluster has CPUs. An instance that is already
    initialised in this process is used as it is and left running. Result folders are passed as
    absolute paths: on a cluster they must be on storage that every node sees.
    """

    name = "ray"

    def __init__(self, jobs: int | None = None, address: str | None = None):
        if jobs is not None and jobs < 1:
            raise ValueError(f"--jobs must be a positive integer, got {jobs}")
        if address is None and jobs is None:
            jobs = os.cpu_count() or 1
        if address is not None and not str(address).strip():
            raise ValueError("--address must name a Ray cluster (auto, or the head node's HOST:PORT)")
        self.ray = require("ray", "ray", "--backend ray")
        self.jobs = jobs
        self.address = address
        self.startup_s = 0.0  # how long ray.init took in the last run (0 when an instance was running)

    def describe(self) -> str:
        if self.address is None:
            return f"a local Ray instance of {self.jobs} CPU{'' if self.jobs == 1 else 's'}"
        return f"the Ray cluster at {self.address}" + (f", {self.jobs} at once" if self.jobs else "")

    def _init(self) -> bool:
        """Start or connect to Ray; True when this call started it (so it must shut it down)."""
        ray = self.ray
        if ray.is_initialized():
            return False
        t0 = time.perf_counter()
        threads = dict.fromkeys(THREAD_VARS, "1")
        if self.address is not None:
            _check_reachable(self.address)  # Ray itself keeps retrying an unreachable address for minutes
        try:
            if self.address is None:
                # the raylet and its workers inherit this environment: one thread each before numpy loads
                usage = {"RAY_USAGE_STATS_ENABLED": os.environ.get("RAY_USAGE_STATS_ENABLED", "0")}
                with single_thread_env(usage):
                    ray.init(num_cpus=self.jobs, include_dashboard=False, logging_level=logging.WARNING)
            else:
                ray.init(address=self.address, logging_level=logging.WARNING, runtime_env={"env_vars": threads})
        except (ConnectionError, ValueError) as err:
            where = f"the Ray cluster at --address {self.address}" if self.address else "a local Ray instance"
            raise ValueError(f"cannot start or reach {where}: {err}") from None
        self.startup_s = time.perf_counter() - t0
        log.info("Ray: %s ready in %.1f s", self.describe(), self.startup_s)
        return True

    @contextlib.contextmanager
    def session(self):
        started = self._init()
        try:
            yield self
        finally:
            if started:
                self.ray.shutdown()

    def _run(self, tasks, runner, progress):
        ray = self.ray
        tasks = [
            dataclasses.replace(
                t,
                out_dir=Path(t.out_dir).resolve(),
                tensorboard_dir=None if t.tensorboard_dir is None else Path(t.tensorboard_dir).resolve(),
            )
            for t in tasks
        ]
        blob = pickle.dumps(runner) if runner is not None else None
        path = [os.path.abspath(p) for p in sys.path if p]
        outcomes: list[RunOutcome] = []
        in_flight: dict = {}
        with self.session():
            remote = ray.remote(num_cpus=1, max_retries=0)(_ray_run_task)
            limit = self.jobs or max(1, int(ray.cluster_resources().get("CPU", 1)))
            queue = list(tasks)
            with _ProgressBars(tasks, progress) as bars:
                try:
                    interrupted = False
                    while (queue and not interrupted) or in_flight:
                        while queue and not interrupted and len(in_flight) < limit:
                            task = queue.pop(0)
                            in_flight[remote.remote(task, blob, path)] = task
                        ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
                        bars.refresh()
                        for ref in ready:
                            outcome = self._outcome(ref, in_flight.pop(ref))
                            log_outcome(outcome)
                            outcomes.append(outcome)
                            interrupted = interrupted or outcome.status == "interrupted"
                    if interrupted:
                        raise KeyboardInterrupt
                except KeyboardInterrupt:
                    log.warning("interrupted: stopping the running runs at their last finished episode")
                    for ref in in_flight:
                        ray.cancel(ref, force=False)  # a KeyboardInterrupt inside the run: it saves and returns
                    if in_flight:
                        ray.wait(list(in_flight), num_returns=len(in_flight), timeout=120.0)
                    raise
        return outcomes

    def _outcome(self, ref, task: RunTask) -> RunOutcome:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.TaskCancelledError:
            return _outcome_from_folder(task, "interrupted")
        except self.ray.exceptions.RayError as err:  # the worker died, or its node
            return _outcome_from_folder(task, "failed", f"{type(err).__name__}: {err}")


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """For a `HOST:PORT` address, a TCP connection to the head node's port; ValueError when refused."""
    host, sep, port = address.rpartition(":")
    if not sep or "://" in address or not port.isdigit():
        return  # "auto" and other forms: Ray resolves them (and fails fast when none is running)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ValueError(
            f"cannot reach the Ray cluster at --address {address} ({err}); start it with "
            f"`ray start --head --port={port}` on the head node"
        ) from None


def make_backend(
    name: str = "local", jobs: int | None = None, address: str | None = None, n_tasks: int | None = None
) -> Backend:
    """The backend called `name` ("local" or "ray") for `n_tasks` runs.

    `jobs` is the number of runs at once (default: the number of cores, at most `n_tasks`; on a Ray
    cluster, its number of CPUs). `address` is for "ray" only. Raises ValueError on a bad setting and
    MissingExtraError when Ray is asked for but not installed.
    """
    if name not in BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}; got {name!r}")
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"--jobs must be a positive integer, got {jobs!r}")
    if name == "local" and address is not None:
        raise ValueError("--address is for --backend ray")
    if name == "ray" and address is not None:
        return RayBackend(jobs, address)
    n = max(1, min(jobs or os.cpu_count() or 1, n_tasks or jobs or os.cpu_count() or 1))
    if name == "ray":
        return RayBackend(n)
    return InProcess() if n == 1 else LocalPool(n)


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """`--jobs`, `--backend` and `--address`, shared by `sosrl reproduce` and `sosrl sweep`."""
    parser.add_argument(
        "--jobs", type=int, default=None, help="runs at once (default: the number of cores; on a Ray cluster, its CPUs)"
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: a process pool on this machine (default); ray: each run a Ray task (pip install 'sosrl[ray]')",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster to run on (auto, or the head node's HOST:PORT); "
        "default: start a local Ray instance. The output folder must be on storage "
        "every node sees",
    )


def check_backend_arguments(args: argparse.Namespace) -> None:
    """Reject bad `--jobs`/`--address` combinations before anything is written."""
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be a positive integer, got {args.jobs}")
    if args.address is not None and args.backend != "ray":
        raise ValueError("--address is for --backend ray")
