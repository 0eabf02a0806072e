"""Contract tests over the registry: every registered environment passes Gymnasium's checker and is reproducible."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sosrl  # noqa: F401  (registers the environments)
from sosrl.systems import SYSTEMS


@pytest.fixture(params=sorted(SYSTEMS), ids=str)
def spec(request):
    return SYSTEMS[request.param]


def test_registered_env_passes_the_checker(spec):
    env = gym.make(spec.env_id)
    check_env(env.unwrapped, skip_render_check=True)


def test_same_seed_same_rollout_and_cost_marks_the_unsafe_steps(spec):
    def rollout(seed):
        env = gym.make(spec.env_id).unwrapped
        env.action_space.seed(seed)
        _, info = env.reset(seed=seed)
        states, costs = [info["state"]], []
        for _ in range(30):
            _, _, _, trunc, info = env.step(env.action_space.sample())
            states.append(info["state"])
            assert info["cost"] == (1.0 if info["unsafe"] else 0.0)
            costs.append(info["cost"])
            if trunc:
                break
        return np.array(states), costs

    (a, ca), (b, cb) = rollout(3), rollout(3)
    np.testing.assert_array_equal(a, b)
    assert ca == cb
    assert not np.array_equal(a, rollout(4)[0])


def test_reset_to_a_given_state_and_refuse_a_malformed_one(spec):
    env = gym.make(spec.env_id).unwrapped
    s = 0.5 * (np.asarray(env.system.start_box[0]) + np.asarray(env.system.start_box[1]))
    _, info = env.reset(seed=0, options={"state": s})
    np.testing.assert_array_equal(info["state"], s)
    with pytest.raises(ValueError, match="finite numbers"):
        env.reset(options={"state": list(s) + [0.0]})


def test_batched_plant_prior_and_inputs_keep_the_contract(spec):
    """`true_step_batch` is `true_step` row by row (actions beyond the box included); the prior, when stated, and the
    declared inputs have one entry per uncertainty direction; valid states lie in the constraint set."""
    from sosrl.models.learned import direction_inputs

    system = spec.cls()
    rng = np.random.default_rng(0)
    S = system.sample_valid_states(rng, 40)
    assert S.shape == (40, system.state_dim) and system.in_constraints(S).all()
    A = rng.uniform(1.5 * system.action_low, 1.5 * system.action_high, (40, system.action_dim))
    np.testing.assert_allclose(
        system.true_step_batch(S, A), np.stack([system.true_step(s, a) for s, a in zip(S, A)]), rtol=0, atol=1e-12
    )
    k = system.uncertainty_dim
    assert len(direction_inputs(system)) == k
    pr = system.residual_prior(S)
    if pr is not None:
        assert pr.k == k and np.asarray(pr.mean0).shape == ((40,) if k == 1 else (40, k))
        assert np.all(np.asarray(pr.radius0) >= 0) and np.all(np.asarray(pr.radius1) >= 0)
