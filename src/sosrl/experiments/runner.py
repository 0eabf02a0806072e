"""Algorithm 1 as a library function: `run(config, out_dir) -> RunResult`.

One run = one agent, one filter, one seed. Per step the safety layer filters the agent's action;
between episodes: GP refit on all transitions so far -> filter update (SOS: barrier re-synthesis)
-> compensator refit on the accumulated corrections -> result files and a checkpoint, so that an
interrupted run loses at most the episode in progress and `resume=True` continues from there.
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

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from sosrl.agents import AGENT_CLASSES, make_agent
from sosrl.barriers.presets import resolve_barrier
from sosrl.compensator import Compensator
from sosrl.experiments.config import RunConfig
from sosrl.experiments.results import ACTION_PARTS, action_columns, episode_columns, step_columns
from sosrl.filters import make_filter
from sosrl.io import atomic_write_bytes, atomic_write_text, read_csv, rows_to_csv
from sosrl.layer import SafetyLayer, StepRecord
from sosrl.models.gp import GpResidualModel
from sosrl.models.learned import LearnedModel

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
    """Construct env, model, filter, compensator, layer and agent from a validated config."""
    env = gym.make(cfg.env_id, params=cfg.env).unwrapped
    system = env.system
    m = cfg.model
    scale = np.concatenate([np.asarray(system.state_scale, float), np.asarray(system.action_high, float)])
    gp = GpResidualModel(system.state_dim, system.action_dim, mean_degree=m.mean_degree,
                         action_mean_degree=m.action_mean_degree, max_points=m.max_points, input_scale=scale,
                         seed=cfg.seed, optimize_every=m.optimize_every)
    model = LearnedModel(system, k_delta=m.k_delta, prior_bound=m.prior_bound, action_grid=m.action_grid,
                         min_points=m.min_points, min_halfwidth=m.min_halfwidth, gp=gp, learn=m.learn)
    opts = {k: v for k, v in cfg.filter.items() if k != "kind"}
    flt = make_filter(cfg.filter["kind"], system, model, **opts)
    comp = None
    if cfg.compensator.enabled and cfg.filter["kind"] != "none":
        c = cfg.compensator
        comp = Compensator(system.state_dim, system.action_dim, c.hidden_layers, c.max_points, c.max_iter,
                           c.learning_rate_init, c.max_output, seed=cfg.seed, state_scale=system.state_scale)
    if not cfg.barrier.get("resynthesize", False):
        check_start_box(system, flt)  # a given barrier must contain the starts (a synthesized one is checked later)
    layer = SafetyLayer(env, flt, comp)
    vec = DummyVecEnv([lambda: layer])
    return env, system, model, flt, comp, layer, vec


def check_start_box(system, flt, n: int = 11) -> None:
    """Refuse a filter whose safe set does not contain the whole start box (grid incl. the corners)."""
    lo, hi = system.start_box
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
    for s in grid:
        v = flt.barrier_value(s)
        if not v >= 0:
            raise ValueError(
                f"the {flt.name!r} filter's safe set does not contain the start box {lo.tolist()}..{hi.tolist()}: "
                f"barrier value {v:.4g} < 0 at state {np.round(s, 4).tolist()}; choose another barrier or a "
                f"smaller start box (the system's env.* start parameters)")


def episode_row(episode: int, recs: list[StepRecord], system) -> dict:
    """The per-episode metrics (`episode_columns(system)`) from one episode's step records."""
    ft = np.array([1e3 * r.filter_time_s for r in recs])
    row = {"episode": episode, "return": float(sum(r.reward for r in recs))}
    row.update(system.episode_metric_values(np.array([r.next_state for r in recs])))
    row.update({
        "unsafe_steps": int(sum(r.unsafe for r in recs)),
        "intervention_steps": int(sum(r.intervened for r in recs)),
        "uncertified_steps": int(sum(not r.certified for r in recs)),
        "filter_time_ms_mean": float(ft.mean()),
        "filter_time_ms_p99": float(np.percentile(ft, 99)),
        "fallback_steps": int(sum(r.fallback for r in recs)),
        "solver_failures": int(sum(r.solver_failure for r in recs)),
        "slack_steps": int(sum(r.slack > 0 for r in recs)),
    })
    row.update({f"start_{name}": float(recs[0].state[i]) for i, name in enumerate(system.state_names)})
    return row


def step_rows(episode: int, recs: list[StepRecord], system) -> list[dict]:
    """One steps.csv row per step record (`step_columns(system)`)."""
    names = system.state_names
    cols = {part: action_columns(system, part) for part in ACTION_PARTS}
    rows = []
    for k, r in enumerate(recs):
        row = {"episode": episode, "step": k}
        row.update({name: float(r.state[i]) for i, name in enumerate(names)})
        for part, value in (("a_rl", r.a_rl), ("a_bar", r.a_bar), ("a_nom", r.a_nom), ("a_cbf", r.a_cbf),
                            ("action", r.action)):
            row.update({c: float(v) for c, v in zip(cols[part], value)})
        row.update({"barrier": r.barrier, "margin": r.margin, "intervened": int(r.intervened),
                    "certified": int(r.certified), "fallback": int(r.fallback), "unsafe": int(r.unsafe),
                    "filter_time_ms": 1e3 * r.filter_time_s, "status": r.status})
        rows.append(row)
    return rows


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
        self.manager = None
        self.resynthesize_at: set[int] = set()
        self._init_barrier_manager()

    # -- barrier re-synthesis (SOS filter) -----------------------------------------------------------
    def _init_barrier_manager(self) -> None:
        opts = dict(self.cfg.barrier)
        if not opts.pop("resynthesize", False) or not hasattr(self.filter, "set_barrier"):
            return
        from sosrl.barriers.manager import BarrierManager  # needs pydrake
        self.resynthesize_at = set(opts.pop("resynthesize_at", []))
        warm = opts.pop("warm_start", None) or self.system.warm_start_barrier
        for k in ("box_lo", "box_hi"):
            if k in opts:
                opts[k] = tuple(opts[k])
        self.manager = BarrierManager(**opts)
        b = self.manager.initial(self.model)  # for the prior model: often nothing can be certified
        if b is not None:
            self.filter.set_barrier(b)
        else:
            log.warning("no barrier can be certified for the prior model (model.prior_bound=%g): episode 1 uses "
                        "the configured barrier %r, and its steps are certified only where the filter proves them",
                        self.model.prior_bound, self.filter.barrier.name)
            if warm:
                # the first re-synthesis after data starts from this barrier (fast warm start, not a certificate)
                self.manager.barrier = resolve_barrier(warm, self.system)

    def _maybe_resynthesize(self, ep: int) -> None:
        """Re-synthesize on the schedule, and whenever the model's bound outgrew the barrier's certificate."""
        cert = self.filter.barrier.certified_for if hasattr(self.filter, "barrier") else {}
        grown = False
        if self.manager.history and "w_lo" in cert:
            pm = self.manager.polynomial_model(self.model)
            grown = pm.w_lo < float(cert["w_lo"]) - 1e-12 or pm.w_hi > float(cert["w_hi"]) + 1e-12
        if ep not in self.resynthesize_at and not grown:
            return
        b = self.manager.update(self.model)
        if b is not None:
            self.filter.set_barrier(b)
            b.save(self.out / "barriers" / f"episode_{ep:04d}.json")
            b.save(self.out / "barrier.json")
        elif grown:
            log.warning("episode %d: the model's bound outgrew the barrier's certificate and re-synthesis failed "
                        "(%s); steps the filter cannot certify are counted", ep, self.manager.last_reason)

    # -- between episodes ----------------------------------------------------------------------------
    def end_episode(self, recs: list[StepRecord]) -> None:
        ep = len(self.rows) + 1
        row = episode_row(ep, recs, self.system)
        if self.cfg.filter["kind"] != "none":
            self.model.add_episode([r.state for r in recs], [r.action for r in recs], [r.next_state for r in recs])
            self.model.refit()
            self.filter.on_model_update()
            if self.manager is not None:
                self._maybe_resynthesize(ep)
        if self.comp is not None:
            self.comp.add([r.state for r in recs], [r.a_bar + r.a_cbf for r in recs])
            self.comp.fit()
        row.update(self.filter.episode_stats())
        if self.manager is not None:
            row["certified_area"] = self.manager.certified_area
        row["gp_points"] = len(self.model.data)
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
            self._bar.set_postfix(ret=f"{row['return']:.1f}", unsafe=row["unsafe_steps"],
                                  interv=row["intervention_steps"])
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
        meta = {"status": status, "algo": self.cfg.algo, "seed": self.cfg.seed, "episodes": self.cfg.episodes,
                "episodes_done": len(self.rows), "wall_time_s": self.rows[-1]["wall_time_s"] if self.rows else 0.0,
                "config_hash": self.cfg.config_hash, "filter": self.cfg.filter["kind"],
                "k_delta": self.model.k_delta, "k_delta_confidence": self.model.confidence,
                "torch_threads": torch.get_num_threads()}
        atomic_write_text(self.out / "run.json", json.dumps(meta, indent=2))

    # -- checkpoints ----------------------------------------------------------------------------------
    def save_checkpoint(self) -> None:
        ck = self.out / "checkpoint"
        tmp = self.out / ".checkpoint.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        self.agent.save(tmp / "agent.zip")
        self.agent.save_replay_buffer(tmp / "replay.pkl")
        state = {
            "rows": self.rows,
            "model": self.model.state_dict(),
            "compensator": self.comp,
            "filter": self.filter.state_dict(),
            "barrier_manager": self.manager,
            "env_state": self.env.state.copy(),
            "env_steps": self.env._steps,
            "env_rng": self.env.np_random.bit_generator.state,
            "np_rng": np.random.get_state(),
            "py_rng": random.getstate(),
            "torch_rng": torch.get_rng_state(),
            "layer_records": self.layer.records,
        }
        atomic_write_bytes(tmp / "state.pkl", pickle.dumps(state))
        old = self.out / ".checkpoint.old"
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
        agent.load_replay_buffer(ck / "replay.pkl")
        agent.critic_lr, agent.replay_action = self.cfg.agent.critic_lr, self.cfg.agent.replay_action
        agent.step_hook = None
        self.agent = agent
        self.rows = state["rows"]
        self.model.load_state_dict(state["model"])
        self.comp = state["compensator"]
        self.layer.compensator = self.comp
        self.filter.load_state_dict(state["filter"])
        self.filter.on_model_update()
        self.manager = state["barrier_manager"]
        if self.manager is not None and self.manager.barrier is not None and self.manager.history:
            self.filter.set_barrier(self.manager.barrier)
        self.env.state = state["env_state"]
        self.env._steps = state["env_steps"]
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
            self._bar = tqdm(total=self.cfg.episodes, initial=len(self.rows), unit="ep",
                             desc=f"{self.cfg.algo} seed {self.cfg.seed}", leave=True)
        self.t_start = self.t_episode = time.perf_counter()
        try:
            self.agent.learn(total_timesteps=remaining, callback=_Cb(), reset_num_timesteps=not self.rows,
                             progress_bar=False)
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
        if out.exists() and any(out.iterdir()):
            raise FileExistsError(f"result folder {out} is not empty and holds no run; choose another --out")
        return "new"
    meta = json.loads(meta_path.read_text())
    if meta.get("config_hash") != cfg.config_hash:
        raise FileExistsError(
            f"result folder {out} holds a different run (algo {meta.get('algo')}, seed {meta.get('seed')}, "
            f"config {meta.get('config_hash')} vs {cfg.config_hash}); it is left untouched: choose another --out")
    if meta.get("status") == "complete":
        return "complete"
    if not resume:
        raise FileExistsError(f"result folder {out} holds an unfinished run of this config "
                              f"({meta.get('episodes_done')} episodes done): pass --resume to continue it")
    return "resume" if (out / "checkpoint").exists() or (out / ".checkpoint.old").exists() else "new"


def run(cfg: RunConfig, out_dir: str | Path, resume: bool = False, progress: bool | None = None,
        episode_logger=None) -> RunResult:
    """Train one run of `cfg` into `out_dir` (see the module docstring); returns its result.

    `episode_logger` (an EpisodeLogger, e.g. TensorBoardLogger) receives every finished episode's row;
    the caller closes it.
    """
    cfg.validate()
    out = Path(out_dir)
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
