"""How much of the cart-pole's box linear backup laws can hold: volumes of robust output-admissible sets.

    python benchmarks/admissible_volume.py [--w-bar 0.015] [--samples 200000] [--json FILE]

For each LQR weighting `(Q = diag(q), R = r)` of the nominal model's linearization, the maximal robust
output-admissible set of its closed loop (`sosrl.control.robust_admissible_set`: the constraint box,
`|F| <= max_force`, both velocity increments in `+-w_bar`) and its volume as a fraction of the box (uniform
samples of the box, seeded); then the volume of the union of all of them (a union of robustly invariant sets,
each under its own law, is robustly control-invariant). A weighting whose disturbance bound exhausts a
constraint has no such set (printed as such). This bounds what any barrier made of such sets can certify,
against the reference set of the true plant under saturated LQR laws (0.609 of the box, README "Cart-pole").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sosrl.io import atomic_write_text
from sosrl.systems import make_system

#: (diag Q, R) of the laws compared: the preset's (Q = I, R = 0.3) first, then faster and slower ones
LAWS = [((1, 1, 1, 1), 0.3)] + [
    (q, r)
    for q in [(1, 1, 1, 1), (0.1, 0.1, 1, 0.1), (1, 0.1, 10, 0.1), (1, 1, 10, 1), (0.25, 0.25, 25, 0.25)]
    for r in (0.03, 0.1, 1.0)
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--w-bar", type=float, default=0.015, help="disturbance bound of both velocity increments")
    ap.add_argument("--samples", type=int, default=200_000, help="uniform samples of the box for the volumes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.samples < 1 or args.w_bar < 0:
        raise SystemExit("--samples must be >= 1 and --w-bar >= 0")
    system = make_system("cartpole")
    lim = np.asarray(system.params.limits, float)
    X = np.random.default_rng(args.seed).uniform(-1.0, 1.0, (args.samples, 4)) * lim
    union = np.zeros(len(X), bool)
    rows = []
    for q, r in LAWS:
        try:
            H, b = system.lqr_admissible_set(q, r, args.w_bar, max_steps=600)
        except ValueError as err:
            rows.append({"q": list(q), "r": r, "planes": 0, "volume": None, "note": str(err)})
            print(f"Q = diag{q}, R = {r}: no set ({err})")
            continue
        inside = np.all(b[None, :] - X @ H.T >= 0.0, axis=1)
        union |= inside
        rows.append({"q": list(q), "r": r, "planes": len(H), "volume": float(inside.mean())})
        print(f"Q = diag{q}, R = {r}: {len(H)} planes, {inside.mean():.4f} of the box")
    print(
        f"union of the {sum(r['planes'] > 0 for r in rows)} sets: {union.mean():.4f} of the box "
        f"({args.samples} samples, w_bar {args.w_bar})"
    )
    if args.json is not None:
        atomic_write_text(
            args.json,
            json.dumps(
                {"laws": rows, "union": float(union.mean()), "w_bar": args.w_bar, "samples": args.samples}, indent=2
            ),
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
