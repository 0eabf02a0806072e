"""The output of the audit benchmarks: one JSON object a line on stdout, appended to the `--json` file when given;
the `--json` and `--set KEY=VALUE` options they share (the values read by `sosrl.config.text.parse_overrides`, as
`sosrl --set` reads them)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path


def add_output_options(ap: argparse.ArgumentParser, set_help: str = "make_safe_env option") -> None:
    """`--set KEY=VALUE` (repeatable) and `--json FILE` (every line also appended to it)."""
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=set_help)
    ap.add_argument("--json", default=None, help="also append every line to this file")


def line_writer(path: str | Path | None) -> Callable[[dict], None]:
    """`emit(obj)`: print `obj` as one JSON line (flushed) and append it to `path` when given."""
    out = Path(path) if path else None

    def emit(obj: dict) -> None:
        line = json.dumps(obj)
        print(line, flush=True)
        if out:
            with open(out, "a") as f:
                f.write(line + "\n")

    return emit
