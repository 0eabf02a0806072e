"""How much of the cart-pole's box a quadratic barrier can certify: the largest robustly invariant ellipsoid.

    python benchmarks/invariant_ellipsoid.py [--transitions 3000] [--lambdas 0.99,0.999] [--json FILE]

For the learned model's linear abstraction (`sosrl.barriers.polytope.linear_abstraction`: `s+ = A s + B a + E w`,
`w` in the box of the remainder plus the model's interval over the set's grid nodes, as for the certified
polytope), the ellipsoid `{s : s' Q^-1 s <= 1}` of largest volume that one linear law `a = K s` keeps inside itself
for every `w` of the box, inside the constraint box and with the law inside the action box: for a fixed S-procedure
multiplier `lambda`, a semidefinite program in `(Q, Y = K Q)` (the invariance of an ellipsoid at each corner of the
`w` box, which suffices by convexity; a linear matrix inequality each), maximising `log det Q`; `lambda` on a grid.
Three variants:

- `linear`: the law itself within `|a| <= a_max` on the ellipsoid;
- `saturated`: the saturated law `sat(K s)`, inside the convex hull of `K s` and an auxiliary `H s` with
  `|H s| <= a_max` on the ellipsoid (Hu, Lin and Chen 2002), the invariance required for both;
- `nominal`: `saturated` with no disturbance at all (the linearization alone), an upper bound of the two.

The bound's fixed point is the polytope's: start from the bound over the start box's nodes, take the ellipsoid, and
repeat with the bound over its nodes (one-cell dilation) until that lies inside the box certified for. The result
bounds what a barrier of degree 2 with a linear backup law can certify here, against the reference set.
Needs cvxpy (the `dev` or `bench` extra); each program takes 20-90 s with SCS on one core.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.polytope import constraint_box, linear_abstraction
from sosrl.io import atomic_write_text
from sosrl.models.factories import identified_model
from sosrl.systems import make_system

#: the reference set of the true plant (saturated-LQR rollouts from a 20^4 grid) as a fraction of the box
REFERENCE_FRACTION = 0.609


def largest_ellipsoid(A, B, E, Cx, a_max, w_lo, w_hi, lam: float, saturated: bool):
    """(Q, K, volume fraction of the unit box [-1, 1]^n) of the program above in scaled coordinates, or None."""
    import cvxpy as cp

    n = A.shape[0]
    Q = cp.Variable((n, n), symmetric=True)
    Y, Z = cp.Variable((1, n)), cp.Variable((1, n))
    laws = [A @ Q + B @ Y] + ([A @ Q + B @ Z] if saturated else [])
    bounded = Z if saturated else Y
    cons = [Q >> 1e-9 * np.eye(n), cp.bmat([[np.array([[a_max**2]]), bounded], [bounded.T, Q]]) >> 0]
    if saturated:  # K itself is free: bound it loosely so the program stays well posed
        cons.append(cp.bmat([[np.array([[100.0 * a_max**2]]), Y], [Y.T, Q]]) >> 0)
    zero = np.zeros((1, n))
    for law, corner in itertools.product(laws, itertools.product(*zip(w_lo, w_hi))):
        d = (E @ np.asarray(corner)).reshape(n, 1)
        M = cp.bmat([[lam * Q, zero.T, law.T], [zero, np.array([[1.0 - lam]]), d.T], [law, d, Q]])
        cons.append(0.5 * (M + M.T) >> 0)
    cons += [c @ Q @ c <= 1.0 for c in Cx]
    prob = cp.Problem(cp.Maximize(cp.log_det(Q)), cons)
    try:
        prob.solve(solver="SCS")
    except cp.SolverError:
        return None
    if prob.status not in ("optimal", "optimal_inaccurate") or Q.value is None:
        return None
    Qv = 0.5 * (Q.value + Q.value.T)
    if np.min(np.linalg.eigvalsh(Qv)) <= 0:
        return None
    unit_ball = np.pi ** (n / 2) / math.gamma(n / 2 + 1)
    return Qv, Y.value @ np.linalg.inv(Qv), unit_ball * np.sqrt(np.linalg.det(Qv)) / 2.0**n


def fixed_point(lin, start_box, Cx, a_max, scale, lambdas, variant: str, max_iters: int, log):
    """The ellipsoid of `variant` at the fixed point of the bound: dict of its volume, bound and iterations."""
    n = lin.A.shape[0]
    Si = np.diag(1.0 / scale)
    A, B, E = Si @ lin.A @ np.diag(scale), Si @ lin.B.reshape(n, 1), Si @ lin.E
    Cs = Cx @ np.diag(scale)
    X = lin.nodes / scale[None, :]
    if variant == "nominal":
        w_lo = w_hi = np.zeros(lin.E.shape[1])
    else:
        start_lo, start_hi = (np.asarray(v, float) for v in start_box)
        w_lo, w_hi = lin.bound(np.all((lin.nodes >= start_lo) & (lin.nodes <= start_hi), axis=1))
    history = []
    for it in range(1, max_iters + 1):
        best = None
        for lam in lambdas:
            t0 = time.perf_counter()
            r = largest_ellipsoid(A, B, E, Cs, a_max, w_lo, w_hi, lam, variant != "linear")
            log(
                f"  {variant} iteration {it} lambda {lam}: {'none' if r is None else f'{r[2]:.4f}'} of the box "
                f"({time.perf_counter() - t0:.0f} s)"
            )
            if r is not None and (best is None or r[2] > best[2]):
                best = (*r, lam)
        if best is None:
            return {"variant": variant, "fraction": None, "iterations": history}
        Qv, _, frac, lam = best
        history.append({"w_lo": w_lo.tolist(), "w_hi": w_hi.tolist(), "fraction": frac, "lambda": lam})
        if variant == "nominal":
            return {"variant": variant, "fraction": frac, "fixed_point": True, "iterations": history}
        inside = np.einsum("ni,ij,nj->n", X, np.linalg.inv(Qv), X) <= 1.0
        n_lo, n_hi = lin.bound(inside)
        if np.all(n_lo >= w_lo) and np.all(n_hi <= w_hi):
            return {"variant": variant, "fraction": frac, "fixed_point": True, "iterations": history}
        w_lo, w_hi = np.minimum(w_lo, n_lo), np.maximum(w_hi, n_hi)
    return {"variant": variant, "fraction": None, "fixed_point": False, "iterations": history}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--transitions", type=int, default=3000, help="identification transitions of the model")
    ap.add_argument("--lambdas", default="0.99,0.999", help="S-procedure multipliers tried (comma-separated)")
    ap.add_argument("--variants", default="linear,saturated,nominal")
    ap.add_argument("--max-iters", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    lambdas = [float(v) for v in args.lambdas.split(",")]
    variants = args.variants.split(",")
    if not lambdas or not all(0.0 < v < 1.0 for v in lambdas):
        ap.error(f"--lambdas must lie in (0, 1), got {args.lambdas}")
    if not set(variants) <= {"linear", "saturated", "nominal"}:
        ap.error(f"--variants: linear, saturated, nominal; got {args.variants}")
    system = make_system("cartpole")
    model = identified_model(system, args.transitions, seed=args.seed)
    lin = linear_abstraction(model)
    scale = np.asarray(system.model_box[1], float)
    results = []
    for variant in variants:
        out = fixed_point(
            lin,
            system.start_box,
            constraint_box(system),
            float(system.action_high[0]),
            scale,
            lambdas,
            variant,
            args.max_iters,
            print,
        )
        frac = out["fraction"]
        print(
            f"{variant}: "
            + (
                "no ellipsoid at a fixed point"
                if frac is None
                else f"{frac:.4f} of the box = {frac / REFERENCE_FRACTION:.3f} of the reference set"
            )
        )
        results.append(out)
    if args.json:
        atomic_write_text(args.json, json.dumps({"transitions": args.transitions, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
