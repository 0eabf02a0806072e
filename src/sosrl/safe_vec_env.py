"""n barrier-filtered environments that share one model and one filter, as a Stable-Baselines3 `VecEnv`.

`make_safe_vec_env(system_id, n_envs, filter="sos", **options)` builds the configuration `make_safe_env` builds
and n plants of the system. Every plant has its own safety layer (compensator term, model check, step records);
the learned model, the filter, the compensator and the between-episode work are shared. A step proposes the n
nominal actions (`SafetyLayer.propose`), certifies them in one `SafetyFilter.filter_batch` call (each state's
answer is the one `certify` gives it alone: sosrl.filters.base, 'Batches') and applies each answer to its plant
(`SafetyLayer.apply`). Within a step all n proposals are certified with the model as it stood before the step;
the model checks of the step follow in lane order, and a violation widens the interval from the next step on
(as in one env, where it widens before the next step is filtered).

An env whose episode ends (terminated or truncated) is reset at once, as SB3's vectorised envs do: `infos[i]`
holds `terminal_observation` and `TimeLimit.truncated`, and the finished episode is closed. With
`auto_update=True` (the default) the between-episode work (`sosrl.pipeline.EpisodeUpdater`: the refit, the
barrier re-synthesis on its schedule, the compensator) runs at the end of every step in which episodes ended,
once per closed episode in lane order, so `model.learn(...)` of an SB3 agent needs no callback; with
`auto_update=False` the caller runs it with :meth:`SafeVecEnv.end_episodes`. Closed episodes are numbered in that
order; `updates` and `episode_rows` hold one entry each, as :class:`~sosrl.safe_env.SafeEnv`'s.

Seeds: `seed(s)` (or the `seed` option) gives env i the start sequence of seed s + i.

>>> import numpy as np
>>> venv = make_safe_vec_env("pendulum", 3, filter="qp", **{"env.episode_steps": 4})
>>> obs = venv.reset()
>>> for _ in range(4):
...     obs, rewards, dones, infos = venv.step(np.zeros((3, 1)))
>>> (obs.shape, dones.tolist(), len(venv.episode_rows), sum(r["unsafe_steps"] for r in venv.episode_rows))
((3, 3), [True, True, True], 3, 0)
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sosrl.config import RunConfig
from sosrl.layer import ObservationFeatures, SafetyLayer
from sosrl.pipeline import EpisodeUpdate, EpisodeUpdater, build_env
from sosrl.pipeline.build import make_plant, wrap_plant
from sosrl.safe_env import close_episode, safe_env_config


class SafeVecEnv(VecEnv):
    """n safety-filtered envs of one configuration sharing its model and filter (module docstring)."""

    def __init__(self, config: RunConfig, n_envs: int, auto_update: bool = True):
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        config.validate()
        _env, system, model, flt, comp, layer, agent_env = build_env(config)
        self.config, self.system, self.model, self.safety_filter = config, system, model, flt
        self.filtered = config.filter["kind"] != "none"
        self.layers: list[SafetyLayer] = [layer]
        self.agent_envs: list[gym.Env] = [agent_env]
        for _ in range(int(n_envs) - 1):
            lane, lane_env = wrap_plant(config, make_plant(config), flt, comp)
            self.layers.append(lane)
            self.agent_envs.append(lane_env)
        self.auto_update = bool(auto_update)
        self._updater = EpisodeUpdater(system, model, flt, comp, config.barrier, filtered=self.filtered)
        self.updates: list[EpisodeUpdate] = []
        self.episode_rows: list[dict] = []
        self._actions: np.ndarray | None = None
        super().__init__(int(n_envs), agent_env.observation_space, agent_env.action_space)
        self._seeds = [int(config.seed) + i for i in range(self.num_envs)]

    # -- the VecEnv interface ---------------------------------------------------------------------------------
    def reset(self):
        obs = []
        for i, env in enumerate(self.agent_envs):
            o, _ = env.reset(seed=self._seeds[i], options=self._options[i] or None)
            obs.append(o)
        self._reset_seeds()
        self._reset_options()
        return np.stack(obs)

    def step_async(self, actions) -> None:
        A = np.asarray(actions, float).reshape(self.num_envs, -1)
        self._actions = A

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions)")
        A, self._actions = self._actions, None
        props = [lane.propose(a) for lane, a in zip(self.layers, A)]
        t0 = time.perf_counter()
        batch = self.safety_filter.filter_batch(
            np.stack([p.state for p in props]), np.stack([p.a_nom for p in props]), wrapped=True
        )
        per_state = (
            time.perf_counter() - t0
        ) / self.num_envs  # the batch's time per state, where no result has its own
        obs, rewards = [], np.zeros(self.num_envs, np.float32)
        dones, infos = np.zeros(self.num_envs, bool), []
        for i, (lane, env, prop) in enumerate(zip(self.layers, self.agent_envs, props)):
            o, r, terminated, truncated, info = lane.apply(prop, batch.result(i, prop.a_nom, per_state))
            if isinstance(env, ObservationFeatures):
                o = env.observation(o)
            rewards[i], dones[i] = r, terminated or truncated
            if dones[i]:
                info["terminal_observation"] = o
                info["TimeLimit.truncated"] = bool(truncated and not terminated)
                o, _ = env.reset()
            obs.append(o)
            infos.append(info)
        if self.auto_update and dones.any():
            self.end_episodes()
        return np.stack(obs), rewards, dones, infos

    def close(self) -> None:
        for env in self.agent_envs:
            env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.agent_envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._get_indices(indices):
            setattr(self.agent_envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [
            getattr(self.agent_envs[i], method_name)(*method_args, **method_kwargs) for i in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        out = []
        for i in self._get_indices(indices):
            env, found = self.agent_envs[i], False
            while isinstance(env, gym.Wrapper) and not found:
                found, env = isinstance(env, wrapper_class), env.env
            out.append(found)
        return out

    # -- between episodes ------------------------------------------------------------------------------------
    def end_episodes(self) -> EpisodeUpdate | None:
        """Run the between-episode work for every episode closed since the last call, in lane order; returns the
        last one's EpisodeUpdate (None when none was closed)."""
        update = None
        for lane in self.layers:
            for recs in lane.pop_finished():
                update = close_episode(recs, self._updater, self.system, self.filtered, self.updates, self.episode_rows)
        return update


def make_safe_vec_env(
    system_id: str = "pendulum", n_envs: int = 4, filter: str = "sos", auto_update: bool = True, **options
) -> SafeVecEnv:
    """`n_envs` safety-filtered envs of a registered system sharing one model and filter (module docstring).

    `system_id`, `filter` and `options` as for :func:`sosrl.make_safe_env` (ValueError for an unknown one)."""
    cfg = safe_env_config(system_id, filter, options, "make_safe_vec_env")
    if cfg.barrier.get("excite_every"):
        raise ValueError(
            "barrier.excite_every is not available in make_safe_vec_env (use make_safe_env or sosrl train)"
        )
    return SafeVecEnv(cfg, n_envs, auto_update=auto_update)


__all__ = ["SafeVecEnv", "make_safe_vec_env"]
