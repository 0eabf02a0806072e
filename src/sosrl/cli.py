"""`sosrl` command line: a thin dispatcher over command modules.

Each command is one module exposing `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`.
Errors in the user's input (`ValueError`, `FileNotFoundError`) and a missing optional package
(`MissingExtraError`, with its pip command) are printed as one line without a traceback and exit with
status 2, before any work starts.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from sosrl.extras import MissingExtraError

COMMANDS = {
    "train": "sosrl.commands.train",
    "reproduce": "sosrl.commands.reproduce",
    "sweep": "sosrl.commands.sweep",
    "plot": "sosrl.commands.plot",
    "barrier": "sosrl.commands.barrier",
    "bench": "sosrl.bench",
    "check-system": "sosrl.commands.check_system",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sosrl", description="Barrier-certified safe reinforcement learning.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, modname in COMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as err:
            if err.name == modname:
                continue  # command not built into this installation
            raise
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, MissingExtraError) as err:
        print(f"sosrl {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sosrl {args.command}: interrupted; completed episodes are saved (use --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
