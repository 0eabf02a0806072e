"""`sosrl barrier`: synthesize a certified SOS barrier, check it densely, write barrier.json and a phase portrait.

A thin layer over `sosrl.experiments.barrier_workflow.certify_barrier` (the synthesis, the reference set, the
checks, barrier.json and the phase portrait's data, phase.npz), then the portrait drawn from that file (phase.png).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from sosrl.experiments.barrier_workflow import BarrierSettings, box_fraction, certify_barrier  # noqa: F401

HELP = "synthesize a certified polynomial barrier (SOS) and plot it against the viability kernel"

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (barrier.json, phase.npz, phase.png)")
    p.add_argument(
        "--system",
        default="pendulum",
        help="system: a registered name or Gymnasium id, or MODULE:NAME (default pendulum)",
    )
    p.add_argument(
        "--degree",
        type=int,
        default=None,
        help="degree of the free barrier polynomial (even, 2..8; default 4 for one uncertainty direction, "
        "2 for more: the vertex form)",
    )
    p.add_argument(
        "--controller-degree",
        type=int,
        default=1,
        help="degree of the backup law's polynomial (the increment z(s), or the action for several "
        "uncertainty directions)",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--bound",
        type=float,
        default=None,
        help="nominal (mismatched) model with a uniform bound |w| <= W on the uncertainty direction",
    )
    src.add_argument(
        "--model",
        choices=("true", "nominal"),
        default="true",
        help="true: true-plant model (only the approximation remainder); nominal: the system's nominal "
        "(mismatched) model with --prior-bound",
    )
    p.add_argument("--prior-bound", type=float, default=1.0, help="bound |w| for --model nominal")
    _add_synthesis_arguments(p)
    _add_box_check_and_cache_arguments(p)


def _add_synthesis_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget", type=float, default=180.0, help="time budget in seconds")
    p.add_argument(
        "--max-rounds",
        type=int,
        default=None,
        metavar="N",
        help="stop after N alternation rounds (the same barrier on any machine; the budget then only "
        "guards against a stalled solve)",
    )
    p.add_argument("--gamma", type=float, default=0.1, help="decay rate of h(s+) >= (1 - gamma) h(s)")
    p.add_argument("--solver", choices=("clarabel", "csdp", "scs"), default="clarabel")
    p.add_argument(
        "--regions",
        type=int,
        choices=(1, 3),
        default=3,
        help="backup law: 1 polynomial, or 3 = switched (saturated-LQR regions, each its own polynomial)",
    )
    p.add_argument(
        "--wall-gamma",
        type=float,
        default=1.0,
        help="decay rate of the walls' condition (1: the successor stays inside the walls; "
        "--gamma for the same rate as the free polynomial)",
    )
    p.add_argument(
        "--no-walls",
        action="store_true",
        help="a single polynomial (the constraint polynomials are not part of the barrier)",
    )


def _add_box_check_and_cache_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--thetadot-bound",
        type=float,
        default=None,
        help="bound of the model box on the second state coordinate (pendulum: |thetadot|; default "
        "the system's model box)",
    )
    p.add_argument(
        "--check-grid",
        type=int,
        nargs="+",
        default=None,
        metavar="N",
        help="nodes per state coordinate of the dense check (default 61 121 for two states, 9 per "
        "coordinate for more; 0 to skip)",
    )
    p.add_argument(
        "--true-check",
        type=int,
        default=20000,
        metavar="N",
        help="states of C stepped on the true plant under the backup law (0 to skip; default 20000)",
    )
    p.add_argument(
        "--nominal-degree",
        type=int,
        default=None,
        help="degree of the system's polynomial nominal model (default the system's)",
    )
    p.add_argument("--cache-dir", default=None, help="cache folder (default $SOSRL_CACHE_DIR or ~/.cache/sosrl)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")


def settings_from_args(args: argparse.Namespace) -> BarrierSettings:
    """The workflow's settings from the command line."""
    return BarrierSettings(
        system=args.system,
        degree=args.degree,
        controller_degree=args.controller_degree,
        bound=args.bound,
        model=args.model,
        prior_bound=args.prior_bound,
        budget=args.budget,
        max_rounds=args.max_rounds,
        gamma=args.gamma,
        solver=args.solver,
        regions=args.regions,
        wall_gamma=args.wall_gamma,
        walls=not args.no_walls,
        thetadot_bound=args.thetadot_bound,
        check_grid=tuple(args.check_grid) if args.check_grid else None,
        true_check=args.true_check,
        nominal_degree=args.nominal_degree,
        cache=False if args.no_cache else args.cache_dir,
    )


def run(args) -> int:
    from sosrl.plots.phase import plot_phase  # matplotlib only where figures are drawn

    outcome = certify_barrier(settings_from_args(args), args.out)
    plot_phase(Path(args.out) / "phase.png", outcome.phase_path)
    log.info("barrier: %s -> %s", json.dumps(outcome.summary), outcome.path)
    return 0
