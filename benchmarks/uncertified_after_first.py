"""Certified, recovering and uncertified steps in episode 1 and after it, under adversarial agents, any system.

    python benchmarks/uncertified_after_first.py [--system car-following] [--filter sos] [--seeds 5]
        [--episodes 5] [--policies uniform constant+ constant- bang-bang-4 bang-bang-20] [--json FILE]

For every seed and proposal policy: `sosrl.make_safe_env(system, filter=..., seed=seed)`, then `1 + --episodes`
episodes driven by the policy, each closed with `end_episode()` as a run closes it (model refit, the filter's
update, barrier re-synthesis where the configuration has it). Policies on the action box: uniform random,
constant at the upper or the lower end of every action coordinate (full throttle, full brake), and bang-bang
between the two ends with a period of 4 or 20 steps. Counted per episode group (episode 1; episodes 2 and
later): steps, certified, uncertified (every step that is not certified), recovering (started outside the
filter's certified set: `info["recovering"]`, 0 where it does not exist), unsafe steps and model violations.

Prints one JSON line per seed and policy and a total line per policy. Not run in CI.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from json_lines import add_output_options, line_writer

import sosrl
from sosrl.config.text import parse_overrides

POLICIES = ("uniform", "constant+", "constant-", "bang-bang-4", "bang-bang-20")
COUNTS = ("steps", "certified", "uncertified", "recovering", "unsafe", "model_violations")


def proposal(policy: str, low, high, k: int, rng) -> np.ndarray:
    if policy == "uniform":
        return rng.uniform(low, high)
    if policy == "constant+":
        return high.copy()
    if policy == "constant-":
        return low.copy()
    period = int(policy.rsplit("-", 1)[1])
    return high.copy() if (k // period) % 2 == 0 else low.copy()


def run(system: str, flt: str, seed: int, policy: str, episodes: int, options: dict) -> dict:
    env = sosrl.make_safe_env(system, filter=flt, seed=seed, **options)
    low = np.asarray(env.action_space.low, float)
    high = np.asarray(env.action_space.high, float)
    rng = np.random.default_rng(1000 + seed)
    groups = {"first": dict.fromkeys(COUNTS, 0), "after": dict.fromkeys(COUNTS, 0)}
    for ep in range(1 + episodes):
        g = groups["first" if ep == 0 else "after"]
        env.reset(seed=seed + ep)
        k, done = 0, False
        while not done:
            a = proposal(policy, low, high, k, rng).astype(np.float32)
            _obs, _r, term, trunc, info = env.step(a)
            done = bool(term or trunc)
            k += 1
            g["steps"] += 1
            g["certified"] += int(bool(info["certified"]))
            g["uncertified"] += int(not info["certified"])
            g["recovering"] += int(bool(info.get("recovering", False)))
            g["unsafe"] += int(bool(info.get("unsafe", False)))
            g["model_violations"] += int(bool(info.get("model_violation", False)))
        env.end_episode()
    return {"system": system, "filter": flt, "seed": seed, "policy": policy, **groups}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="car-following")
    ap.add_argument("--filter", default="sos", choices=("sos", "qp"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=5, help="episodes after the first")
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    add_output_options(ap)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    options = parse_overrides(args.set)
    emit = line_writer(args.json)

    for policy in args.policies:
        total = {"first": dict.fromkeys(COUNTS, 0), "after": dict.fromkeys(COUNTS, 0)}
        per_seed_after = []
        for seed in range(args.seeds):
            res = run(args.system, args.filter, seed, policy, args.episodes, options)
            emit(res)
            for g in total:
                for c in COUNTS:
                    total[g][c] += res[g][c]
            per_seed_after.append(res["after"]["uncertified"])
        emit(
            {
                "total": policy,
                "system": args.system,
                "filter": args.filter,
                "seeds": args.seeds,
                "episodes_after_first": args.episodes,
                **total,
                "uncertified_after_first_per_seed": per_seed_after,
            }
        )


if __name__ == "__main__":
    main()
