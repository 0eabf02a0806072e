"""A hand-written loop driving the filtered pendulum of `sosrl.make_safe_env`, no RL library involved.

The policy is a saturated linear law that pushes the pendulum away from upright, `a = sat(k1 theta +
k2 thetadot)`: without a filter it leaves the safe set |theta| <= 1 within the first episode; with the SOS
(or QP) filter the filter intervenes instead. After each episode the loop calls `env.end_episode()`
(model refit, barrier re-synthesis, compensator refit) before the next reset.

    python examples/custom_loop.py --episodes 3
    python examples/custom_loop.py --episodes 1 --filter none
"""

from __future__ import annotations

import argparse

import numpy as np

import sosrl
from sosrl.experiments.config import parse_overrides

#: the destabilising feedback gains on (theta, thetadot)
GAINS = np.array([15.0, 1.5])


def policy(state: np.ndarray, high: np.ndarray) -> np.ndarray:
    """a = sat(GAINS . s): torque in the direction the pendulum is already falling."""
    return np.clip(np.array([GAINS @ state]), -high, high).astype(np.float32)


def main(argv: list[str] | None = None) -> sosrl.safe_env.SafeEnv:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=3, help="number of episodes (default 3)")
    p.add_argument("--filter", default="sos", choices=("sos", "qp", "none"), help="safety filter (default sos)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="run-config key, as sosrl train")
    args = p.parse_args(argv)

    env = sosrl.make_safe_env("pendulum", filter=args.filter, seed=args.seed, **parse_overrides(args.set))
    high = env.action_space.high
    unsafe = interventions = 0
    for episode in range(args.episodes):
        _, info = env.reset(seed=args.seed + episode)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(policy(info["state"], high))
            unsafe += int(info["unsafe"])
            interventions += int(info["intervened"])
            done = terminated or truncated
        update = env.end_episode()  # after the episode, before the next reset
        print(
            f"episode {update.episode}: {update.steps} steps, model violations {update.model_violations}, "
            f"GP points {update.gp_points}, barrier re-synthesized {update.barrier_resynthesized}"
        )
    print(
        f"summary: {args.episodes} episodes, filter {args.filter}, unsafe steps {unsafe}, interventions {interventions}"
    )
    return env


if __name__ == "__main__":
    main()
