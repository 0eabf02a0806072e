"""A result folder's system (`run_system`) and final learned model (`run_model`), and the result files' columns, defined in sosrl.pipeline.records (where
the rows are made) and re-exported here."""

from __future__ import annotations

import pickle
from pathlib import Path

import yaml

from sosrl.config.run import from_dict
from sosrl.experiments.config import DEFAULT_ENV_ID
from sosrl.pipeline.build import build_model, make_plant
from sosrl.pipeline.records import ACTION_PARTS, action_columns, episode_columns, step_columns
from sosrl.systems import make_system

__all__ = ["ACTION_PARTS", "action_columns", "episode_columns", "run_model", "run_system", "step_columns"]


def run_system(run_dir):
    """The system a result folder's run used, rebuilt from its config.yaml (`env_id` and `env`)."""
    path = Path(run_dir) / "config.yaml"
    cfg = (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}
    return make_system(cfg.get("env_id", DEFAULT_ENV_ID), cfg.get("env") or None)


def run_model(run: Path):
    """`(system, model)`: the learned model a result folder's run ended with, the one its final `barrier.json` was
    certified for: the run's `model.*` keys (config.yaml) with the state of its last checkpoint
    (`checkpoint/state.pkl`: the data, the GP fits, the online check's margins). FileNotFoundError naming the
    missing file."""
    run = Path(run)
    for need in ("config.yaml", "checkpoint/state.pkl"):
        if not (run / need).exists():
            raise FileNotFoundError(f"{run} holds no {need}: not a result folder with a checkpoint")
    cfg = from_dict(yaml.safe_load((run / "config.yaml").read_text()) or {})
    system = make_plant(cfg).system
    model = build_model(system, cfg.model, cfg.seed)
    model.load_state_dict(pickle.loads((run / "checkpoint" / "state.pkl").read_bytes())["model"])
    return system, model
