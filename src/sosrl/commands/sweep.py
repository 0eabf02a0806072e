"""`sosrl sweep`: a grid of config overrides x algorithms x seeds (sosrl.experiments.sweep), sweep.csv and sweep.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sosrl.commands.common import add_tensorboard_argument, execution_options, run_many
from sosrl.experiments.backends import add_backend_arguments, check_backend_arguments
from sosrl.experiments.sweep import load_grid, plan_sweep, run_sweep

HELP = "run a grid of config overrides x algorithms x seeds; write sweep.csv and sweep.md"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="sweep folder (created, or resumed)")
    parser.add_argument("--grid", required=True, type=Path, help="grid file (YAML; see the README)")
    parser.add_argument(
        "--dry-run", action="store_true", help="validate the grid, list its cells and the runs to do, run nothing"
    )
    add_backend_arguments(parser)
    add_tensorboard_argument(parser)


def run(args: argparse.Namespace) -> int:
    check_backend_arguments(args)
    grid = load_grid(args.grid)
    if args.dry_run:
        cells, todo, done = plan_sweep(args.out, grid)
        for cell, _ in cells:
            print(f"{cell.name}: {json.dumps(cell.overrides, sort_keys=True)}")
        print(f"{len(cells)} cells, {len(todo) + len(done)} runs: {len(done)} complete, {len(todo)} to run")
        return 0
    return run_many(
        "sweep",
        args.out,
        lambda: run_sweep(args.out, grid, **execution_options(args)),
        lambda r: [f"sweep:   {r.root / 'sweep.md'}", f"table:   {r.root / 'sweep.csv'}"],
        lambda o: f"{o.out_dir}",
    )
