"""What the commands that run many runs share (`sosrl reproduce`, `sosrl sweep`): the `--tensorboard` option, the
execution options, the message of an interrupted invocation, and the exit status from the runs' outcomes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def add_tensorboard_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tensorboard",
        type=Path,
        default=None,
        metavar="DIR",
        help="log per-episode scalars to TensorBoard in DIR, one subfolder per run "
        "(pip install 'sosrl[tensorboard]'); off by default",
    )


def execution_options(args: argparse.Namespace) -> dict:
    """The keyword arguments of `reproduce` and `run_sweep` from `--jobs`, `--backend`, `--address`, `--tensorboard`."""
    return {"jobs": args.jobs, "backend": args.backend, "address": args.address, "tensorboard": args.tensorboard}


def run_many(
    command: str, out: Path, start: Callable[[], Any], lines: Callable[[Any], list[str]], describe: Callable
) -> int:
    """Run `start()` and print `lines(result)`; the exit status: 130 when interrupted (the finished work stays in
    `out`, said on stderr), 1 when a run failed or another process holds one (each named by `describe(outcome)`
    on stderr), else 0."""
    try:
        result = start()
    except KeyboardInterrupt:
        print(
            f"sosrl {command}: interrupted; finished runs and episodes are saved in {out}: "
            f"run the same command again to finish",
            file=sys.stderr,
        )
        return 130
    for line in lines(result):
        print(line)
    for o in result.elsewhere:
        print(f"sosrl {command}: {describe(o)} not run here: {o.error}", file=sys.stderr)
    if result.failed:
        for o in result.failed:
            print(f"sosrl {command}: {describe(o)} {o.status}: {o.error or 'see the log'}", file=sys.stderr)
        return 1
    return 1 if result.elsewhere else 0
