"""`sosrl reproduce`: the paper's comparison end to end: runs (sosrl.experiments.reproduce), summary.csv,
figures (sosrl.plots.aggregate) and report.md (sosrl.experiments.report).

`reproduce(root, wanted)` is the library entry point of the whole pipeline; the command is a thin layer over it.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from sosrl.experiments.report import write_report
from sosrl.experiments.reproduce import (
    DEFAULTS,
    MANIFEST,
    QUICK,
    Reproduction,
    ReproductionResult,
    execute,
    load_manifest,
    plan,
    prepare_folder,
)
from sosrl.experiments.summary import ALGOS, summarize_reproduction, write_summary_csv
from sosrl.io import atomic_write_text
from sosrl.plots.aggregate import make_figures

log = logging.getLogger(__name__)

HELP = "run DDPG, DDPG-QP and DDPG-SOSP over seeds; write summary.csv, figures and report.md"


def reproduce(root: Path, wanted: Reproduction, jobs: int | None = None, runner: Callable | None = None,
              progress: bool | None = None) -> ReproductionResult:
    """Run (or resume) a reproduction into `root`, then write summary.csv, figures/ and report.md.

    Raises ValueError on a bad setting and FileExistsError on a folder holding something else, both
    before any run starts; KeyboardInterrupt leaves every finished run and episode on disk.
    """
    t0 = time.perf_counter()
    root = Path(root)
    repro = prepare_folder(root, wanted)
    todo, done = plan(root, repro)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    atomic_write_text(root / MANIFEST, json.dumps(repro.to_json(), indent=2))
    log.info("%d runs in %s: %d complete already, %d to run on %d process%s", len(todo) + len(done), root,
             len(done), len(todo), jobs, "" if jobs == 1 else "es")
    outcomes = done + execute(todo, jobs, runner, progress)
    rows = summarize_reproduction(root, list(repro.algos), list(repro.seeds))
    ended = {(o.algo, o.seed): o.status for o in outcomes}
    for row in rows:  # a run that failed before writing run.json is "failed", not "missing"
        if row["status"] != "complete" and ended.get((row["algo"], row["seed"])) == "failed":
            row["status"] = "failed"
    write_summary_csv(rows, root / "summary.csv")
    figures = make_figures(root, root / "figures")
    for note in figures.notes:
        log.info("figures: %s", note)
    report = write_report(root, rows, figures, repro, outcomes)
    return ReproductionResult(root, repro, outcomes, rows, figures.paths, figures.notes, report,
                              time.perf_counter() - t0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="reproduction folder (created, or resumed)")
    parser.add_argument("--system", default=None,
                        help="registered system by name or Gymnasium id (default pendulum)")
    parser.add_argument("--seeds", type=int, default=None,
                        help=f"number of seeds, 0..N-1 (default {DEFAULTS['seeds']}; --quick: {QUICK['seeds']})")
    parser.add_argument("--episodes", type=int, default=None,
                        help=f"episodes per run (default {DEFAULTS['episodes']}; --quick: {QUICK['episodes']})")
    parser.add_argument("--jobs", type=int, default=None, help="parallel runs (default: the number of cores)")
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK['seeds']} seed, {QUICK['episodes']} episodes: the whole pipeline in minutes")
    parser.add_argument("--algos", default=",".join(ALGOS), help=f"comma-separated subset of {','.join(ALGOS)}")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for every run (repeatable); ALGO:KEY=VALUE for one algorithm")
    parser.add_argument("--resume", action="store_true",
                        help="continue the reproduction in --out (the default whenever its settings match)")


def settings_from_args(args: argparse.Namespace) -> Reproduction:
    from sosrl.experiments.config import parse_overrides, with_system

    preset = QUICK if args.quick else DEFAULTS
    n_seeds = preset["seeds"] if args.seeds is None else args.seeds
    episodes = preset["episodes"] if args.episodes is None else args.episodes
    if n_seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {n_seeds}")
    algos = tuple(dict.fromkeys(a.strip() for a in args.algos.split(",") if a.strip()))
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be a positive integer, got {args.jobs}")
    overrides = with_system(parse_overrides(args.overrides), getattr(args, "system", None))
    return Reproduction(algos, tuple(range(n_seeds)), episodes, overrides, args.quick)


def run(args: argparse.Namespace) -> int:
    wanted = settings_from_args(args)
    if args.resume and load_manifest(args.out) is None:
        raise ValueError(f"--resume: {args.out} holds no reproduction ({MANIFEST})")
    try:
        result = reproduce(args.out, wanted, jobs=args.jobs)
    except KeyboardInterrupt:
        print(f"sosrl reproduce: interrupted; finished runs and episodes are saved in {args.out}: "
              f"run the same command again to finish", file=sys.stderr)
        return 130
    print(f"report:  {result.report_path}")
    print(f"summary: {result.root / 'summary.csv'}")
    print(f"figures: {len(result.figures)} in {result.root / 'figures'}")
    if result.failed:
        for o in result.failed:
            print(f"sosrl reproduce: {o.algo} seed {o.seed} {o.status}: {o.error or 'see the log'}",
                  file=sys.stderr)
        return 1
    return 0
