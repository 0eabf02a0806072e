"""Timing of barrier synthesis: from scratch (true-plant model) and warm-started after a GP refit.

    python benchmarks/bench_synthesis.py [--system NAME] [--degrees 2 4] [--budget 180] [--points 300 600]
        [--regions 1|3] [--wall-gamma G] [--update-rounds 6] [--max-rounds N] [--true-check N]

The defaults are the switched backup law with the walls at rate 1 (`sosrl barrier`, ddpg-sosp); run it
a second time with `--regions 1 --wall-gamma 0.1` side by side for the single-law baseline.

Prints one JSON line per measurement (not run in CI): time, rounds, the certified area (two states) or volume,
and its ratio to the system's reference set (the viability kernel, or the cart-pole's rollout inner
estimate). The learned model is the system's nominal (mismatched) model plus the GPs of the mismatch fitted on
true-plant transitions from uniformly drawn states (the constraint set, coordinates without a constraint over
half the model box) and actions; the warm start is the re-synthesis after refitting on more data
(BarrierManager.update). Sizes are also given as a fraction of the constraint box (`box_fraction`; the
cart-pole's safe-control-gym ellipsoid covers 0.308 of it), and `--true-check N` checks every certified learned
barrier a posteriori on the true plant: N states sampled uniformly in C, the certified backup law applied for
250 steps (`sosrl.barriers.check.true_plant_check`: the one-step condition and invariance, fractions of the N).
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np

from sosrl.barriers.check import dense_check, true_plant_check
from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.synthesis import synthesize
from sosrl.barriers.viability import true_kernel
from sosrl.experiments.config import make_config, with_system
from sosrl.experiments.runner import build_model
from sosrl.models.learned import LearnedModel
from sosrl.models.polynomial_model import nominal_model
from sosrl.polynomial import coordinate_bounds
from sosrl.systems import make_system


def data_box(system) -> tuple[np.ndarray, np.ndarray]:
    """Where the GP's transitions are drawn: the constraints' bounds, half the model box elsewhere."""
    lo, hi = (np.asarray(b, float) for b in system.model_box)
    half = 0.5 * (hi - lo) / 2
    mid = 0.5 * (hi + lo)
    lo, hi = mid - half, mid + half
    for k, b in coordinate_bounds(system.constraints, *system.model_box).items():
        lo[k], hi[k] = -b, b
    return lo, hi


def transitions(system, n, rng):
    lo, hi = data_box(system)
    s = rng.uniform(lo, hi, (n, system.state_dim))
    a = rng.uniform(system.action_low, system.action_high, (n, system.action_dim))
    s1 = system.true_step_batch(s, a)
    return s, a, s1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="pendulum", help="registered system (default pendulum)")
    ap.add_argument("--degrees", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--controller-degree", type=int, default=1)
    ap.add_argument("--budget", type=float, default=180.0)
    ap.add_argument("--max-rounds", type=int, default=None, help="round limit of the from-scratch syntheses")
    ap.add_argument("--update-budget", type=float, default=60.0, help="time guard of the update (ddpg-sosp: 60)")
    ap.add_argument("--update-rounds", type=int, default=6, help="rounds of the update (ddpg-sosp: 6)")
    ap.add_argument("--points", type=int, nargs=2, default=[300, 600], help="GP data before / after the refit")
    ap.add_argument("--skip-true", action="store_true")
    ap.add_argument("--skip-learned", action="store_true")
    ap.add_argument("--regions", type=int, choices=(1, 3), default=3)
    ap.add_argument("--wall-gamma", type=float, default=1.0)
    ap.add_argument(
        "--true-check",
        type=int,
        default=0,
        help="states of the a-posteriori true-plant check of each learned barrier (0: none)",
    )
    ap.add_argument(
        "--check-grid",
        type=int,
        default=None,
        help="dense-check nodes per coordinate (default 21 x 41 for two states, 7 for more)",
    )
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    system = make_system(args.system)
    kernel = true_kernel(system)
    n = system.state_dim
    check = (args.check_grid,) * n if args.check_grid else ((21, 41) if n == 2 else (7,) * n)
    extra = {} if args.max_rounds is None else {"max_rounds": args.max_rounds}

    box = constraint_box_volume(system)
    # the system's grid of the model bound over C (ddpg-sosp's resolved barrier keys)
    bound_grid = tuple(
        make_config("ddpg-sosp", overrides=with_system({}, system.name)).barrier.get(
            "bound_grid", BarrierManager.bound_grid
        )
    )

    def emit(**kw):
        if "area" in kw:
            kw["box_fraction"] = round(kw["area"] / box, 3)
        print(json.dumps(kw), flush=True)

    def true_check(barrier) -> dict:
        if not args.true_check or barrier is None:
            return {}
        tc = true_plant_check(barrier, system, args.true_check, steps=250)
        return {
            "true_plant_check": {
                "n": tc.n_states,
                "condition": round(tc.fraction_condition, 4),
                "invariant": round(tc.fraction_invariant, 4),
                "passed": tc.passed,
            }
        }

    def emit_learned(case: str, degree: int, t0: float, mgr, poly, barrier, **extra) -> None:
        """One learned-model case: the time since t0, the model's bound, the manager's certified area, `extra`."""
        emit(
            case=case,
            system=system.name,
            degree=degree,
            time_s=round(time.perf_counter() - t0, 1),
            w=[np.round(poly.w_lo, 4).tolist(), np.round(poly.w_hi, 4).tolist()],
            area=round(mgr.certified_area, 3),
            ratio=round(mgr.certified_area / kernel.area, 3),
            certified=barrier is not None,
            **extra,
            **true_check(barrier),
        )

    if not args.skip_true:
        for d in args.degrees:
            t = time.perf_counter()
            r = synthesize(
                nominal_model(system.with_true_nominal()),
                degree=d,
                controller_degree=args.controller_degree,
                budget_s=args.budget,
                cache=False,
                regions=args.regions,
                wall_gamma=args.wall_gamma,
                **extra,
            )
            emit(
                case="true-plant from scratch",
                system=system.name,
                degree=d,
                time_s=round(time.perf_counter() - t, 1),
                rounds=r.rounds,
                area=round(r.area, 3),
                ratio=round(r.area / kernel.area, 3),
                reference=kernel.method,
            )
    if args.skip_learned:
        return
    rng = np.random.default_rng(0)
    for d in args.degrees:
        model = learned_model(system)
        model.data.extend(*_targets(system, *transitions(system, args.points[0], rng)))
        model.refit()
        mgr = BarrierManager(
            degree=d,
            controller_degree=args.controller_degree,
            initial_budget_s=args.budget,
            update_budget_s=args.update_budget,
            update_max_rounds=args.update_rounds,
            initial_max_rounds=args.max_rounds,
            cache=False,
            regions=args.regions,
            wall_gamma=args.wall_gamma,
            bound_grid=bound_grid,
        )
        t = time.perf_counter()
        b0 = mgr.initial(model)
        poly = mgr.polynomial_model(model)
        emit_learned("learned from scratch", d, t, mgr, poly, b0)
        model.data.extend(*_targets(system, *transitions(system, args.points[1] - args.points[0], rng)))
        model.refit()
        t = time.perf_counter()
        b1 = mgr.update(model)
        poly = mgr.polynomial_model(model)
        chk = dense_check(mgr.barrier, poly, check) if b1 is not None else None
        emit_learned(
            "learned warm-started update",
            d,
            t,
            mgr,
            poly,
            b1,
            dense_check=None if chk is None else chk.fraction_feasible,
        )


def learned_model(system) -> LearnedModel:
    """The learned model as ddpg-sosp builds it for `system` (its resolved `model.*` keys: the system's prior,
    mean degree, k_delta; sosrl.experiments.runner.build_model), one GP per uncertainty direction."""
    return build_model(system, make_config("ddpg-sosp", overrides=with_system({}, system.name)).model)


def constraint_box_volume(system) -> float:
    """Volume of the box of the constraints' coordinate bounds (the model box where a coordinate has none)."""
    lo, hi = data_box(system)
    full_lo, full_hi = (np.asarray(b, float) for b in system.model_box)
    bounds = coordinate_bounds(system.constraints, full_lo, full_hi)
    widths = [hi[k] - lo[k] if k in bounds else full_hi[k] - full_lo[k] for k in range(system.state_dim)]
    return float(np.prod(widths))


def _targets(system, s, a, s1):
    d = [system.disturbance_target(x, u, y) for x, u, y in zip(s, a, s1)]
    return s, a, d


if __name__ == "__main__":
    main()
