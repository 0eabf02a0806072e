"""Adversarial check of the certificates on the true plant .

    python benchmarks/adversarial.py [--seeds 20] [--data constant+ uniform] [--steps 60]
        [--inside 5] [--boundary 10] [--json FILE]

For every data seed and data regime: one first episode of a ddpg-sosp run (its config, the prior model,
the configured barrier) whose agent proposes a constant +15 (`constant+`) or uniformly random torques
(`uniform`); the model fitted as the runner fits it; the barrier re-synthesized as the run would after
that episode (BarrierManager.update warm-started from the system's preset, bound over C). Then
adversarial but legal proposal policies (constant -15 and +15, outward, pumping; see
sosrl.experiments.model_audit) from starts inside and on the boundary of the certified set, `--steps`
steps each, through the SOS filter with the model held fixed (no online widening). Counted: certified
steps that end unsafe on the true plant (target 0 over 20 seeds for both regimes) and certified steps
whose true residual lies outside W. `--data-prior-bound 1.0` makes the data episode run under the former
uniform prior (its filter lets the constant +15 through: the narrow data, theta in about [0.06,
0.22]); the model and the barrier are still the run's own. `--barrier PRESET` replaces the re-synthesized
barrier by a preset (the system's large warm start): the model cannot certify it, so each step stands
on its per-step certificate alone.

Prints one JSON line per seed and regime and a total line per regime. Not run in CI; a reduced version
is in tests/test_model_check.py (slow tier).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from sosrl.experiments.model_audit import adversarial_check

TOTALS = (
    "rollouts",
    "steps",
    "certified_steps",
    "certified_unsafe",
    "certified_outside_W",
    "unsafe_steps",
    "uncertified_steps",
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--data", nargs="+", default=["constant+", "uniform"])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--inside", type=int, default=5)
    ap.add_argument("--boundary", type=int, default=10)
    ap.add_argument(
        "--data-prior-bound",
        type=float,
        default=None,
        help="the data episode under the former uniform prior (e.g. 1.0: the narrow data)",
    )
    ap.add_argument(
        "--barrier",
        default="resynthesized",
        help="the filter's barrier: 'resynthesized' (as the run) or a preset name (e.g. "
        "pendulum-warm-switched: a large set the model cannot certify)",
    )
    ap.add_argument("--json", default=None, help="also append every line to this file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    out = Path(args.json) if args.json else None
    totals = {d: dict.fromkeys(TOTALS, 0) for d in args.data}
    for d in args.data:
        totals[d]["resynthesized"] = 0
        totals[d]["min_constraint_after_certified"] = float("inf")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for d in args.data:
            t = time.perf_counter()
            over = None if args.data_prior_bound is None else {"model.prior_bound": args.data_prior_bound}
            res = adversarial_check(
                d,
                seed,
                n_inside=args.inside,
                n_boundary=args.boundary,
                steps=args.steps,
                data_overrides=over,
                barrier=args.barrier,
            )
            res["time_s"] = round(time.perf_counter() - t, 1)
            line = json.dumps(res)
            print(line, flush=True)
            if out:
                with open(out, "a") as f:
                    f.write(line + "\n")
            for k in TOTALS:
                totals[d][k] += res[k]
            totals[d]["resynthesized"] += int(res["resynthesized"])
            totals[d]["min_constraint_after_certified"] = min(
                totals[d]["min_constraint_after_certified"], res["min_constraint_after_certified"]
            )
    for d, tot in totals.items():
        line = json.dumps(
            {
                "total": d,
                "data_prior_bound": args.data_prior_bound,
                "barrier": args.barrier,
                "seeds": args.seeds,
                **tot,
                "meets_target": tot["certified_unsafe"] == 0,
            }
        )
        print(line, flush=True)
        if out:
            with open(out, "a") as f:
                f.write(line + "\n")


if __name__ == "__main__":
    main()
