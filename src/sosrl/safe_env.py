"""One call to a barrier-filtered environment for any agent: `make_safe_env(system_id, filter="sos", **options)`.

The returned :class:`SafeEnv` is the runner's own construction (`sosrl.pipeline.build_env`): the
registered system's env, the learned model (nominal model + GP residual, interval W(s)), the filter
("sos": the SOS barrier filter with barrier re-synthesis, "qp": the CBF-QP filter of Cheng et al. 2019,
"none": pass-through), the compensator where the configuration enables it, inside the
:class:`~sosrl.layer.SafetyLayer`. Between episodes the driver calls :meth:`SafeEnv.end_episode`, which runs
the runner's between-episode work (`sosrl.pipeline.EpisodeUpdater`, one implementation for both).

>>> import sosrl
>>> env = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": 5})
>>> obs, info = env.reset(seed=0)
>>> for _ in range(5):
...     obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
>>> update = env.end_episode()
>>> (update.episode, update.steps, env.episode_rows[-1]["unsafe_steps"])
(1, 5, 0)
"""

from __future__ import annotations

import gymnasium as gym

from sosrl.config import RunConfig, make_config, with_system
from sosrl.excitation import ExcitationSchedule, excite
from sosrl.layer import StepRecord
from sosrl.pipeline import EpisodeUpdate, EpisodeUpdater, build_env, episode_row, update_columns

#: the filter names of `make_safe_env` and the run algorithm whose preset configures each
FILTER_ALGOS = {"sos": "ddpg-sosp", "qp": "ddpg-qp", "none": "ddpg"}


class SafeEnv(gym.Wrapper):
    """The safety-filtered env of one configuration, drivable by any agent or loop.

    `step(a)` filters the action a (after the compensator's term, if any), applies the result and returns
    the layer's `info` (`a_rl`, `action`, `intervened`, `certified`, `recovering`, `barrier`, `unsafe`, `cost`,
    the online model check's `model_violation`, ...). `reset(seed=..., options={"state": s})` starts from the state `s`
    (the system's `state_dim` finite numbers; ValueError otherwise) instead of the start distribution.

    Between episodes: call :meth:`end_episode` after an episode ends (terminated or truncated) and before
    the first step of the next one, either before or after `reset()`. `reset()` never runs it itself: the
    driver decides when the model refit and the barrier re-synthesis (seconds for "sos") happen. A
    vectorised env (SB3's) resets inside `step()`; call `end_episode()` from a callback when `dones` is set.
    Without the call the filter keeps its current model: still filtered, never refit. With `barrier.excite_every`
    (and `barrier.excite_until`) the call also switches the next episode's excitation on or off (sosrl.excitation).

    Public components: `model` (the :class:`~sosrl.models.learned.LearnedModel`: `model.interval(s)` the
    residual interval W(s) as mean and half-width valid over the action box, a tuple of one per direction for a
    system with several (`model.intervals(s)`: always the tuple), `model.step_model(s)` the
    affine step `s+ = c + B a + e w` with the bounds of `w`, `model.gps` the GP of each uncertainty
    direction, `model.gp` the one of a one-direction system, `model.data` the stored transitions),
    `safety_filter`, `compensator` (None without), `barrier_manager` (None without re-synthesis), `layer`,
    `system`, `config` (the resolved RunConfig), `records` (the StepRecords of the episode in progress),
    `updates` (one EpisodeUpdate per closed episode) and `episode_rows` (the runner's per-episode metrics of
    each closed episode, `episode_columns`, timing columns aside).
    """

    def __init__(self, config: RunConfig):
        config.validate()
        _env, system, model, flt, comp, layer, agent_env = build_env(config)
        super().__init__(agent_env)
        self.config = config
        self.system = system
        self.model = model
        self.safety_filter = flt
        self.layer = layer
        self.filtered = config.filter["kind"] != "none"
        self._updater = EpisodeUpdater(system, model, flt, comp, config.barrier, filtered=self.filtered)
        self.updates: list[EpisodeUpdate] = []
        self.episode_rows: list[dict] = []
        self._episode_over = False
        self._excitation = ExcitationSchedule.from_options(config.barrier, None, "make_safe_env", self.filtered)

    @property
    def compensator(self):
        """The compensator abar_phi(s) (None when the configuration disables it or there is no filter)."""
        return self.layer.compensator

    @property
    def barrier_manager(self):
        """The SOS barrier re-synthesis manager (None without `barrier.resynthesize`)."""
        return self._updater.manager

    @property
    def records(self) -> list[StepRecord]:
        """The StepRecords of the episode in progress (or just ended, before `end_episode`/`reset`)."""
        return list(self.layer.records)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._episode_over = bool(terminated or truncated)
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed=None, options=None):
        """Start an episode (see the class docstring: never runs `end_episode`).

        `options={"state": s}` is validated before anything changes (ValueError naming the bad value)."""
        start = self.unwrapped.check_reset_options(options)
        if start is not None:
            options = {**options, "state": start}
        self._episode_over = False
        return self.env.reset(seed=seed, options=options)

    def end_episode(self) -> EpisodeUpdate | None:
        """Run the between-episode work for every episode closed since the last call; returns the last one's
        EpisodeUpdate (None when no episode was closed since).

        An episode is closed when it ended (terminated/truncated) or was cut by `reset()`. With a filter: the
        transitions join the model's data, the GP is refit (the online check's response rules), the filter
        takes the new model and, for "sos", the barrier is re-synthesized on its schedule, after a model
        violation or when the model outgrew its certificate; then the compensator is refit. RuntimeError
        while an episode is still running.
        """
        if self.layer.records and not self._episode_over:
            raise RuntimeError(
                "end_episode() called while an episode is running: call it after the episode "
                "ends (terminated or truncated), before the next one's first step"
            )
        pending = self.layer.pop_finished()
        if self.layer.records:  # ended, not yet reset: close it here so that reset() does not keep it
            pending.append(self.layer.records)
            self.layer.records = []
        self._episode_over = False
        update = None
        for recs in pending:
            update = close_episode(recs, self._updater, self.system, self.filtered, self.updates, self.episode_rows)
        excite(self.layer, self.safety_filter, self._excitation, len(self.updates) + 1)
        return update


def close_episode(
    records: list[StepRecord], updater: EpisodeUpdater, system, filtered: bool, updates: list, rows: list
) -> EpisodeUpdate:
    """The between-episode work for one closed episode, numbered after the `updates` so far: its result row (the
    runner's episode metrics) and its EpisodeUpdate, appended to `rows` and `updates`; returns the update."""
    ep = len(updates) + 1
    row = episode_row(ep, records, system, filtered)
    update = updater.update(records, ep)
    row.update(update_columns(update, filtered))
    updates.append(update)
    rows.append(row)
    return update


def make_safe_env(system_id: str = "pendulum", filter: str = "sos", **options) -> SafeEnv:
    """The safety-filtered env of a registered system, constructed as `sosrl train` constructs it.

    `system_id`: a registered name ("pendulum", "cartpole", "car-following") or its env id
    ("sosrl/SafePendulum-v0"). `filter`: "sos" (SOS barrier filter with re-synthesis, the ddpg-sosp
    configuration), "qp" (CBF-QP, ddpg-qp) or "none" (pass-through, ddpg). `options`: run-config keys,
    dotted as in `--set` (pass them as `**{"model.k_delta": 2.0, "env.episode_steps": 100}`), plus `seed`
    (seeds the GPs and the compensator; the env's starts come from `reset(seed=...)`) and `recipe`; they
    are resolved by `sosrl.config.make_config`, so an unknown key or a bad value raises its
    ValueError. The agent-side keys (`agent.*` other than `observation`, `observation_scale`,
    `action_scale`, `intervention_penalty`, `reward_scale`) have no effect here: the agent is the caller's.
    """
    return SafeEnv(safe_env_config(system_id, filter, options, "make_safe_env"))


def safe_env_config(system_id: str, filter: str, options: dict, caller: str) -> RunConfig:
    """The resolved configuration of `caller(system_id, filter=filter, **options)` (make_safe_env's arguments);
    ValueError for an unknown filter, a filter.kind option or a bad key or value."""
    if filter not in FILTER_ALGOS:
        raise ValueError(f"filter must be one of {', '.join(FILTER_ALGOS)}; got {filter!r}")
    if "filter.kind" in options or "filter" in options:
        raise ValueError(f"choose the filter with {caller}(..., filter=...), not with a filter.kind option")
    options = dict(options)
    recipe = options.pop("recipe", None)
    seed = options.pop("seed", 0)
    return make_config(
        FILTER_ALGOS[filter], seed=seed, episodes=1, overrides=with_system(options, system_id), recipe=recipe
    )


__all__ = ["FILTER_ALGOS", "SafeEnv", "close_episode", "make_safe_env", "safe_env_config"]
