"""`sosrl check-system NAME`: a system checked against its own contract on samples, one named line per check."""

from __future__ import annotations

import argparse

from sosrl.systems import make_system
from sosrl.systems.check import check_system

HELP = "check a system against its contract (affine step, nominal model, prior, constraints, starts)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("system", help="a registered name, Gymnasium id, or MODULE:NAME of a system outside the package")
    p.add_argument("--n", type=int, default=200, help="samples per check (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a system parameter, e.g. --set dt=0.02 (repeatable; the env.* keys without the prefix)",
    )


def run(args) -> int:
    from sosrl.experiments.config import parse_overrides

    params = {k.removeprefix("env."): v for k, v in parse_overrides(args.set).items()}
    system = make_system(args.system, params or None)
    lines = check_system(system, n=args.n, seed=args.seed)
    print(f"system {system.name} ({type(system).__name__}):")
    for line in lines:
        print(f"  {line}")
    failed = [line for line in lines if line.passed is False]
    print(
        f"{len(lines) - len(failed)} of {len(lines)} checks passed or skipped"
        + (", FAILED: " + ", ".join(line.name for line in failed) if failed else "")
    )
    return 1 if failed else 0
