"""A stock Stable-Baselines3 TD3 trained on the SOS-filtered pendulum of `sosrl.make_safe_env`.

The model refit and barrier re-synthesis between episodes run from an SB3 callback: SB3's vectorised env
resets inside `step()`, so the callback closes the finished episode with `env.end_episode()` whenever
`dones` is set.

    python examples/sb3_td3.py --episodes 3
    python examples/sb3_td3.py --episodes 2 --filter qp --set env.episode_steps=50
"""

from __future__ import annotations

import argparse

from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback

import sosrl
from sosrl.experiments.config import parse_overrides


class EndEpisodeCallback(BaseCallback):
    """Runs the safe env's between-episode work after each finished episode."""

    def __init__(self, safe_env: sosrl.safe_env.SafeEnv):
        super().__init__()
        self.safe_env = safe_env

    def _on_step(self) -> bool:
        if self.locals["dones"][0]:  # the episode ended and the vectorised env has already reset
            update = self.safe_env.end_episode()
            row = self.safe_env.episode_rows[-1]
            print(
                f"episode {update.episode}: return {row['return']:.1f}, unsafe steps {row['unsafe_steps']}, "
                f"interventions {row['intervention_steps']}, GP points {update.gp_points}"
                + (f", certified area {update.certified_area:.3f}" if update.certified_area is not None else "")
            )
        return True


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
    agent.learn(total_timesteps=args.episodes * steps, callback=EndEpisodeCallback(env))
    rows = env.episode_rows
    print(
        f"summary: {len(rows)} episodes, filter {args.filter}, "
        f"unsafe steps {sum(r['unsafe_steps'] for r in rows)}, "
        f"interventions {sum(r['intervention_steps'] for r in rows)}"
    )
    return env


if __name__ == "__main__":
    main()
