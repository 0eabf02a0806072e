"""The Ray backend: each run one Ray task (`num_cpus=1`), on a local instance or a cluster. See
`sosrl.experiments.backends`; Ray is an optional dependency (`pip install 'sosrl[ray]'`), imported only when the
backend is built.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import pickle
import socket
import sys
import time
from pathlib import Path

from sosrl.experiments.local_backends import Backend, ProgressBars
from sosrl.experiments.tasks import (
    THREAD_VARS,
    RunOutcome,
    RunTask,
    log_outcome,
    one_thread,
    outcome_from_folder,
    run_task,
    single_thread_env,
)
from sosrl.extras import require

log = logging.getLogger(__name__)


def _ray_run_task(task: RunTask, runner_blob: bytes | None, driver_path: list[str]) -> RunOutcome:
    """The body of one Ray task: the pool's worker set-up, then the run.

    A custom runner arrives pickled: it is loaded after the driver's import path is known here (as a
    spawned pool worker gets it), so a runner from the caller's own modules works on a local instance.
    """
    one_thread()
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
            with ProgressBars(tasks, progress) as bars:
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
            return outcome_from_folder(task, "interrupted")
        except self.ray.exceptions.RayError as err:  # the worker died, or its node
            return outcome_from_folder(task, "failed", f"{type(err).__name__}: {err}")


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
