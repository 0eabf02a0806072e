"""Algorithm 1 as a library function: `run(config, out_dir) -> RunResult`.

One run = one agent, one filter, one seed. Per step the safety layer filters the agent's action and,
with a filter, checks the model online (a residual outside W(s_t) is a model violation: the model widens
W at once); between episodes: GP refit on all transitions so far -> filter update (SOS: barrier
re-synthesis, forced after an episode with a model violation) -> compensator refit on the accumulated
corrections -> result files and a checkpoint, so that an interrupted run loses at most the episode in
progress and `resume=True` continues from there. The between-episode work is `EpisodeUpdater.update`, the
same code path `sosrl.make_safe_env(...).end_episode()` runs for any other driver. A checkpoint keeps the
replay buffer's filled part only (`replay_contents`), restored exactly into a fresh buffer on resume.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import random
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sosrl.agents import AGENT_CLASSES, make_agent, set_replay
from sosrl.excitation import ExcitationSchedule, excite
from sosrl.experiments.config import RunConfig
from sosrl.io import atomic_write_bytes, atomic_write_text, read_csv, rows_to_csv
from sosrl.layer import StepRecord
from sosrl.lock import LOCK_NAME, FolderLock
from sosrl.pipeline import (  # the construction and the between-episode work (re-exported: sosrl.pipeline)
    START_CHECK_POINTS,  # noqa: F401
    EpisodeUpdate,  # noqa: F401
    EpisodeUpdater,
    build_env,
    build_model,  # noqa: F401
    check_start_box,  # noqa: F401
    episode_columns,
    episode_row,
    step_columns,
    step_rows,
    update_columns,
)

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    out_dir: Path
    status: str
    episodes: list[dict] = field(default_factory=list)
    wall_time_s: float = 0.0


class _Stop(Exception):
    """Raised from a signal handler to end training at a safe point."""


def build(cfg: RunConfig):
    """`build_env` plus the agent's one-env DummyVecEnv: `(env, system, model, filter, compensator, layer, vec)`."""
    env, system, model, flt, comp, layer, agent_env = build_env(cfg)
    vec = DummyVecEnv([lambda: agent_env])
    return env, system, model, flt, comp, layer, vec


#: the per-transition arrays of an SB3 ReplayBuffer (`next_observations` is None with optimize_memory_usage)
REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def replay_contents(buffer) -> dict:
    """The filled part of an SB3 ReplayBuffer (what a checkpoint needs, not its unused capacity)."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {}
    for name in REPLAY_ARRAYS:
        value = getattr(buffer, name, None)
        if value is not None:
            # without next_observations the next observation of the last transition sits one row further
            rows = n + 1 if name == "observations" and buffer.next_observations is None else n
            arrays[name] = np.array(value[: min(rows, buffer.buffer_size)])
    return {"buffer_size": buffer.buffer_size, "pos": buffer.pos, "full": buffer.full, "arrays": arrays}


def restore_replay(buffer, contents: dict) -> None:
    """Fill a freshly allocated SB3 ReplayBuffer with `replay_contents` output (exact: the rest stays zero)."""
    if contents["buffer_size"] != buffer.buffer_size:
        raise ValueError(
            f"checkpoint's replay buffer holds {contents['buffer_size']} transitions, the agent's "
            f"agent.buffer_size is {buffer.buffer_size}"
        )
    for name, value in contents["arrays"].items():
        target = getattr(buffer, name)
        if target is None or target.shape[1:] != value.shape[1:]:
            raise ValueError(f"checkpoint's replay array {name!r} does not fit the agent's buffer")
        target[: len(value)] = value
    buffer.pos, buffer.full = contents["pos"], contents["full"]


class Trainer:
    """Holds one run's components and writes its result folder."""

    def __init__(self, cfg: RunConfig, out_dir: Path, progress: bool | None = None, episode_logger=None):
        self.cfg = cfg
        self.episode_logger = episode_logger  # an EpisodeLogger (sosrl.experiments.episode_logger) or None
        self.out = Path(out_dir)
        self.env, self.system, self.model, self.filter, self.comp, self.layer, self.vec = build(cfg)
        self.agent = make_agent(cfg.agent, self.vec, cfg.seed)
        self.rows: list[dict] = []
        self.elapsed_before = 0.0  # wall time of earlier sessions of a resumed run
        self.t_start = time.perf_counter()
        self.t_episode = self.t_start
        self.stop_requested = False
        if progress is None:
            progress = sys.stderr.isatty() and not os.environ.get("CI")
        self.progress = progress
        self._bar = None
        self.updater = EpisodeUpdater(
            self.system, self.model, self.filter, self.comp, cfg.barrier, filtered=cfg.filter["kind"] != "none"
        )
        self.excitation = ExcitationSchedule.from_options(
            cfg.barrier, cfg.episodes, filtered=cfg.filter["kind"] != "none"
        )

    @property
    def manager(self):
        """The barrier manager of SOS re-synthesis (None without it)."""
        return self.updater.manager

    @manager.setter
    def manager(self, value) -> None:
        self.updater.manager = value

    @property
    def comp(self):
        """The compensator (None without it), shared by the layer and the between-episode update."""
        return self._comp

    @comp.setter
    def comp(self, value) -> None:
        self._comp = value
        if getattr(self, "updater", None) is not None:
            self.updater.compensator = value
        if getattr(self, "layer", None) is not None:
            self.layer.compensator = value

    # -- between episodes ----------------------------------------------------------------------------
    def end_episode(self, recs: list[StepRecord]) -> None:
        """Close one episode: the between-episode update (EpisodeUpdater), its row, result files, checkpoint."""
        ep = len(self.rows) + 1
        filtered = self.cfg.filter["kind"] != "none"
        row = episode_row(ep, recs, self.system, filtered)
        upd = self.updater.update(recs, ep)
        if upd.barrier is not None:
            upd.barrier.save(self.out / "barriers" / f"episode_{ep:04d}.json")
            upd.barrier.save(self.out / "barrier.json")
        row.update(update_columns(upd, filtered))
        now = time.perf_counter()
        row["episode_time_s"] = now - self.t_episode
        row["wall_time_s"] = self.elapsed_before + now - self.t_start
        self.t_episode = now
        self.rows.append(row)
        self._write(ep, recs)
        self._excite(ep + 1)
        if ep % self.cfg.checkpoint_every == 0 or ep == self.cfg.episodes:
            self.save_checkpoint()
        if self.episode_logger is not None:  # after the row is on disk
            self.episode_logger.log_episode(row, step=self.agent.num_timesteps)
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix(
                ret=f"{row['return']:.1f}", unsafe=row["unsafe_steps"], interv=row["intervention_steps"]
            )
        log.debug("episode %d: %s", ep, row)

    def _excite(self, episode: int) -> None:
        """Set the layer's excitation policy for episode `episode` (sosrl.excitation)."""
        excite(self.layer, self.filter, self.excitation, episode)

    def _write(self, ep: int, recs: list[StepRecord]) -> None:
        atomic_write_text(self.out / "episodes.csv", rows_to_csv(self.rows, episode_columns(self.system)))
        if self.cfg.save_steps:
            path = self.out / "steps.csv"
            new = not path.exists()
            text = rows_to_csv(step_rows(ep, recs, self.system), step_columns(self.system))
            with open(path, "a") as f:
                f.write(text if new else text.split("\n", 1)[1])
                f.flush()
                os.fsync(f.fileno())
        self._write_meta("running" if ep < self.cfg.episodes else "complete")

    def _write_meta(self, status: str) -> None:
        meta = {
            "status": status,
            "algo": self.cfg.algo,
            "recipe": self.cfg.recipe,
            "seed": self.cfg.seed,
            "episodes": self.cfg.episodes,
            "episodes_done": len(self.rows),
            "wall_time_s": self.rows[-1]["wall_time_s"] if self.rows else 0.0,
            "config_hash": self.cfg.config_hash,
            "filter": self.cfg.filter["kind"],
            "k_delta": self.model.k_delta,
            "k_delta_confidence": self.model.confidence,
            "torch_threads": torch.get_num_threads(),
        }
        atomic_write_text(self.out / "run.json", json.dumps(meta, indent=2))

    # -- checkpoints ----------------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        ck = self.out / "checkpoint"
        tmp = self.out / ".checkpoint.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        self.agent.save(tmp / "agent.zip")
        atomic_write_bytes(tmp / "replay.pkl", pickle.dumps(replay_contents(self.agent.replay_buffer)))
        state = {
            "rows": self.rows,
            "model": self.model.state_dict(),
            "compensator": self.comp,
            "filter": self.filter.state_dict(),
            "barrier_manager": self.manager,
            "env_state": self.env.state.copy(),
            "env_steps": self.env._steps,
            "env_needs_reset": self.env._needs_reset,
            "env_episode": self.env.episode,
            "env_rng": self.env.np_random.bit_generator.state,
            "np_rng": np.random.get_state(),
            "py_rng": random.getstate(),
            "torch_rng": torch.get_rng_state(),
            "layer_records": self.layer.records,
        }
        atomic_write_bytes(tmp / "state.pkl", pickle.dumps(state))
        old = self.out / ".checkpoint.old"
        if old.exists() and ck.exists():
            shutil.rmtree(old)  # left by a save interrupted after its second rename: `checkpoint` is the newer
        if ck.exists():
            ck.rename(old)
        tmp.rename(ck)
        if old.exists():
            shutil.rmtree(old)

    def load_checkpoint(self) -> None:
        ck = self.out / "checkpoint"
        if not ck.exists() and (self.out / ".checkpoint.old").exists():
            (self.out / ".checkpoint.old").rename(ck)  # interrupted between the two renames
        state = pickle.loads((ck / "state.pkl").read_bytes())
        cls = AGENT_CLASSES[self.cfg.agent.kind]
        agent = cls.load(ck / "agent.zip", env=self.vec, device="cpu", force_reset=False)
        contents = pickle.loads((ck / "replay.pkl").read_bytes())
        if isinstance(contents, dict):
            restore_replay(agent.replay_buffer, contents)
        else:  # a checkpoint of an earlier version: SB3's pickled buffer, whole capacity included
            agent.replay_buffer = contents
            agent.replay_buffer.device = agent.device
        set_replay(agent, self.cfg.agent)
        agent.step_hook = None
        self.agent = agent
        self.rows = state["rows"]
        self.model.load_state_dict(state["model"])
        self.comp = state["compensator"]  # also the layer's and the between-episode update's
        self.filter.load_state_dict(state["filter"])
        self.filter.on_model_update()
        self.manager = state["barrier_manager"]
        if self.manager is not None and self.manager.barrier is not None and self.manager.history:
            self.filter.set_barrier(self.manager.barrier)
        self.env.state = state["env_state"]
        self.env._steps = state["env_steps"]
        self.env._needs_reset = state.get("env_needs_reset", False)  # saved after SB3's own reset of the episode
        self.env.episode = state.get("env_episode", len(self.rows) + 1)
        self.env.np_random.bit_generator.state = state["env_rng"]
        self.layer.records = state["layer_records"]
        np.random.set_state(state["np_rng"])
        random.setstate(state["py_rng"])
        torch.set_rng_state(state["torch_rng"])
        self.elapsed_before = self.rows[-1]["wall_time_s"] if self.rows else 0.0
        self._truncate_steps(len(self.rows))

    def _truncate_steps(self, n_done: int) -> None:
        path = self.out / "steps.csv"
        if not path.exists():
            return
        rows = [r for r in read_csv(path) if r.get("episode", "").isdigit() and int(r["episode"]) <= n_done]
        atomic_write_text(path, rows_to_csv(rows, step_columns(self.system)))

    # -- training -------------------------------------------------------------------------------------
    def train(self) -> str:
        steps_per_ep = self.cfg.env.episode_steps
        remaining = (self.cfg.episodes - len(self.rows)) * steps_per_ep
        if remaining <= 0:
            return "complete"
        if self.episode_logger is not None:
            self.episode_logger.attach(self.agent)
        self._excite(len(self.rows) + 1)
        trainer = self

        class _Cb(BaseCallback):
            def _on_step(self) -> bool:
                return not trainer.stop_requested

        def hook() -> None:
            for recs in trainer.layer.pop_finished():
                trainer.end_episode(recs)

        self.agent.step_hook = hook

        if self.progress:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.cfg.episodes,
                initial=len(self.rows),
                unit="ep",
                desc=f"{self.cfg.algo} seed {self.cfg.seed}",
                leave=True,
            )
        self.t_start = self.t_episode = time.perf_counter()
        try:
            self.agent.learn(
                total_timesteps=remaining, callback=_Cb(), reset_num_timesteps=not self.rows, progress_bar=False
            )
        finally:
            if self._bar is not None:
                self._bar.close()
        self.agent.step_hook = None
        # the last episode ends with the final step: the vectorised env has reset and handed it over
        for recs in self.layer.pop_finished():
            if len(self.rows) < self.cfg.episodes:
                self.end_episode(recs)
        return "complete" if len(self.rows) >= self.cfg.episodes else "interrupted"


def _check_out_dir(cfg: RunConfig, out: Path, resume: bool) -> str:
    """'new', 'resume' or 'complete'; raises when the folder holds a different run."""
    meta_path = out / "run.json"
    if not meta_path.exists():
        if out.exists() and any(p.name != LOCK_NAME for p in out.iterdir()):
            raise FileExistsError(f"result folder {out} is not empty and holds no run; choose another --out")
        return "new"
    meta = json.loads(meta_path.read_text())
    if meta.get("config_hash") != cfg.config_hash:
        raise FileExistsError(
            f"result folder {out} holds a different run (algo {meta.get('algo')}, seed {meta.get('seed')}, "
            f"config {meta.get('config_hash')} vs {cfg.config_hash}); it is left untouched: choose another --out"
        )
    if meta.get("status") == "complete":
        return "complete"
    if not resume:
        raise FileExistsError(
            f"result folder {out} holds an unfinished run of this config "
            f"({meta.get('episodes_done')} episodes done): pass --resume to continue it"
        )
    return "resume" if (out / "checkpoint").exists() or (out / ".checkpoint.old").exists() else "new"


def run(
    cfg: RunConfig, out_dir: str | Path, resume: bool = False, progress: bool | None = None, episode_logger=None
) -> RunResult:
    """Train one run of `cfg` into `out_dir` (see the module docstring); returns its result.

    `episode_logger` (an EpisodeLogger, e.g. TensorBoardLogger) receives every finished episode's row;
    the caller closes it. The folder's lock (`sosrl.lock.FolderLock`) is held from before the folder is read
    until the run ends on any path; a folder held by another process raises FolderInUseError (a
    FileExistsError naming the folder and its holder) before anything is written.
    """
    cfg.validate()
    out = Path(out_dir)
    with FolderLock(out):
        return _run_locked(cfg, out, resume, progress, episode_logger)


def _run_locked(cfg: RunConfig, out: Path, resume: bool, progress: bool | None, episode_logger) -> RunResult:
    mode = _check_out_dir(cfg, out, resume)
    if mode == "complete":
        rows = read_csv(out / "episodes.csv")
        meta = json.loads((out / "run.json").read_text())
        return RunResult(out, "complete", rows, float(meta.get("wall_time_s", 0.0)))
    trainer = Trainer(cfg, out, progress, episode_logger)  # builds and checks everything before a file is written
    out.mkdir(parents=True, exist_ok=True)
    if mode == "new":
        for stale in ("episodes.csv", "steps.csv"):
            if (out / stale).exists():
                (out / stale).unlink()
    atomic_write_text(out / "config.yaml", cfg.to_yaml())
    if mode == "resume":
        trainer.load_checkpoint()
        log.info("resuming %s seed %d at episode %d", cfg.algo, cfg.seed, len(trainer.rows) + 1)
    else:
        trainer._write_meta("running")

    def _handler(signum, frame):
        trainer.stop_requested = True
        raise KeyboardInterrupt

    old = {}
    try:
        for sig in (signal.SIGTERM,):
            old[sig] = signal.signal(sig, _handler)
    except ValueError:  # not in the main thread
        old = {}
    try:
        status = trainer.train()
    except KeyboardInterrupt:
        status = "interrupted"
        trainer._write_meta("running")
        raise
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    if status == "complete":
        trainer._write_meta("complete")
    wall = trainer.rows[-1]["wall_time_s"] if trainer.rows else 0.0
    return RunResult(out, status, trainer.rows, wall)
