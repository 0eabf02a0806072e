"""A stock Stable-Baselines3 TD3 trained on the SOS-filtered pendulum of `sosrl.make_safe_env`.

The model refit and barrier re-synthesis between episodes run from the shipped SB3 callback
(`sosrl.agents.EndEpisodeCallback`): SB3's vectorised env resets inside `step()`, so the callback closes the
finished episode with `env.end_episode()` whenever `dones` is set.

    python examples/sb3_td3.py --episodes 3
    python examples/sb3_td3.py --episodes 2 --filter qp --set env.episode_steps=50
"""

from __future__ import annotations

import argparse

from stable_baselines3 import TD3

import sosrl
from sosrl.agents import EndEpisodeCallback
from sosrl.experiments.config import parse_overrides


def report(_i, update, row) -> None:
    """Print one line per finished episode (the callback's `on_episode`)."""
    print(
        f"episode {update.episode}: return {row['return']:.1f}, unsafe steps {row['unsafe_steps']}, "
        f"interventions {row['intervention_steps']}, GP points {update.gp_points}"
        + (f", certified area {update.certified_area:.3f}" if update.certified_area is not None else "")
    )


def main(argv: list[str] | None = None) -> sosrl.safe_env.SafeEnv:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=3, help="number of episodes (default 3)")
    p.add_argument("--filter", default="sos", choices=("sos", "qp", "none"), help="safety filter (default sos)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="run-config key, as sosrl train")
    args = p.parse_args(argv)

    env = sosrl.make_safe_env("pendulum", filter=args.filter, seed=args.seed, **parse_overrides(args.set))
    steps = env.config.env.episode_steps
    agent = TD3(
        "MlpPolicy",
        env,
        learning_starts=min(100, steps),
        policy_kwargs={"net_arch": [64, 64]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    agent.learn(total_timesteps=args.episodes * steps, callback=EndEpisodeCallback(env, on_episode=report))
    rows = env.episode_rows
    print(
        f"summary: {len(rows)} episodes, filter {args.filter}, "
        f"unsafe steps {sum(r['unsafe_steps'] for r in rows)}, "
        f"interventions {sum(r['intervention_steps'] for r in rows)}"
    )
    return env


if __name__ == "__main__":
    main()
