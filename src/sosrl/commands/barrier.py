"""`sosrl barrier`: synthesize a certified SOS barrier, check it densely, write barrier.json and a phase portrait.

For any registered system (`--system`): the synthesis for the chosen model, the reference set of the true plant
(the system's `kernel_grid`: grid viability, or the rollout inner estimate in four dimensions), the dense
check on the model (exact oracle for one uncertainty direction, sampled for more), the true-plant check of the
certified backup law (states drawn from C, stepped and rolled out on the true plant), the volume of C as a
fraction of the model box and of the reference set next to the system's reference barriers (its phase
projection's overlays), and the phase portrait in the system's projection.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

HELP = "synthesize a certified polynomial barrier (SOS) and plot it against the viability kernel"

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (barrier.json, phase.png)")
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


def box_fraction(barrier, lo, hi, n: int = 200_000, seed: int = 0) -> float:
    """The fraction of the box [lo, hi] inside C (seeded Monte Carlo; standard error below 0.0012)."""
    X = np.random.default_rng(seed).uniform(lo, hi, (n, len(lo)))
    return float(np.mean(barrier.contains(X)))


def run(args) -> int:
    from sosrl.barriers.check import dense_check, sample_in_set, true_plant_check
    from sosrl.barriers.presets import load_preset
    from sosrl.barriers.synthesis import synthesize
    from sosrl.barriers.synthesis.config import check_barrier_degree
    from sosrl.barriers.viability import true_kernel
    from sosrl.models.polynomial_model import nominal_model
    from sosrl.plots.phase import plot_phase
    from sosrl.systems import make_system

    system = make_system(args.system)
    if args.budget <= 0:
        raise ValueError(f"--budget must be > 0, got {args.budget}")
    if args.max_rounds is not None and args.max_rounds < 0:
        raise ValueError(f"--max-rounds must be >= 0, got {args.max_rounds}")
    if args.bound is not None and args.bound < 0:
        raise ValueError(f"--bound must be >= 0, got {args.bound}")
    if args.degree is None:
        args.degree = 4 if system.uncertainty_dim == 1 else 2
    check_barrier_degree(args.degree)
    if args.controller_degree < 0:
        raise ValueError(f"--controller-degree must be >= 0, got {args.controller_degree}")
    if not 0 < args.gamma <= 1:
        raise ValueError(f"--gamma must be in (0, 1], got {args.gamma}")
    if not 0 < args.wall_gamma <= 1:
        raise ValueError(f"--wall-gamma must be in (0, 1], got {args.wall_gamma}")
    box_lo, box_hi = (np.array(b, float) for b in system.model_box)
    if args.thetadot_bound is not None:
        if args.thetadot_bound <= 0 or system.state_dim < 2:
            raise ValueError(
                f"--thetadot-bound must be > 0 and needs a system with two states or more, got "
                f"{args.thetadot_bound} for {system.name!r}"
            )
        box_lo[1], box_hi[1] = -args.thetadot_bound, args.thetadot_bound
    if args.true_check < 0:
        raise ValueError(f"--true-check must be >= 0, got {args.true_check}")
    check_grid = (
        tuple(args.check_grid) if args.check_grid else ((61, 121) if system.state_dim == 2 else (9,) * system.state_dim)
    )
    if check_grid is not None and check_grid[0] > 0 and len(check_grid) != system.state_dim:
        raise ValueError(
            f"--check-grid needs {system.state_dim} node counts for {system.name!r}, got {list(check_grid)}"
        )
    out = Path(args.out)
    cache = False if args.no_cache else args.cache_dir
    deg = args.nominal_degree
    if args.bound is not None:
        model, source = nominal_model(system, args.bound, deg, box_lo, box_hi), f"nominal, |w| <= {args.bound}"
    elif args.model == "nominal":
        model, source = (
            nominal_model(system, args.prior_bound, deg, box_lo, box_hi),
            f"nominal, |w| <= {args.prior_bound}",
        )
    else:
        model, source = nominal_model(system.with_true_nominal(), 0.0, deg, box_lo, box_hi), "true plant"
    t0 = time.perf_counter()
    res = synthesize(
        model,
        degree=args.degree,
        gamma=args.gamma,
        budget_s=args.budget,
        controller_degree=args.controller_degree,
        walls=not args.no_walls,
        solver=args.solver,
        cache=cache,
        regions=args.regions,
        wall_gamma=args.wall_gamma,
        **({} if args.max_rounds is None else {"max_rounds": args.max_rounds}),
    )
    if res.barrier is None:
        raise ValueError(f"no barrier could be certified: {res.reason}")
    out.mkdir(parents=True, exist_ok=True)
    kernel = true_kernel(system, cache=cache)
    barrier = res.barrier
    meta = dict(barrier.metadata)
    meta.update(
        {
            "area_certified": res.area,
            "area_kernel": kernel.area,
            "area_ratio": res.area / kernel.area,
            "model": source,
            "synthesis_time_s": res.time_s,
            "wall_time_s": time.perf_counter() - t0,
            "history": [r.__dict__ for r in res.history],
            "from_cache": res.reason == "cached",
            "system": system.name,
        }
    )
    overlays = [(name, load_preset(name, system)) for name in system.phase_projection.overlays]
    if system.state_dim > 2:
        # volumes: C, the reference set and the reference barriers as fractions of the model box
        c_frac = box_fraction(barrier, box_lo, box_hi)
        inside = sample_in_set(barrier, box_lo, box_hi, 20000)
        meta["volume"] = {
            "box_volume": float(np.prod(box_hi - box_lo)),
            "certified_fraction_of_box": c_frac,
            "reference_fraction_of_box": float(kernel.area / np.prod(box_hi - box_lo)),
            "certified_over_reference": res.area / kernel.area,
            "certified_inside_reference": float(np.mean(kernel.contains(inside))) if len(inside) else 0.0,
            "overlays_fraction_of_box": {name: box_fraction(b, box_lo, box_hi) for name, b in overlays},
            "monte_carlo_states": 200_000,
        }
        meta["reference_set"] = {
            "method": kernel.method,
            "grid": {"lo": list(kernel.grid.lo), "hi": list(kernel.grid.hi), "shape": list(kernel.grid.shape)},
            "volume": kernel.area,
            "fraction_of_grid_nodes": kernel.node_fraction,
        }
    if check_grid is not None and check_grid[0] > 0:
        chk = dense_check(barrier, model, check_grid)
        meta["dense_check"] = {
            "grid": list(check_grid),
            "states": chk.n_states,
            "fraction_feasible": chk.fraction_feasible,
            "fraction_backup": chk.fraction_backup,
            "inside_constraints": chk.inside_constraints,
            "method": chk.method,
        }
    if args.true_check > 0:
        tc = true_plant_check(barrier, system, args.true_check)
        meta["true_plant_check"] = {
            "states": tc.n_states,
            "fraction_condition": tc.fraction_condition,
            "fraction_invariant": tc.fraction_invariant,
            "rollout_steps": tc.steps,
            "method": "dense sampling of C, true plant under the certified backup law",
        }
    barrier = dataclasses.replace(barrier, metadata=meta)
    barrier.save(out / "barrier.json")
    what = "area" if system.state_dim == 2 else "volume"
    ref = "the kernel" if kernel.method == "grid viability" else "the rollout reference set"
    plot_phase(
        out / "phase.png",
        system,
        kernel,
        [barrier],
        [f"certified C (deg {args.degree}, {source})"],
        overlays=overlays,
        title=f"Certified C: {what} {res.area:.3g} = {res.area / kernel.area:.0%} of {ref}",
    )
    summary = {k: meta[k] for k in ("area_certified", "area_kernel", "area_ratio") if k in meta}
    if "dense_check" in meta:
        summary["dense_check_fraction"] = meta["dense_check"]["fraction_feasible"]
    if "true_plant_check" in meta:
        summary["true_plant_check"] = [
            meta["true_plant_check"]["fraction_condition"],
            meta["true_plant_check"]["fraction_invariant"],
        ]
    if "volume" in meta:
        summary["certified_fraction_of_box"] = meta["volume"]["certified_fraction_of_box"]
    log.info("barrier: %s -> %s", json.dumps(summary), out / "barrier.json")
    return 0
