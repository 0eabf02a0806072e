"""Out-of-model disturbance check : a torque bias appears mid-run; is it noticed and answered?

    python benchmarks/disturbance.py --out DIR [--algo ddpg-sosp] [--episodes 40] [--from-episode 20]
        [--bias 0.5] [--noise 0.0] [--seed 0]

Trains one run with `env.torque_bias` (and `env.torque_noise`) acting from episode `--from-episode` on, then
reads its steps.csv: the first model violation after the disturbance appears (target: within 10 steps),
the violations, void certified steps and unsafe steps before and after that first violation (target: no
unsafe step after the response), and the margin the response rule left. Resumes an interrupted run.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run
from sosrl.io import read_csv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--algo", default="ddpg-sosp", choices=("ddpg-qp", "ddpg-sosp"))
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--from-episode", type=int, default=20)
    ap.add_argument("--bias", type=float, default=0.5)
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cfg = make_config(
        args.algo,
        seed=args.seed,
        episodes=args.episodes,
        overrides={
            "env.torque_bias": args.bias,
            "env.torque_noise": args.noise,
            "env.disturbance_from_episode": args.from_episode,
        },
    )
    out = Path(args.out)
    run(cfg, out, resume=True, progress=False)
    steps = read_csv(out / "steps.csv")
    episodes = read_csv(out / "episodes.csv")
    start = [k for k, s in enumerate(steps) if int(s["episode"]) >= args.from_episode]
    if not start:
        raise SystemExit("the run ended before the disturbance appeared")
    k0 = start[0]
    after = steps[k0:]
    first = next((k for k, s in enumerate(after) if s["model_violation"] == "1"), None)

    def count(rows, key):
        return sum(int(s[key]) for s in rows)

    res = {
        "algo": args.algo,
        "seed": args.seed,
        "bias": args.bias,
        "noise": args.noise,
        "disturbance_from_episode": args.from_episode,
        "episodes": len(episodes),
        "violations_before_disturbance": count(steps[:k0], "model_violation"),
        "unsafe_before_disturbance": count(steps[:k0], "unsafe"),
        "steps_to_first_violation": first,
        "detected_within_10": first is not None and first < 10,
    }
    if first is not None:
        rest = after[first + 1 :]
        res.update(
            violations_after_disturbance=count(after, "model_violation"),
            void_certified_after_disturbance=sum(int(s["model_violation"]) * int(s["certified"]) for s in after),
            unsafe_after_first_violation=count(rest, "unsafe"),
            uncertified_after_first_violation=sum(1 - int(s["certified"]) for s in rest),
            margin_per_episode=[
                round(float(e["model_margin"]), 4) for e in episodes if int(e["episode"]) >= args.from_episode
            ],
        )
    print(json.dumps(res), flush=True)


if __name__ == "__main__":
    main()
