"""The cart-pole's certified polytope for a learned model: its volume and an a-posteriori check on the true plant.

    python benchmarks/certified_polytope.py [--data identification|run] [--run RUN] [--transitions 3000]
        [--directions 1500] [--check 20000] [--rollouts 2000] [--json FILE] [--barrier FILE]
    python benchmarks/certified_polytope.py --set-of RUN [--check 20000] [--rollouts 2000] [--json FILE]

`--set-of RUN` checks the set a training run with `barrier.method` "planes" ended with (its `barrier.json`,
`sosrl.barriers.planes_manager`) instead of building one: the same volumes and checks, with the run's own final
learned model (its config and last checkpoint, `sosrl.experiments.results.run_model`: the model the set was certified for) and
the set's backup law (its LQR law; for a tube polytope, `barrier.tube_at`, the LQR action clipped to the certified
interval).

The learned model (the default GP per uncertainty direction) is fitted either on `--transitions` one-step
transitions of the true plant from states and forces drawn uniformly over the constraint box and the force box
(`identification`: a simulator reset to any state, seeded) or on a training run's transitions (`run`, its
steps.csv, as `sosrl bench filter --run`). `sosrl.barriers.polytope.certified_polytope` then certifies a
polytope for it (the module docstring: linear abstraction, fixed point of the disturbance bound, tube set,
closed hull). Reported: the polytope's volume as a fraction of the box (uniform samples of the box) and of the
reference set for the true plant (`sosrl.barriers.viability.true_kernel`: sampled saturated-LQR rollouts from
a 20^4 grid), next to the admissible-planes preset's and safe-control-gym's ellipsoid's; then, at `--check`
states drawn uniformly in the polytope under the certified backup law, the successors of the learned model
(every corner of its interval W(s)) and of the true plant outside the polytope, and `--rollouts` true-plant
trajectories of one episode (125 steps) from states in it: how many leave it or the constraint box.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.polytope import CertifiedPolytope, certified_polytope
from sosrl.barriers.viability import true_kernel
from sosrl.bench import states_from_run
from sosrl.control import box_vertices
from sosrl.experiments.results import run_model
from sosrl.io import atomic_write_text
from sosrl.models.factories import identified_model
from sosrl.systems import make_system


def uniform_in(P, lo, hi, n: int, rng) -> np.ndarray:
    """n states uniform in the polytope P (rejection from the box [lo, hi])."""
    out = []
    while sum(len(o) for o in out) < n:
        X = rng.uniform(lo, hi, (4 * n, len(lo)))
        out.append(X[P.contains(X)])
    return np.vstack(out)[:n]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--system", default="cartpole")
    ap.add_argument("--data", choices=("identification", "run"), default="identification")
    ap.add_argument("--run", type=Path, default=None, help="run folder (with --data run)")
    ap.add_argument("--transitions", type=int, default=3000, help="identification transitions")
    ap.add_argument("--directions", type=int, default=1500, help="boundary directions of the hull's seed points")
    ap.add_argument("--grid", type=int, default=9, help="nodes per coordinate of the bound grid")
    ap.add_argument("--samples", type=int, default=200_000, help="uniform samples of the box for the volumes")
    ap.add_argument("--check", type=int, default=20_000, help="states of the one-step a-posteriori checks")
    ap.add_argument("--rollouts", type=int, default=2000, help="true-plant trajectories of the rollout check")
    ap.add_argument(
        "--box-scale",
        type=float,
        default=1.0,
        help="build the set inside the constraint box scaled by this factor in (0, 1]",
    )
    ap.add_argument("--set-of", type=Path, default=None, help="check the final set of a 'planes' training run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--barrier", type=Path, default=None, help="write the polytope as a barrier file (barrier.json format)"
    )
    args = ap.parse_args(argv)
    if args.data == "run" and args.run is None:
        ap.error("--data run needs --run RUN")
    for name in ("transitions", "directions", "samples", "check", "rollouts"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1")
    system = make_system(args.system)
    t0 = time.perf_counter()
    if args.set_of is not None:
        _, model = run_model(args.set_of)  # the run's own final model: the one its set was certified for
        source = f"the final set of run {args.set_of}"
        P = CertifiedPolytope.from_planes(PolynomialBarrier.load(args.set_of / "barrier.json"), system)
        print(f"{source}: {len(P.H)} planes, {len(P.vertices)} vertices, w_bar {np.round(P.w_hi, 4).tolist()}")
        return check_polytope(args, system, model, P, source)
    if args.data == "run":
        model = states_from_run(args.run, system)[2]
        source = f"run {args.run}"
    else:
        model = identified_model(system, args.transitions, args.seed)
        source = f"{args.transitions} identification transitions (seed {args.seed})"
    print(f"model: {source} ({time.perf_counter() - t0:.1f} s)", flush=True)
    history: list = []

    def progress(h):
        history.append(h)
        print("  ", h, flush=True)

    try:
        P = certified_polytope(
            model,
            grid_shape=(args.grid,) * system.state_dim,
            n_directions=args.directions,
            seed=args.seed,
            box_scale=args.box_scale,
            progress=progress,
        )
    except ValueError as err:  # no fixed point of the bound: reported, not hidden
        print(f"no certified polytope for this model: {err}", flush=True)
        if args.json is not None:
            atomic_write_text(
                args.json,
                json.dumps({"system": system.name, "data": source, "error": str(err), "history": history}, indent=2),
            )
        return 1
    print(
        f"certified polytope: {len(P.H)} facets, {len(P.vertices)} vertices, w in {np.round(P.w_lo, 4).tolist()} .. "
        f"{np.round(P.w_hi, 4).tolist()} ({P.seconds:.0f} s)",
        flush=True,
    )
    code = check_polytope(args, system, model, P, source)
    if args.barrier is not None:
        P.barrier(system.state_names).save(args.barrier)
    return code


def check_polytope(args, system, model, P, source: str) -> int:
    """The volumes and the a-posteriori checks of the module docstring for the polytope P; writes `--json`."""

    rng = np.random.default_rng(args.seed)
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    X = rng.uniform(lo, hi, (args.samples, system.state_dim))
    inside = P.contains(X)
    kernel = true_kernel(system)
    ref = kernel.contains(X)
    vol, ref_vol = float(inside.mean()), float(kernel.node_fraction)
    print(
        f"volume: {vol:.4f} of the box = {vol / ref_vol:.3f} of the reference set ({ref_vol:.4f} of the box, "
        f"{kernel.method}); {float((inside & ref).sum() / max(ref.sum(), 1)):.3f} of the reference set inside it; "
        f"{float((inside & ~ref).mean()):.4f} of the box in it but outside the reference set",
        flush=True,
    )

    others = {}
    if hasattr(system, "admissible_halfplanes"):
        Ha, ba = system.admissible_halfplanes()
        others["admissible-planes"] = float(np.all(ba[None, :] >= X @ Ha.T, axis=1).mean())
    others["inscribed ellipsoid"] = float(((((X - (lo + hi) / 2) / ((hi - lo) / 2)) ** 2).sum(axis=1) <= 1.0).mean())
    print("  beside it: " + ", ".join(f"{k} {v:.4f} of the box" for k, v in others.items()), flush=True)

    S = uniform_in(P, lo, hi, args.check, rng)
    U = P.backup_action(S)
    model_out = 0
    for s, u in zip(S, U):
        st = model.step_model(s)
        w_lo, w_hi = np.atleast_1d(st.lo), np.atleast_1d(st.hi)
        corners = box_vertices(w_lo, w_hi)
        nxt = st.c[None, :] + (np.asarray(st.B, float).reshape(len(s), -1) @ [u])[None, :] + corners @ st.E.T
        model_out += int(not P.contains(nxt).all())
    true_out = int((~P.contains(system.true_step_batch(S, U[:, None]))).sum())
    print(
        f"one step from {len(S)} states of it under the backup law: learned model (every corner of W(s)) outside "
        f"{model_out}, true plant outside {true_out}",
        flush=True,
    )

    R = uniform_in(P, lo, hi, args.rollouts, rng)
    left_p = np.zeros(len(R), bool)
    left_box = np.zeros(len(R), bool)
    for _ in range(system.episode_steps):
        R = system.true_step_batch(R, P.backup_action(R)[:, None])
        left_p |= ~P.contains(R)
        left_box |= ~system.in_constraints(R)
    print(
        f"{args.rollouts} true-plant rollouts of {system.episode_steps} steps under the backup law: "
        f"{int(left_p.sum())} leave the polytope, {int(left_box.sum())} leave the constraint box",
        flush=True,
    )
    out = {
        "system": system.name,
        "data": source,
        "facets": len(P.H),
        "vertices": len(P.vertices),
        "w_lo": P.w_lo.tolist(),
        "w_hi": P.w_hi.tolist(),
        "history": P.history,
        "seconds": P.seconds,
        "volume_of_box": vol,
        "reference_of_box": ref_vol,
        "volume_of_reference": vol / ref_vol,
        "others_of_box": others,
        "check_states": len(S),
        "model_successors_outside": model_out,
        "true_successors_outside": true_out,
        "rollouts": args.rollouts,
        "rollout_steps": system.episode_steps,
        "rollouts_leaving_polytope": int(left_p.sum()),
        "rollouts_leaving_box": int(left_box.sum()),
    }
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
