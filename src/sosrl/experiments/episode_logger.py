"""Per-episode metric logging beside the result files: the `EpisodeLogger` hook and its TensorBoard writer.

The runner calls an episode logger once per finished episode, after the episode's row is on disk
(so a logged episode is never one that an interrupted run loses). `TensorBoardLogger` writes through
Stable-Baselines3's logger with the tensorboard output format and is also set as the agent's logger,
so SB3's own scalars (`train/actor_loss`, `train/critic_loss`, `time/fps`, ...) land in the same event
files on the same x-axis: the number of environment steps so far.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

from sosrl.extras import require

#: the per-episode scalars: metric name -> the episodes.csv column it reports (each defined once, there).
#: `filter/solve_time_ms` is the episode's mean filter time per step; `barrier/certified_area` exists
#: only for runs that re-synthesize their barrier.
EPISODE_SCALARS = {
    "episode/return": "return",
    "safety/unsafe_steps": "unsafe_steps",
    "safety/intervention_steps": "intervention_steps",
    "safety/uncertified_steps": "uncertified_steps",
    "filter/solve_time_ms": "filter_time_ms_mean",
    "barrier/certified_area": "certified_area",
}


class EpisodeLogger(Protocol):
    """What the runner calls: `attach(agent)` before training, `log_episode(row, step)` per episode."""

    def attach(self, agent) -> None: ...

    def log_episode(self, row: dict, step: int) -> None: ...

    def close(self) -> None: ...


def require_tensorboard() -> None:
    """Raise MissingExtraError (with the pip command) when tensorboard is not installed."""
    require("tensorboard", "tensorboard", "--tensorboard")


class TensorBoardLogger:
    """Writes EPISODE_SCALARS of every episode row to TensorBoard event files in `log_dir`.

    `step` is the number of environment steps at the end of the episode (SB3's `num_timesteps`). The
    folder and its event file are created when training starts (`attach`), so a run refused before
    that writes nothing. A resumed run appends a new event file to the same folder; TensorBoard reads
    them as one run. Values that are missing or NaN in a row are skipped.
    """

    def __init__(self, log_dir: str | Path):
        require_tensorboard()  # fail before any work when tensorboard is missing
        self.log_dir = Path(log_dir)
        self.logger = None

    def attach(self, agent) -> None:
        """Open the event file and make it the agent's SB3 logger (its train/ and time/ scalars go there too)."""
        if self.logger is None:
            from stable_baselines3.common.logger import configure

            self.logger = configure(str(self.log_dir), ["tensorboard"])
        agent.set_logger(self.logger)

    def log_episode(self, row: dict, step: int) -> None:
        if self.logger is None:
            raise RuntimeError("TensorBoardLogger.log_episode before attach(agent)")
        for name, column in EPISODE_SCALARS.items():
            value = row.get(column)
            if value is None or value == "":
                continue
            value = float(value)
            if not math.isnan(value):
                self.logger.record(name, value)
        self.logger.dump(step=int(step))  # flushes: the curves are live in TensorBoard

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None
