"""From a run configuration to a filtered environment and its between-episode work (docs/architecture.md,
'Pipeline'): `build_env` (plant, model, filter, compensator, safety layer), `EpisodeUpdater` (model refit, filter
and barrier update, compensator refit after each episode) and the result rows of an episode (`episode_row`,
`update_columns`, `step_rows`). The training loop, its files and signals live in `sosrl.experiments.runner`;
`sosrl.make_safe_env` is this pipeline for any other driver.
"""

from sosrl.pipeline.build import START_CHECK_POINTS, build_env, build_model, check_start_box
from sosrl.pipeline.records import (
    ACTION_PARTS,
    action_columns,
    episode_columns,
    episode_row,
    step_columns,
    step_rows,
    update_columns,
)
from sosrl.pipeline.update import EpisodeUpdate, EpisodeUpdater

__all__ = [
    "ACTION_PARTS",
    "START_CHECK_POINTS",
    "EpisodeUpdate",
    "EpisodeUpdater",
    "action_columns",
    "build_env",
    "build_model",
    "check_start_box",
    "episode_columns",
    "episode_row",
    "step_columns",
    "step_rows",
    "update_columns",
]
