"""The yardstick through the filter: what the safe set costs a controller that already knows the task.

    python benchmarks/yardstick_filtered.py [--system car-following] [--filter sos] [--episodes 3] [--seed 0]
        [--in-set] [--set KEY=VALUE ...] [--json FILE]

`sosrl.make_safe_env(system, filter=..., seed=seed, **options)` (the runner's construction: the learned model, the
compensator, the filter's set) driven by the system's reference controller (`reference_controller()`, the
report's yardstick), which proposes from the true state at every step; each episode is closed with
`end_episode()` as a run closes it, so the model learns from the filtered yardstick's transitions. Every episode
also rolls the reference out alone on the true plant from the same start. Per episode: the two returns and their
ratio (the filtered over the unfiltered cost), the steps the filter corrected (`intervened`), the steps whose
applied action differs from the proposal (`changed`: the compensator's output included), the uncertified and unsafe
steps.

A learner filtered by the same set cannot do better than the best policy inside it; when the filtered yardstick
already costs many times the yardstick, so does any filtered learner that acts like it. `--in-set` (a reference
controller that takes a `barrier`: car-following's planner) also plans inside the filter's set: the reference's
plan that keeps the set's one-step conditions on the true plant at every step (what every certified step of a
filtered controller satisfies), rolled out from each episode's start; its cost over the reference's is what the set
itself costs, before any uncertainty. Prints one JSON line per episode and a total line. Not run in CI.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np
from json_lines import add_output_options, line_writer

import sosrl
from sosrl.config.text import parse_overrides
from sosrl.experiments.reference import rollout_return

#: an applied action within this of the proposal (relative to the box's half-width) counts as unchanged
CHANGED_TOL = 1e-9


def episode(env, system, policy, seed: int) -> tuple[dict, np.ndarray]:
    """One filtered episode of `policy` from the start of `reset(seed=seed)` and its unfiltered twin: the counts and
    the start."""
    _obs, info = env.reset(seed=seed)
    start = np.asarray(info["state"], float)
    half = 0.5 * (np.asarray(system.action_high, float) - np.asarray(system.action_low, float))
    total, intervened, changed, uncertified, unsafe, steps, done = 0.0, 0, 0, 0, 0, 0, False
    while not done:
        a = np.asarray(policy(np.asarray(env.unwrapped.state, float)), float).reshape(-1)
        _obs, r, term, trunc, info = env.step(a.astype(np.float32))
        done = bool(term or trunc)
        steps += 1
        total += float(info.get("env_reward", r))
        intervened += int(bool(info["intervened"]))
        changed += int(np.max(np.abs(np.asarray(info["action"], float) - a) / half) > CHANGED_TOL)
        uncertified += int(not info["certified"])
        unsafe += int(bool(info.get("unsafe", False)))
    env.end_episode()
    alone, alone_unsafe = rollout_return(system, policy, start, steps)
    return {
        "return_filtered": total,
        "return_alone": alone,
        "cost_ratio": total / alone if alone < 0 else float("nan"),
        "steps": steps,
        "intervened": intervened,
        "changed": changed,
        "uncertified": uncertified,
        "unsafe": unsafe,
        "unsafe_alone": alone_unsafe,
    }, start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="car-following")
    ap.add_argument("--filter", default="sos", choices=("sos", "qp"))
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--in-set", action="store_true", help="also plan inside the filter's set (module docstring)")
    add_output_options(ap)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    logging.basicConfig(level=logging.ERROR)
    options = parse_overrides(args.set)
    emit = line_writer(args.json)
    env = sosrl.make_safe_env(args.system, filter=args.filter, seed=args.seed, **options)
    system = env.unwrapped.system
    policy = system.reference_controller()
    if policy is None:
        raise SystemExit(f"{args.system} has no reference controller")
    inside = None
    if args.in_set:
        try:
            inside = type(policy)(system, barrier=env.safety_filter.barrier)
        except TypeError:
            raise SystemExit(f"{args.system}'s reference controller does not plan inside a set") from None
    rows = []
    for ep in range(args.episodes):
        counts, start = episode(env, system, policy, ep)
        row = {"system": args.system, "filter": args.filter, "episode": ep + 1, **counts}
        if inside is not None:
            row["return_in_set"], _ = rollout_return(system, inside, start, row["steps"])
        rows.append(row)
        emit(row)
    filtered = float(np.mean([r["return_filtered"] for r in rows]))
    alone = float(np.mean([r["return_alone"] for r in rows]))
    emit(
        {
            "total": args.system,
            "filter": args.filter,
            "options": args.set,
            "episodes": args.episodes,
            "mean_return_filtered": filtered,
            "mean_return_alone": alone,
            "cost_ratio": filtered / alone if alone < 0 else float("nan"),
            **(
                {}
                if inside is None
                else {"cost_ratio_in_set": float(np.mean([r["return_in_set"] for r in rows])) / alone}
            ),
            **{
                k: int(sum(r[k] for r in rows))
                for k in ("intervened", "changed", "uncertified", "unsafe", "unsafe_alone")
            },
        }
    )


if __name__ == "__main__":
    main()
