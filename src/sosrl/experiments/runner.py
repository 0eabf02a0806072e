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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sosrl.agents import AGENT_CLASSES, make_agent, set_replay
from sosrl.barriers.presets import resolve_barrier
from sosrl.compensator import Compensator
from sosrl.experiments.config import RunConfig
from sosrl.experiments.results import ACTION_PARTS, action_columns, episode_columns, step_columns
from sosrl.filters import make_filter
from sosrl.io import atomic_write_bytes, atomic_write_text, read_csv, rows_to_csv
from sosrl.layer import ObservationFeatures, SafetyLayer, StepRecord
from sosrl.lock import LOCK_NAME, FolderLock
from sosrl.models.learned import LearnedModel, default_gp, prior_scale

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    out_dir: Path
    status: str
    episodes: list[dict] = field(default_factory=list)
    wall_time_s: float = 0.0


class _Stop(Exception):
    """Raised from a signal handler to end training at a safe point."""


def build_model(system, m, seed: int = 0) -> LearnedModel:
    """The learned model of a run from its `model.*` section `m` (ModelConfig): one GP per uncertainty direction
    (direction j seeded with seed + j, reading its declared inputs), each with its direction's prior scale and
    noise floor (`min_noise_level`, or `min_noise_fraction` of the prior scale where larger)."""
    k = system.uncertainty_dim
    gps = []
    for j in range(k):
        direction = j if k > 1 else None
        ps = m.prior_scale if m.prior_scale is not None else prior_scale(system, m.prior_bound, direction=direction)
        noise = m.min_noise_level
        if m.min_noise_fraction is not None:
            noise = max(noise, (m.min_noise_fraction * ps) ** 2)
        gps.append(
            default_gp(
                system,
                m.prior_bound,
                seed=seed + j,
                mean_degree=m.mean_degree,
                prior_scale_value=ps,
                direction=direction,
                action_mean_degree=m.action_mean_degree,
                max_points=m.max_points,
                optimize_every=m.optimize_every,
                min_signal_std=m.min_signal_fraction * ps,
                min_noise_level=noise,
                noise_level=max(1e-3, noise),
            )
        )
    return LearnedModel(
        system,
        k_delta=m.k_delta,
        prior_bound=m.prior_bound,
        action_grid=m.action_grid,
        min_points=m.min_points,
        min_halfwidth=m.min_halfwidth,
        gps=gps,
        learn=m.learn,
        margin_factor=m.margin_factor,
        forget_on_change=m.forget_on_change,
    )


def build_env(cfg: RunConfig):
    """Construct env, model, filter, compensator, layer and the agent-facing env from a validated config.

    Returns `(env, system, model, filter, compensator, layer, agent_env)`: `env` the unwrapped plant env,
    `layer` the SafetyLayer around it, `agent_env` the layer or its ObservationFeatures (what an agent steps).
    """
    env = gym.make(cfg.env_id, params=cfg.env).unwrapped
    system = env.system
    model = build_model(system, cfg.model, cfg.seed)
    opts = {k: v for k, v in cfg.filter.items() if k != "kind"}
    flt = make_filter(cfg.filter["kind"], system, model, **opts)
    comp = None
    if cfg.compensator.enabled and cfg.filter["kind"] != "none":
        c = cfg.compensator
        comp = Compensator(
            system.state_dim,
            system.action_dim,
            c.hidden_layers,
            c.max_points,
            c.max_iter,
            c.learning_rate_init,
            0.5 * (system.action_high - system.action_low) if c.max_output is None else c.max_output,
            seed=cfg.seed,
            state_scale=system.state_scale,
            target=c.target,
            opposing=c.opposing,
        )
    if not cfg.barrier.get("resynthesize", False):
        check_start_box(system, flt)  # a given barrier must contain the starts (a synthesized one is checked later)
    layer = SafetyLayer(
        env, flt, comp, model_check=cfg.filter["kind"] != "none", intervention_penalty=cfg.agent.intervention_penalty
    )
    agent_env = layer
    if cfg.agent.observation != "env" or cfg.agent.observation_scale:
        agent_env = ObservationFeatures(layer, cfg.agent.observation, cfg.agent.observation_scale)
    return env, system, model, flt, comp, layer, agent_env


def build(cfg: RunConfig):
    """`build_env` plus the agent's one-env DummyVecEnv: `(env, system, model, filter, compensator, layer, vec)`."""
    env, system, model, flt, comp, layer, agent_env = build_env(cfg)
    vec = DummyVecEnv([lambda: agent_env])
    return env, system, model, flt, comp, layer, vec


@dataclass(frozen=True)
class EpisodeUpdate:
    """What the between-episode work did after one episode (`EpisodeUpdater.update`).

    `model_refit`: a fitted GP is in use after the refit (False: the prior interval, or no filter).
    `barrier`: the barrier re-synthesized and set after this episode (None: the previous one stays).
    `barrier_covers_model` and `certified_area` [state units^2]: None without barrier re-synthesis.
    `filter_stats`: the filter's per-episode quantities (`SafetyFilter.episode_stats`).
    """

    episode: int
    steps: int
    model_violations: int
    void_certified_steps: int
    model_refit: bool
    model_margin: float
    gp_points: int
    barrier: object | None
    barrier_covers_model: bool | None
    certified_area: float | None
    compensator_refit: bool
    filter_stats: dict = field(default_factory=dict)

    @property
    def barrier_resynthesized(self) -> bool:
        """Whether a new barrier was certified and set after this episode."""
        return self.barrier is not None


class EpisodeUpdater:
    """The between-episode work of Algorithm 1, the one implementation the runner and any driver call.

    After each episode (`update(records, episode)`), with a filter: the episode's transitions join the
    model's data, the GP is refit (the online check's response rules run in `LearnedModel.refit`), the
    filter takes the new model, and with `barrier.resynthesize` (SOS filter) the barrier is re-synthesized
    on the schedule `barrier.resynthesize_at`, after an episode with a model violation, and whenever the
    model's bound over C outgrew the barrier's certificate; then the compensator is refit on the
    accumulated corrections. Without a filter only the compensator (if any) is refit.

    `barrier_options`: the config's `barrier` section. Building it with re-synthesis synthesizes the
    first barrier for the prior model (needs pydrake; ValueError for a system without a polynomial model).
    The section's schedule keys: resynthesize: re-synthesize the barrier between episodes (SOS filter only).
    resynthesize_at: the episodes after which a re-synthesis is scheduled. warm_start: the barrier preset the
    first re-synthesis after data starts from (None: the system's `warm_start_barrier`). The other keys are
    BarrierManager's.
    """

    def __init__(
        self, system, model: LearnedModel, safety_filter, compensator, barrier_options: Mapping, filtered: bool
    ):
        self.system = system
        self.model = model
        self.filter = safety_filter
        self.compensator = compensator
        self.filtered = bool(filtered)
        self.manager = None
        self.resynthesize_at: set[int] = set()
        self._init_barrier_manager(dict(barrier_options))

    def _init_barrier_manager(self, opts: dict) -> None:
        if not opts.pop("resynthesize", False) or not hasattr(self.filter, "set_barrier"):
            return
        # a system without a polynomial model on a box refuses re-synthesis here, before any work (ValueError)
        self.system.polynomial_nominal()
        from sosrl.barriers.manager import BarrierManager  # needs pydrake

        self.resynthesize_at = set(opts.pop("resynthesize_at", []))
        warm = opts.pop("warm_start", None) or self.system.warm_start_barrier
        for k in ("box_lo", "box_hi", "bound_grid"):
            if k in opts:
                opts[k] = tuple(opts[k])
        self.manager = BarrierManager(**opts)
        b = self.manager.initial(self.model)  # for the prior model: often nothing can be certified
        if b is not None:
            self.filter.set_barrier(b)
        else:
            log.warning(
                "no barrier can be certified for the prior model (%s): episode 1 uses the configured "
                "barrier %r, and its steps are certified only where the filter proves them",
                self.model.source,
                self.filter.barrier.name,
            )
            if warm:
                # the first re-synthesis after data starts from this barrier (fast warm start, not a certificate)
                self.manager.barrier = resolve_barrier(warm, self.system)

    def _maybe_resynthesize(self, ep: int, force: bool = False):
        """Re-synthesize on the schedule, after a model violation (`force`), and whenever the model's bound
        over C outgrew the barrier's certificate. Returns (the new barrier or None, whether the barrier in use
        is certified for the refitted model: its certificate covers the model's bound over C)."""
        covers = self.manager.has_certified and self.manager.still_certified(self.model)
        grown = self.manager.has_certified and not covers
        scheduled = ep in self.resynthesize_at
        if not scheduled and not grown and not force:
            return None, covers
        # only the bound moved: the current barrier's own certificate is tried first (BarrierManager docstring)
        b = self.manager.update(self.model, recertify=grown and not scheduled and not force)
        if b is not None:
            self.filter.set_barrier(b)
            return b, True
        if grown:
            log.warning(
                "episode %d: the model's bound outgrew the barrier's certificate and re-synthesis failed "
                "(%s); steps the filter cannot certify are counted",
                ep,
                self.manager.last_reason,
            )
        return None, covers

    def update(self, records: list[StepRecord], episode: int) -> EpisodeUpdate:
        """Run the between-episode work for one finished episode (1-based `episode`, which the re-synthesis
        schedule reads) from its step records; returns what was done."""
        if not records:
            raise ValueError("the between-episode update needs the records of a finished episode, got none")
        violations = int(sum(r.model_violation for r in records))
        void = int(sum(r.certificate_violation for r in records))
        refit, barrier, covers = False, None, None
        if self.filtered:
            if violations:
                log.warning(
                    "episode %d: %d model violations (%d of them on certified steps, whose guarantee is "
                    "void); response: W widened at once (margin %.4g), GP refit now%s",
                    episode,
                    violations,
                    void,
                    self.model.margin,
                    ", barrier re-synthesis forced" if self.manager is not None else "",
                )
            self.model.add_episode(
                [r.state for r in records], [r.action for r in records], [r.next_state for r in records]
            )
            refit = bool(self.model.refit())
            self.filter.on_model_update()
            if self.manager is not None:
                barrier, covers = self._maybe_resynthesize(episode, force=violations > 0)
                covers = bool(covers)
        if self.compensator is not None:
            self.compensator.add_episode(
                [r.state for r in records], [r.a_bar for r in records], [r.a_cbf for r in records]
            )
            self.compensator.fit()
        stats = self.filter.episode_stats()
        return EpisodeUpdate(
            episode=episode,
            steps=len(records),
            model_violations=violations if self.filtered else 0,
            void_certified_steps=void if self.filtered else 0,
            model_refit=refit,
            model_margin=self.model.margin,
            gp_points=len(self.model.data),
            barrier=barrier,
            barrier_covers_model=covers,
            certified_area=self.manager.certified_area if self.manager is not None else None,
            compensator_refit=self.compensator is not None,
            filter_stats=stats,
        )


#: most start-box points the start check evaluates (beyond: the box's corners and a seeded sample)
START_CHECK_POINTS = 4096


def check_start_box(system, flt, n: int = 11) -> None:
    """Refuse a filter whose safe set does not contain the whole start box (grid incl. the corners).

    Axes of zero width count once; when the grid would exceed START_CHECK_POINTS points, the box's corners
    (up to half of them) and a seeded uniform sample are checked instead.
    """
    lo, hi = system.start_box
    axes = [np.unique(np.linspace(a, b, n)) for a, b in zip(lo, hi)]
    if np.prod([len(a) for a in axes], dtype=float) <= START_CHECK_POINTS:
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
    else:
        rng = np.random.default_rng(0)
        wide = [i for i, a in enumerate(axes) if len(a) > 1]
        corners = np.tile(np.asarray(lo, float), (min(2 ** len(wide), START_CHECK_POINTS // 2), 1))
        bits = rng.integers(0, 2, size=(len(corners), len(wide)))
        corners[:, wide] = np.where(bits == 1, np.asarray(hi, float)[wide], np.asarray(lo, float)[wide])
        grid = np.vstack([corners, rng.uniform(lo, hi, size=(START_CHECK_POINTS - len(corners), len(lo)))])
    for s in grid:
        v = flt.barrier_value(s)
        if not v >= 0:
            raise ValueError(
                f"the {flt.name!r} filter's safe set does not contain the start box {lo.tolist()}..{hi.tolist()}: "
                f"barrier value {v:.4g} < 0 at state {np.round(s, 4).tolist()}; choose another barrier or a "
                f"smaller start box (the system's env.* start parameters)"
            )


def episode_row(episode: int, recs: list[StepRecord], system, filtered: bool = True) -> dict:
    """The per-episode metrics (`episode_columns(system)`) from one episode's step records.

    `filtered`: the run has a safety filter (the model-check columns, `start_outside_certified` and
    `recovering_steps` are left empty without one: nothing is certified). `uncertified_steps` counts every
    step that is not certified, recovering steps (those that started outside the certified set) included.
    """
    ft = np.array([1e3 * r.filter_time_s for r in recs])
    row = {"episode": episode, "return": float(sum(r.reward for r in recs))}
    row.update(system.episode_metric_values(np.array([r.next_state for r in recs])))
    row.update(
        {
            "unsafe_steps": int(sum(r.unsafe for r in recs)),
            "intervention_steps": int(sum(r.intervened for r in recs)),
            "uncertified_steps": int(sum(not r.certified for r in recs)),
            "filter_time_ms_mean": float(ft.mean()),
            "filter_time_ms_p99": float(np.percentile(ft, 99)),
            "fallback_steps": int(sum(r.fallback for r in recs)),
            "solver_failures": int(sum(r.solver_failure for r in recs)),
            "slack_steps": int(sum(r.slack > 0 for r in recs)),
        }
    )
    if filtered:
        row.update(
            {
                "model_violations": int(sum(r.model_violation for r in recs)),
                "void_certified_steps": int(sum(r.certificate_violation for r in recs)),
                "start_outside_certified": int(not recs[0].barrier >= 0),
                "recovering_steps": int(sum(r.recovering for r in recs)),
            }
        )
    row.update({f"start_{name}": float(recs[0].state[i]) for i, name in enumerate(system.state_names)})
    return row


def update_columns(update: EpisodeUpdate, filtered: bool = True) -> dict:
    """The episode row's columns (`episode_columns`) that the between-episode update determines."""
    row = {}
    if filtered:
        if update.barrier_covers_model is not None:
            row["barrier_covers_model"] = int(update.barrier_covers_model)
        row["model_margin"] = update.model_margin
    row.update(update.filter_stats)
    if update.certified_area is not None:
        row["certified_area"] = update.certified_area
    row["gp_points"] = update.gp_points
    return row


def step_rows(episode: int, recs: list[StepRecord], system) -> list[dict]:
    """One steps.csv row per step record (`step_columns(system)`)."""
    names = system.state_names
    cols = {part: action_columns(system, part) for part in ACTION_PARTS}
    rows = []
    for k, r in enumerate(recs):
        row = {"episode": episode, "step": k}
        row.update({name: float(r.state[i]) for i, name in enumerate(names)})
        for part, value in (
            ("a_rl", r.a_rl),
            ("a_bar", r.a_bar),
            ("a_nom", r.a_nom),
            ("a_cbf", r.a_cbf),
            ("action", r.action),
        ):
            row.update({c: float(v) for c, v in zip(cols[part], value)})
        row.update(
            {
                "barrier": r.barrier,
                "margin": r.margin,
                "intervened": int(r.intervened),
                "certified": int(r.certified),
                "fallback": int(r.fallback),
                "unsafe": int(r.unsafe),
                "filter_time_ms": 1e3 * r.filter_time_s,
                "status": r.status,
                "model_residual": r.model_residual,
                "model_halfwidth": r.model_halfwidth,
                "model_violation": int(r.model_violation),
                "recovering": int(r.recovering),
            }
        )
        rows.append(row)
    return rows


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
