"""`sosrl barrier`: synthesize a certified SOS barrier, check it densely, write barrier.json and a phase portrait."""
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
    p.add_argument("--system", default="pendulum", help="registered system (default pendulum)")
    p.add_argument("--degree", type=int, default=4, help="degree of the free barrier polynomial (even, 2..8)")
    p.add_argument("--controller-degree", type=int, default=1, help="degree of the backup increment z(s)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--bound", type=float, default=None,
                     help="nominal (mismatched) model with a uniform bound |w| <= W on the uncertainty direction")
    src.add_argument("--model", choices=("true", "nominal"), default="true",
                     help="true: true-plant model (only the approximation remainder); nominal: the system's nominal "
                          "(mismatched) model with --prior-bound")
    p.add_argument("--prior-bound", type=float, default=1.0, help="bound |w| for --model nominal")
    p.add_argument("--budget", type=float, default=180.0, help="time budget in seconds")
    p.add_argument("--gamma", type=float, default=0.1, help="decay rate of h(s+) >= (1 - gamma) h(s)")
    p.add_argument("--solver", choices=("clarabel", "csdp", "scs"), default="clarabel")
    p.add_argument("--regions", type=int, choices=(1, 3), default=3,
                   help="backup law: 1 polynomial, or 3 = switched (saturated-LQR regions, each its own polynomial)")
    p.add_argument("--wall-gamma", type=float, default=1.0,
                   help="decay rate of the walls' condition (1: the successor stays inside the walls; "
                        "--gamma for the same rate as the free polynomial)")
    p.add_argument("--no-walls", action="store_true",
                   help="a single polynomial (the constraint polynomials are not part of the barrier)")
    p.add_argument("--thetadot-bound", type=float, default=None,
                   help="bound of the model box on the second state coordinate (pendulum: |thetadot|; default "
                        "the system's model box)")
    p.add_argument("--check-grid", type=int, nargs="+", default=None, metavar="N",
                   help="nodes per state coordinate of the dense check (default 61 121 for two states; 0 to skip)")
    p.add_argument("--cache-dir", default=None, help="cache folder (default $SOSRL_CACHE_DIR or ~/.cache/sosrl)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")


def run(args) -> int:
    from sosrl.barriers.check import dense_check
    from sosrl.barriers.presets import load_preset
    from sosrl.barriers.synthesis import synthesize
    from sosrl.barriers.viability import true_kernel
    from sosrl.models.polynomial_model import nominal_model
    from sosrl.plots.phase import plot_phase
    from sosrl.systems import make_system

    system = make_system(args.system)
    if args.budget <= 0:
        raise ValueError(f"--budget must be > 0, got {args.budget}")
    if args.bound is not None and args.bound < 0:
        raise ValueError(f"--bound must be >= 0, got {args.bound}")
    if args.degree < 2 or args.degree > 8 or args.degree % 2:
        raise ValueError(f"barrier degree must be even in [2, 8], got {args.degree}")
    if args.controller_degree < 0:
        raise ValueError(f"--controller-degree must be >= 0, got {args.controller_degree}")
    if not 0 < args.gamma <= 1:
        raise ValueError(f"--gamma must be in (0, 1], got {args.gamma}")
    if not 0 < args.wall_gamma <= 1:
        raise ValueError(f"--wall-gamma must be in (0, 1], got {args.wall_gamma}")
    box_lo, box_hi = (np.array(b, float) for b in system.model_box)
    if args.thetadot_bound is not None:
        if args.thetadot_bound <= 0 or system.state_dim < 2:
            raise ValueError(f"--thetadot-bound must be > 0 and needs a system with two states or more, got "
                             f"{args.thetadot_bound} for {system.name!r}")
        box_lo[1], box_hi[1] = -args.thetadot_bound, args.thetadot_bound
    check_grid = tuple(args.check_grid) if args.check_grid else ((61, 121) if system.state_dim == 2 else None)
    if check_grid is not None and check_grid[0] > 0 and len(check_grid) != system.state_dim:
        raise ValueError(f"--check-grid needs {system.state_dim} node counts for {system.name!r}, got {list(check_grid)}")
    out = Path(args.out)
    cache = False if args.no_cache else args.cache_dir
    if args.bound is not None:
        model, source = nominal_model(system, args.bound, box_lo=box_lo, box_hi=box_hi), f"nominal, |w| <= {args.bound}"
    elif args.model == "nominal":
        model, source = nominal_model(system, args.prior_bound, box_lo=box_lo, box_hi=box_hi), \
            f"nominal, |w| <= {args.prior_bound}"
    else:
        model, source = nominal_model(system.with_true_nominal(), 0.0, box_lo=box_lo, box_hi=box_hi), "true plant"
    t0 = time.perf_counter()
    res = synthesize(model, degree=args.degree, gamma=args.gamma, budget_s=args.budget,
                     controller_degree=args.controller_degree, walls=not args.no_walls, solver=args.solver,
                     cache=cache, regions=args.regions, wall_gamma=args.wall_gamma)
    if res.barrier is None:
        raise ValueError(f"no barrier could be certified: {res.reason}")
    out.mkdir(parents=True, exist_ok=True)
    kernel = true_kernel(system, cache=cache)
    barrier = res.barrier
    meta = dict(barrier.metadata)
    meta.update({"area_certified": res.area, "area_kernel": kernel.area, "area_ratio": res.area / kernel.area,
                 "model": source, "synthesis_time_s": res.time_s, "wall_time_s": time.perf_counter() - t0,
                 "history": [r.__dict__ for r in res.history], "from_cache": res.reason == "cached",
                 "system": system.name})
    if check_grid is not None and check_grid[0] > 0:
        chk = dense_check(barrier, model, check_grid)
        meta["dense_check"] = {"grid": list(check_grid), "states": chk.n_states,
                               "fraction_feasible": chk.fraction_feasible, "fraction_backup": chk.fraction_backup,
                               "inside_constraints": chk.inside_constraints}
    barrier = dataclasses.replace(barrier, metadata=meta)
    barrier.save(out / "barrier.json")
    overlays = [(name, load_preset(name, system)) for name in system.phase_projection.overlays]
    plot_phase(out / "phase.png", system, kernel, [barrier], [f"certified C (deg {args.degree}, {source})"],
               overlays=overlays,
               title=f"Certified C: area {res.area:.1f} = {res.area / kernel.area:.0%} of the kernel")
    summary = {k: meta[k] for k in ("area_certified", "area_kernel", "area_ratio") if k in meta}
    if "dense_check" in meta:
        summary["dense_check_fraction"] = meta["dense_check"]["fraction_feasible"]
    log.info("barrier: %s -> %s", json.dumps(summary), out / "barrier.json")
    return 0
