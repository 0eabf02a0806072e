"""`sosrl train`: one run of one algorithm and seed into a result folder."""

from __future__ import annotations

import argparse

from sosrl.experiments.config import (
    ALGOS,
    DEFAULT_RECIPE,
    RECIPES,
    load_config_file,
    make_config,
    parse_overrides,
    with_system,
)

HELP = "train one algorithm (ddpg, ddpg-qp, ddpg-sosp) for one seed and write its result folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", required=True, choices=ALGOS, help="algorithm")
    p.add_argument(
        "--system",
        default=None,
        help="system: a registered name or Gymnasium id, or MODULE:NAME of a system outside the package (default: pendulum, or the config's env_id)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (also fixes the initial-state sequence)")
    p.add_argument("--episodes", type=int, default=150, help="number of episodes (of env.episode_steps steps each)")
    p.add_argument("--out", required=True, help="result folder (created; refused if it holds another run)")
    p.add_argument(
        "--recipe",
        default=DEFAULT_RECIPE,
        choices=tuple(RECIPES),
        help=f"learning recipe: the agent's settings (default {DEFAULT_RECIPE}; 'paper': the paper's DDPG)",
    )
    p.add_argument("--config", help="YAML file of config keys (see the README for the keys)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key, e.g. --set model.k_delta=2 (repeatable)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--tensorboard",
        metavar="DIR",
        default=None,
        help="log per-episode scalars to TensorBoard event files in DIR "
        "(pip install 'sosrl[tensorboard]'); off by default",
    )


def run(args) -> int:
    base = load_config_file(args.config) if args.config else None
    overrides = with_system(parse_overrides(args.set), args.system)
    cfg = make_config(
        args.algo, seed=args.seed, episodes=args.episodes, overrides=overrides, base=base, recipe=args.recipe
    )
    from sosrl.experiments.runner import run as run_training

    episode_logger = None
    if args.tensorboard:
        from sosrl.experiments.episode_logger import TensorBoardLogger

        episode_logger = TensorBoardLogger(args.tensorboard)
    try:
        res = run_training(
            cfg,
            args.out,
            resume=args.resume,
            progress=False if args.no_progress else None,
            episode_logger=episode_logger,
        )
    finally:
        if episode_logger is not None:
            episode_logger.close()
    rows = res.episodes
    last = rows[-10:]
    unsafe = sum(int(r["unsafe_steps"]) for r in rows)
    mean_last = sum(float(r["return"]) for r in last) / max(len(last), 1)
    print(
        f"{cfg.algo} seed {cfg.seed} (recipe {cfg.recipe}): {len(rows)} episodes, {res.status}, wall {res.wall_time_s:.1f} s, "
        f"unsafe steps {unsafe}, mean return of the last {len(last)} episodes {mean_last:.2f} -> {res.out_dir}"
    )
    return 0 if res.status == "complete" else 1
