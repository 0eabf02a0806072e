"""What the commands that run many runs share (`sosrl reproduce`, `sosrl sweep`): the `--tensorboard` option, the
message of an interrupted invocation, and the exit status from the runs' outcomes."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

Result = TypeVar("Result")


def add_tensorboard_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tensorboard",
        type=Path,
        default=None,
        metavar="DIR",
        help="log per-episode scalars to TensorBoard in DIR, one subfolder per run "
        "(pip install 'sosrl[tensorboard]'); off by default",
    )


def run_interruptible(command: str, out: Path, start: Callable[[], Result]) -> Result | None:
    """`start()`, or None after saying on stderr that an interrupt left the finished work in `out`."""
    try:
        return start()
    except KeyboardInterrupt:
        print(
            f"sosrl {command}: interrupted; finished runs and episodes are saved in {out}: "
            f"run the same command again to finish",
            file=sys.stderr,
        )
        return None


def exit_status(command: str, result, describe: Callable) -> int:
    """Name on stderr the runs another process holds and the failed ones (`describe(outcome)`: which run);
    1 when there is any, else 0."""
    for o in result.elsewhere:
        print(f"sosrl {command}: {describe(o)} not run here: {o.error}", file=sys.stderr)
    if result.failed:
        for o in result.failed:
            print(f"sosrl {command}: {describe(o)} {o.status}: {o.error or 'see the log'}", file=sys.stderr)
        return 1
    return 1 if result.elsewhere else 0
