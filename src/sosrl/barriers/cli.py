"""`sosrl barrier`: synthesize a certified SOS barrier, check it densely, write barrier.json and a phase portrait."""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

HELP = "synthesize a certified polynomial barrier (SOS) and plot it against the viability kernel"

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (barrier.json, phase.png)")
    p.add_argument("--degree", type=int, default=4, help="degree of the free barrier polynomial (even, 2..8)")
    p.add_argument("--controller-degree", type=int, default=1, help="degree of the backup increment z(s)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--bound", type=float, default=None,
                     help="nominal (mismatched) model with a uniform bound |w| <= W on the rate row")
    src.add_argument("--model", choices=("true", "nominal"), default="true",
                     help="true: true-plant model (only the Chebyshev remainder); nominal: the m = l = 1.4 model "
                          "with --prior-bound")
    p.add_argument("--prior-bound", type=float, default=1.0, help="bound |w| for --model nominal")
    p.add_argument("--budget", type=float, default=180.0, help="time budget in seconds")
    p.add_argument("--gamma", type=float, default=0.1, help="decay rate of h(s+) >= (1 - gamma) h(s)")
    p.add_argument("--solver", choices=("clarabel", "csdp", "scs"), default="clarabel")
    p.add_argument("--regions", type=int, choices=(1, 3), default=3,
                   help="backup law: 1 polynomial, or 3 = switched (saturated-LQR regions, each its own polynomial)")
    p.add_argument("--wall-gamma", type=float, default=1.0,
                   help="decay rate of the walls' condition (1: the successor stays inside the walls; "
                        "--gamma for the same rate as the free polynomial)")
    p.add_argument("--no-walls", action="store_true", help="a single polynomial (no 1 - theta^2 >= 0 barrier)")
    p.add_argument("--thetadot-bound", type=float, default=20.0, help="|thetadot| box of the model")
    p.add_argument("--check-grid", type=int, nargs=2, default=(61, 121), metavar=("NTH", "NTHDOT"),
                   help="grid of the dense check (0 0 to skip)")
    p.add_argument("--cache-dir", default=None, help="cache folder (default $SOSRL_CACHE_DIR or ~/.cache/sosrl)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")


def run(args) -> int:
    from sosrl.barriers.check import dense_check
    from sosrl.barriers.synthesis import pendulum_model, synthesize
    from sosrl.barriers.viability import true_plant_kernel
    from sosrl.envs.pendulum import PendulumParams, PendulumSystem
    from sosrl.plots.phase import plot_phase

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
    out = Path(args.out)
    cache = False if args.no_cache else args.cache_dir
    params = PendulumParams()
    if args.bound is not None:
        model, source = pendulum_model(params, args.bound, thetadot_bound=args.thetadot_bound), f"nominal, |w| <= {args.bound}"
    elif args.model == "nominal":
        model, source = pendulum_model(params, args.prior_bound, thetadot_bound=args.thetadot_bound), \
            f"nominal, |w| <= {args.prior_bound}"
    else:
        true = PendulumParams(nominal_mass=params.mass, nominal_length=params.length)
        model, source = pendulum_model(true, 0.0, thetadot_bound=args.thetadot_bound), "true plant"
    t0 = time.perf_counter()
    res = synthesize(model, degree=args.degree, gamma=args.gamma, budget_s=args.budget,
                     controller_degree=args.controller_degree, walls=not args.no_walls, solver=args.solver,
                     cache=cache, regions=args.regions, wall_gamma=args.wall_gamma)
    if res.barrier is None:
        raise ValueError(f"no barrier could be certified: {res.reason}")
    out.mkdir(parents=True, exist_ok=True)
    kernel = true_plant_kernel(params, cache=cache if cache is not None else None)
    barrier = res.barrier
    meta = dict(barrier.metadata)
    meta.update({"area_certified": res.area, "area_kernel": kernel.area, "area_ratio": res.area / kernel.area,
                 "model": source, "synthesis_time_s": res.time_s, "wall_time_s": time.perf_counter() - t0,
                 "history": [r.__dict__ for r in res.history], "from_cache": res.reason == "cached"})
    if args.check_grid[0] > 0:
        chk = dense_check(barrier, model, tuple(args.check_grid))
        meta["dense_check"] = {"grid": list(args.check_grid), "states": chk.n_states,
                               "fraction_feasible": chk.fraction_feasible, "fraction_backup": chk.fraction_backup,
                               "inside_constraints": chk.inside_constraints}
    barrier = dataclasses.replace(barrier, metadata=meta)
    barrier.save(out / "barrier.json")
    plot_phase(out / "phase.png", kernel, [barrier], [f"certified C (deg {args.degree}, {source})"],
               PendulumSystem(params),
               title=f"Certified C: area {res.area:.1f} = {res.area / kernel.area:.0%} of the kernel")
    summary = {k: meta[k] for k in ("area_certified", "area_kernel", "area_ratio") if k in meta}
    if "dense_check" in meta:
        summary["dense_check_fraction"] = meta["dense_check"]["fraction_feasible"]
    log.info("barrier: %s -> %s", json.dumps(summary), out / "barrier.json")
    return 0
