"""Building a filtered environment from a run configuration (docs/architecture.md, 'Pipeline'): the plant env,
the learned model, the filter, the compensator and the safety layer, as `sosrl.experiments.runner` trains with and
`sosrl.make_safe_env` returns."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sosrl.compensator import Compensator
from sosrl.config import RunConfig
from sosrl.filters import make_filter
from sosrl.grids import grid_points
from sosrl.layer import ObservationFeatures, ProposalBox, SafetyLayer
from sosrl.models.learned import LearnedModel, default_gp, prior_scale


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
    `layer` the SafetyLayer around it, `agent_env` what an agent steps (the layer, or the layer in its ProposalBox
    and ObservationFeatures).
    """
    env = make_plant(cfg)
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
    layer, agent_env = wrap_plant(cfg, env, flt, comp)
    return env, system, model, flt, comp, layer, agent_env


def make_plant(cfg: RunConfig) -> Any:
    """The unwrapped plant env of a validated config (one more plant for the same filter: `wrap_plant`)."""
    return gym.make(cfg.env_id, params=cfg.env).unwrapped


def wrap_plant(cfg: RunConfig, env, flt, comp) -> tuple[SafetyLayer, gym.Env]:
    """The SafetyLayer of a config around the plant `env` with the filter and compensator given, and the env an agent
    steps (the layer, or the layer in its ProposalBox and ObservationFeatures)."""
    layer = SafetyLayer(
        env,
        flt,
        comp,
        model_check=cfg.filter["kind"] != "none",
        intervention_penalty=cfg.agent.intervention_penalty,
        reward_scale=cfg.agent.reward_scale,
    )
    agent_env: gym.Env = layer
    if cfg.agent.action_scale:
        agent_env = ProposalBox(agent_env, cfg.agent.action_scale)
    if cfg.agent.observation != "env" or cfg.agent.observation_scale:
        agent_env = ObservationFeatures(agent_env, cfg.agent.observation, cfg.agent.observation_scale)
    return layer, agent_env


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
        grid = grid_points(axes)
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
