"""Timing of DDPG-SOSP's between-episode computations against their plain forms, side by side.

    python benchmarks/bench_between_episodes.py [--repeats 5] [--bounds 0.5 1.25 3.1 49] [--states 5600]

1. The robust viability kernel of the pendulum's polynomial model (the synthesis' targets, computed at every
   re-synthesis for the refitted model) for several uncertainty bounds: `model_kernel` without its cache
   (pairs that leave K_0 dropped at once, a witness action per state, F and G of the grid once) against the
   plain Jacobi iteration on the full successor table, written out below as the baseline. The masks and iteration counts must be equal.
2. The model's bound over C (`residual_bound`, every episode once a barrier is certified) at `--states` states
   of the constraint set: pruned with the variance cover against the full posterior at every state. The
   bounds must be equal.

Prints one JSON line per measurement: the best of `--repeats` wall times of each side and their ratio.
The threads of numpy's BLAS are whatever the environment sets (the reported `OMP_NUM_THREADS`; one thread
is what a training run uses).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.viability import GridSpec, _nearest, model_kernel
from sosrl.models import learned
from sosrl.models.factories import reference_model
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems import make_system


def plain_kernel(step, grid, action_low, action_high, constraint, e, w_lo, w_hi):
    """The baseline: the full (action, w, state) successor table, then the Jacobi iteration over all of it."""
    S = grid.points()
    actions = np.linspace(action_low, action_high, grid.n_actions)
    n = len(S)
    d = grid.spacing
    span = (w_hi - w_lo) * max(abs(e[k]) / d[k] for k in range(grid.dim))
    ws = np.linspace(w_lo, w_hi, max(1, int(np.ceil(2 * span)) + 1)) if w_hi > w_lo else np.array([w_lo])
    succ = np.empty((len(actions), len(ws), n), dtype=np.int32)
    for k, a in enumerate(actions):
        base = step(S, np.full(n, a))
        for m, w in enumerate(ws):
            idx, inside = _nearest(grid, base + w * e[None, :])
            succ[k, m] = np.where(inside, idx, n)
    mask = np.append(np.asarray(constraint(S), bool), False)
    for it in range(1, 5001):
        alive = np.flatnonzero(mask[:-1])
        ok = np.zeros(len(alive), bool)
        for k in range(len(actions)):
            good = np.ones(len(alive), bool)
            for m in range(len(ws)):
                good &= mask[succ[k, m, alive]]
            ok |= good
        if ok.all():
            return mask[:-1].reshape(grid.shape), it
        mask[alive[~ok]] = False
    raise RuntimeError("no fixed point")


def best_of(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def bench_kernel(system, grid: GridSpec, bound: float, repeats: int) -> None:
    model = nominal_model(system, bound)
    lo, hi = np.asarray(model.box_lo, float), np.asarray(model.box_hi, float)

    def constraint(S):
        ok = np.all((lo <= S) & (hi >= S), axis=1)
        for p in model.constraints:
            ok &= p(S) >= -1e-12
        return ok

    def step(S, a):
        return model.next_state(S, a.reshape(-1, 1), 0.0)

    args = (float(model.action_low[0]), float(model.action_high[0]), constraint, model.e, model.w_lo, model.w_hi)
    t_new, kern = best_of(lambda: model_kernel(model, model.constraints, grid, cache=False), repeats)
    t_old, (mask, it) = best_of(lambda: plain_kernel(step, grid, *args), max(1, repeats // 2))
    print(
        json.dumps(
            {
                "what": "viability kernel",
                "bound": bound,
                "w_lo": round(float(model.w_lo), 4),
                "w_hi": round(float(model.w_hi), 4),
                "area": round(kern.area, 3),
                "iterations": kern.iterations,
                "same_mask": bool(np.array_equal(mask, kern.mask)),
                "same_iterations": it == kern.iterations,
                "plain_s": round(t_old, 3),
                "sosrl_s": round(t_new, 3),
                "speedup": round(t_old / t_new, 1),
                "omp_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
            }
        )
    )


def bench_bound(system, n_states: int, repeats: int) -> None:
    model, _ = reference_model(system, n_episodes=10, seed=0)
    rng = np.random.default_rng(1)
    # states of the constraint set, as many as the bound grid has in C
    S = BarrierManager().box_states([-1.0, -9.0], [1.0, 9.0], system)
    S = S[rng.choice(len(S), min(n_states, len(S)), replace=False)]
    verts = learned.box_vertices(system.action_low, system.action_high)

    def pruned():
        model.gp._cover = None  # the cover is rebuilt after every refit: timed with it
        return learned._pruned_gp_bound(model, S, verts)

    t_full, full = best_of(lambda: learned._gp_bound_at(model, S, verts), repeats)
    t_pruned, pr = best_of(pruned, repeats)
    print(
        json.dumps(
            {
                "what": "bound over C",
                "states": len(S),
                "gp_points": len(model.gp._x),
                "full": [round(v, 6) for v in full],
                "pruned": [round(v, 6) for v in pr],
                "same": bool(np.allclose(full, pr, rtol=1e-12, atol=1e-14)),
                "full_ms": round(1e3 * t_full, 1),
                "pruned_ms": round(1e3 * t_pruned, 1),
                "speedup": round(t_full / t_pruned, 2),
                "omp_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
            }
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--bounds",
        type=float,
        nargs="+",
        default=[0.5, 1.25, 3.1, 49.0],
        help="uncertainty bounds |w| of the kernel's model (a trained model's are 0.1-1.3; the "
        "prior's and one episode's reach 3 and 49)",
    )
    ap.add_argument("--states", type=int, default=5600, help="states of the bound over C (training: 5,000-8,000)")
    args = ap.parse_args()
    system = make_system("pendulum")
    grid = GridSpec((-1.0, -20.0), (1.0, 20.0), (101, 161), 31)  # the synthesis' grid (SynthesisConfig.grid_n)
    for bound in args.bounds:
        bench_kernel(system, grid, bound, args.repeats)
    bench_bound(system, args.states, args.repeats)


if __name__ == "__main__":
    main()
