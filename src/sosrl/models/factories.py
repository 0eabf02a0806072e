"""Learned models built for a system: the default one and one fitted on true-plant rollouts (tests, benchmarks)."""

from __future__ import annotations

import numpy as np

from sosrl.models.learned import LearnedModel
from sosrl.models.priors import default_gp


def default_model(system, prior_bound: float | None = None, mean_degree: int | None = None) -> LearnedModel:
    """A LearnedModel with the default GP per uncertainty direction (direction j seeded with j), not fitted.

    `prior_bound` None: the system's parameter-box prior where it has one, else 1.0 (a system without one needs
    a number).
    """
    if prior_bound is None and system.residual_prior(np.zeros((1, system.state_dim))) is None:
        prior_bound = 1.0
    k = system.uncertainty_dim
    gps = [
        default_gp(system, prior_bound, seed=j, mean_degree=mean_degree, direction=j if k > 1 else None)
        for j in range(k)
    ]
    return LearnedModel(system, prior_bound=prior_bound, gps=gps)


def reference_model(
    system,
    n_episodes: int = 5,
    seed: int = 0,
    noise_std: float = 3.0,
    gains=None,
    mean_degree: int | None = None,
    prior_bound: float | None = None,
) -> tuple[LearnedModel, dict]:
    """A LearnedModel whose GPs are fitted on a seeded rollout of the true plant under a noisy linear law.

    Returns (model, data) with data = {"states", "actions", "next_states"} (arrays, one row per step).
    The law `a = -gains . s + N(0, noise_std^2)` (clipped to the action box; `gains` default: the system's
    `rollout_gains`, (n,) for one action, (m, n) for several) keeps the plant near its equilibrium while
    exciting the action, so the GPs see the model mismatch in both s and a. `mean_degree`: the GPs'
    polynomial-mean degree (None: the GP's default). `prior_bound`: the model's (required for a system
    without a parameter-box prior; default 1.0 there).
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(system.rollout_gains if gains is None else gains, float)
    m = system.action_dim
    if K.shape not in ((system.state_dim,), (m, system.state_dim)) or (m > 1 and K.ndim == 1):
        raise ValueError(f"rollout gains of {system.name!r} must be ({m}, {system.state_dim}), got {K.shape}")
    S, A, S1 = [], [], []
    steps = system.episode_steps
    for _ in range(n_episodes):
        s = system.sample_start(rng)
        for _ in range(steps):
            if K.ndim == 1:
                a = np.array([-K @ s + noise_std * rng.standard_normal()])
            else:
                a = -K @ s + noise_std * rng.standard_normal(m)
            a = np.clip(a, system.action_low, system.action_high)
            s1 = system.true_step(s, a)
            S.append(s)
            A.append(a)
            S1.append(s1)
            s = s1
    model = default_model(system, prior_bound=prior_bound, mean_degree=mean_degree)
    model.add_episode(np.array(S), np.array(A), np.array(S1))
    model.refit()
    return model, {"states": np.array(S), "actions": np.array(A), "next_states": np.array(S1)}


def identified_model(system, n: int, seed: int = 0) -> LearnedModel:
    """The default learned model fitted on `n` true-plant transitions from states and actions drawn uniformly over
    the model box and the action box (seeded): data everywhere, as a simulator reset to any state gives them."""
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    S = rng.uniform(lo, hi, (int(n), system.state_dim))
    A = rng.uniform(system.action_low, system.action_high, (int(n), system.action_dim))
    model = default_model(system)
    model.add_episode(S, A, system.true_step_batch(S, A))
    model.refit()
    return model
