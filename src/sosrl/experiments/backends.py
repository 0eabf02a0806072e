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

The task types and `run_task` are in `sosrl.experiments.tasks`, the local backends (`InProcess`, `LocalPool`) in
`sosrl.experiments.local_backends`, the Ray backend in `sosrl.experiments.ray_backend`; this module chooses one.

`RayBackend` runs each run as a Ray task with `num_cpus=1`: on a local Ray instance that it starts (and
shuts down) itself, or on an existing cluster given by its address. Ray is an optional dependency
(`pip install 'sosrl[ray]'`), imported only when this backend is built.
"""

from __future__ import annotations

import argparse
import os

from sosrl.experiments.local_backends import (  # noqa: F401 - part of this module's interface
    Backend,
    InProcess,
    LocalPool,
    ProgressBars,
    show_progress,
    sigterm_as_interrupt,
)
from sosrl.experiments.ray_backend import RayBackend
from sosrl.experiments.tasks import (  # noqa: F401 - part of this module's interface
    THREAD_VARS,
    RunOutcome,
    RunsResult,
    RunTask,
    failed_outcomes,
    log_outcome,
    one_thread,
    run_task,
    single_thread_env,
)

BACKENDS = ("local", "ray")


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
