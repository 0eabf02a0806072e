"""`sosrl reproduce`: the paper's comparison end to end: runs (sosrl.experiments.reproduce), summary.csv, the
figures' inputs (sosrl.experiments.figure_data), figures (sosrl.plots.aggregate) and report.md
(sosrl.experiments.report).

`reproduce(root, wanted)` is the library entry point of the whole pipeline; the command is a thin layer over it.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

from sosrl.commands.common import add_tensorboard_argument, execution_options, run_many
from sosrl.experiments.backends import Backend, add_backend_arguments, check_backend_arguments
from sosrl.experiments.config import ALGOS, DEFAULT_RECIPE, RECIPES, parse_overrides, with_system
from sosrl.experiments.episode_logger import require_tensorboard
from sosrl.experiments.figure_data import write_figure_inputs
from sosrl.experiments.reference import evaluate_reference, write_kernel
from sosrl.experiments.report import write_report
from sosrl.experiments.reproduce import (
    DEFAULTS,
    MANIFEST,
    QUICK,
    Reproduction,
    ReproductionResult,
    load_manifest,
    plan,
    prepare_folder,
    run_planned,
    summary_rows,
    top_level_lock,
    with_tensorboard,
)
from sosrl.experiments.summary import write_summary_csv
from sosrl.io import atomic_write_text

log = logging.getLogger(__name__)

HELP = "run DDPG, DDPG-QP and DDPG-SOSP over seeds; write summary.csv, figures and report.md"


def reproduce(
    root: Path,
    wanted: Reproduction,
    jobs: int | None = None,
    runner: Callable | None = None,
    progress: bool | None = None,
    backend: str | Backend = "local",
    address: str | None = None,
    tensorboard: Path | None = None,
) -> ReproductionResult:
    """Run (or resume) a reproduction into `root`, then write summary.csv, figures/ and report.md.

    `backend` is "local" (a process pool of `jobs`, the default), "ray" (Ray tasks; `address` names a
    cluster, default a local instance) or a Backend. `tensorboard`: a folder for per-episode scalars,
    one subfolder `{algo}/seed_{k}` per run. Raises ValueError on a bad setting, MissingExtraError when
    an optional package is missing, and FileExistsError on a folder holding something else, all before
    any run starts; KeyboardInterrupt leaves every finished run and episode on disk.
    """
    t0 = time.perf_counter()
    root = Path(root)
    with top_level_lock(root):  # another reproduction may be writing its manifest right now
        repro = prepare_folder(root, wanted)
        todo, done = plan(root, repro)
    if tensorboard is not None:
        require_tensorboard()
        todo = with_tensorboard(todo, tensorboard)

    def write_manifest(engine: Backend) -> None:
        nonlocal repro
        with top_level_lock(root):
            repro = prepare_folder(root, repro)  # with what another reproduction added since
            atomic_write_text(root / MANIFEST, json.dumps(repro.to_json(), indent=2))
        log.info(
            "%d runs in %s: %d complete already, %d to run on %s",
            len(todo) + len(done),
            root,
            len(done),
            len(todo),
            engine.describe(),
        )

    outcomes = run_planned(todo, done, write_manifest, backend, jobs, address, runner, progress)
    with top_level_lock(root):
        return _write_top_level(root, prepare_folder(root, repro), outcomes, t0)


def _write_top_level(root: Path, repro: Reproduction, outcomes: list, t0: float) -> ReproductionResult:
    reference = evaluate_reference(root, list(repro.algos), list(repro.seeds))
    if reference is not None:
        log.info(
            "reference (%s): mean return %.3f over %d seeds",
            reference.controller,
            reference.mean_return,
            len(reference.seeds),
        )
    if "ddpg-sosp" in repro.algos and write_kernel(root) is None:
        log.info("no run config yet (or no kernel for this system): viability kernel files not written")
    rows = summary_rows(root, repro, outcomes)
    write_summary_csv(rows, root / "summary.csv")
    write_figure_inputs(root)
    from sosrl.plots.aggregate import make_figures  # matplotlib only where figures are drawn, not for `train`

    figures = make_figures(root, root / "figures")
    for note in figures.notes:
        log.info("figures: %s", note)
    report = write_report(root, rows, figures, repro, outcomes)
    return ReproductionResult(
        root, repro, outcomes, rows, figures.paths, figures.notes, report, time.perf_counter() - t0
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="reproduction folder (created, or resumed)")
    parser.add_argument(
        "--system", default=None, help="system: a registered name or Gymnasium id, or MODULE:NAME (default pendulum)"
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        help=f"number of seeds, 0..N-1 (default {DEFAULTS['seeds']}; --quick: {QUICK['seeds']})",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=f"episodes per run (default {DEFAULTS['episodes']}; --quick: {QUICK['episodes']})",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK['seeds']} seed, {QUICK['episodes']} episodes: the whole pipeline in minutes",
    )
    parser.add_argument("--algos", default=",".join(ALGOS), help=f"comma-separated subset of {','.join(ALGOS)}")
    parser.add_argument(
        "--recipe",
        default=None,
        choices=tuple(RECIPES),
        help=f"learning recipe of every algorithm (default {DEFAULT_RECIPE}; 'paper': the paper's "
        "DDPG settings, to rerun the published experiment)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every run (repeatable); ALGO:KEY=VALUE for one algorithm",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the reproduction in --out (the default whenever its settings match)",
    )
    add_backend_arguments(parser)
    add_tensorboard_argument(parser)


def settings_from_args(args: argparse.Namespace) -> Reproduction:
    preset = QUICK if args.quick else DEFAULTS
    n_seeds = preset["seeds"] if args.seeds is None else args.seeds
    episodes = preset["episodes"] if args.episodes is None else args.episodes
    if n_seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {n_seeds}")
    algos = tuple(dict.fromkeys(a.strip() for a in args.algos.split(",") if a.strip()))
    check_backend_arguments(args)
    overrides = with_system(parse_overrides(args.overrides), getattr(args, "system", None))
    return Reproduction(algos, tuple(range(n_seeds)), episodes, overrides, args.quick, getattr(args, "recipe", None))


def run(args: argparse.Namespace) -> int:
    wanted = settings_from_args(args)
    if args.resume and load_manifest(args.out) is None:
        raise ValueError(f"--resume: {args.out} holds no reproduction ({MANIFEST})")
    return run_many(
        "reproduce",
        args.out,
        lambda: reproduce(args.out, wanted, **execution_options(args)),
        lambda r: [
            f"report:  {r.report_path}",
            f"summary: {r.root / 'summary.csv'}",
            f"figures: {len(r.figures)} in {r.root / 'figures'}",
        ],
        lambda o: f"{o.algo} seed {o.seed}",
    )
