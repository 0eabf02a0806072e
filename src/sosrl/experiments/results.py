"""A result folder's system (`run_system`), and the result files' columns, defined in sosrl.pipeline.records (where
the rows are made) and re-exported here."""

from __future__ import annotations

from pathlib import Path

import yaml

from sosrl.experiments.config import DEFAULT_ENV_ID
from sosrl.pipeline.records import ACTION_PARTS, action_columns, episode_columns, step_columns
from sosrl.systems import make_system

__all__ = ["ACTION_PARTS", "action_columns", "episode_columns", "run_system", "step_columns"]


def run_system(run_dir):
    """The system a result folder's run used, rebuilt from its config.yaml (`env_id` and `env`)."""
    path = Path(run_dir) / "config.yaml"
    cfg = (yaml.safe_load(path.read_text()) or {}) if path.exists() else {}
    return make_system(cfg.get("env_id", DEFAULT_ENV_ID), cfg.get("env") or None)
