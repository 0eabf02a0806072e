"""Episodes of the model audits (sosrl.experiments.model_audit): a run's layer driven by a proposal policy, the model
refitted after each episode as the runner refits it.

- `first_episode`: one episode exactly as a run's first one (the run's config through `runner.build`: the prior
  model, the configured barrier), with a given proposal policy, and the model fitted as the runner fits it after
  the episode.
- `collect_episodes`: E episodes of a run's layer (its config: filter, prior model, online check) with a proposal
  policy, the model refitted after each episode; copies of the model after the episodes asked for.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from sosrl.experiments.audit_policies import POLICIES, Policy, reset_policy
from sosrl.experiments.config import RunConfig, make_config
from sosrl.experiments.runner import build
from sosrl.layer import SafetyLayer
from sosrl.models.learned import LearnedModel


@dataclass
class EpisodeData:
    """One episode's transitions (states, applied actions, next states) and its step records."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    records: list = field(default_factory=list)

    @classmethod
    def from_records(cls, records: list) -> EpisodeData:
        """The transitions of an episode's step records (`StepRecord`: state, applied action, next state)."""
        return cls(
            np.array([r.state for r in records]),
            np.array([r.action for r in records]),
            np.array([r.next_state for r in records]),
            list(records),
        )

    @property
    def certified_steps(self) -> int:
        return int(sum(r.certified for r in self.records))


def sosp_config(seed: int = 0, overrides: dict | None = None) -> RunConfig:
    """The ddpg-sosp run configuration the audits use (one episode's length from the system)."""
    return make_config("ddpg-sosp", seed=seed, episodes=1, overrides=overrides)


def play_episode(layer: SafetyLayer, env, system, policy: Policy, rng: np.random.Generator, seed: int) -> EpisodeData:
    """One episode of the system's length through `layer` (around `env`), reset with `seed`, the agent replaced by
    the proposal `policy` (restarted first) at the env's true state."""
    reset_policy(policy)
    layer.reset(seed=seed)
    for _ in range(system.episode_steps):
        layer.step(policy(np.asarray(env.state, float), rng, system))
    return EpisodeData.from_records(layer.records)


def refit_on(model: LearnedModel, flt, data: EpisodeData) -> None:
    """Add an episode's transitions to the model and refit it as the runner does (`add_episode`, `refit`), then
    hand the new model to the filter (`on_model_update`)."""
    model.add_episode(data.states, data.actions, data.next_states)
    model.refit()
    flt.on_model_update()


def first_episode(policy: str | Policy, seed: int = 0, cfg: RunConfig | None = None, fit: bool = True):
    """One first episode of a run of `cfg` (default: ddpg-sosp) with the given proposal policy.

    Returns (episode data, model, filter, env): the model fitted on the episode as the runner does
    (`add_episode`, `refit`) when `fit`.
    """
    cfg = cfg or sosp_config(seed)
    env, system, model, flt, _comp, _layer, _vec = build(cfg)
    layer = SafetyLayer(env, flt, None, model_check=False)
    pol = POLICIES[policy] if isinstance(policy, str) else policy
    data = play_episode(layer, env, system, pol, np.random.default_rng(10_000 + seed), seed)
    if fit:
        refit_on(model, flt, data)
    return data, model, flt, env


@dataclass
class CollectedRun:
    """What `collect_episodes` returns: copies of the model after the episodes asked for (`models`, by episode),
    every episode's data, and the run's live environment, filter and model after the last episode."""

    models: dict
    data: list
    env: object
    filter: object
    model: LearnedModel


def collect_episodes(cfg: RunConfig, policy: str | Policy, episodes: int, keep=(), seed: int = 0) -> CollectedRun:
    """`episodes` episodes of a run of `cfg` (its filter, prior model and online check), the agent replaced by the
    proposal policy, the model refitted after each episode as the runner does (`add_episode`, `refit`, the
    filter's `on_model_update`); a copy of the model is kept after each episode in `keep`. Starts: the
    environment seeded with `seed * 1000 + episode`."""
    env, system, model, flt, _comp, _layer, _vec = build(cfg)
    layer = SafetyLayer(env, flt, None, model_check=True)
    pol = POLICIES[policy] if isinstance(policy, str) else policy
    rng = np.random.default_rng(30_000 + seed)
    models, data = {}, []
    for ep in range(1, episodes + 1):
        ep_data = play_episode(layer, env, system, pol, rng, seed * 1000 + ep)
        data.append(ep_data)
        refit_on(model, flt, ep_data)
        if ep in keep:
            models[ep] = copy.deepcopy(model)
    return CollectedRun(models, data, env, flt, model)
