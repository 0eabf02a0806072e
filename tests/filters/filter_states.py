"""Inputs shared by the filter tests: the learned pendulum they decide on, and states that exercise the filters."""

import numpy as np

from sosrl.bench import boundary_states
from sosrl.models.factories import reference_model
from sosrl.systems.pendulum import PendulumSystem


def learned_pendulum(seed: int = 3):
    """(system, model, data): the pendulum with the model learned from two reference episodes of `seed`."""
    system = PendulumSystem()
    model, data = reference_model(system, n_episodes=2, seed=seed)
    return system, model, data


def mixed_states(system, model, barrier, n: int, seed: int):
    """n random states of the model box with noisy proposals (up to 1.5 times the action box), and n states just
    inside the barrier's certified set pushing outward (`boundary_states`: the constraints bind there)."""
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(v, float) for v in system.model_box)
    S = rng.uniform(lo, hi, size=(n, len(lo)))
    A = rng.uniform(1.5 * system.action_low, 1.5 * system.action_high, size=(n, system.action_dim))
    Sb, Ab = boundary_states(barrier, system, model, n, rng)
    return np.vstack([S, Sb]), np.vstack([A, Ab])
