"""The vectorised safe env: n plants, one model and one filter, one batched filter call per step."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import TD3

import sosrl
from sosrl.safe_vec_env import SafeVecEnv, make_safe_vec_env

STEPS = 5  # steps per episode of the tests' envs


def _actions(k: int, n: int) -> np.ndarray:
    """A fixed, varied proposal per env and step, in the pendulum's torque units (some outside the safe set's)."""
    return np.array([[np.sin(1.3 * k + 0.7 * i) * 2.0] for i in range(n)])


@pytest.mark.parametrize("kind", ["qp", "sos"])
def test_one_env_steps_as_the_safe_env_steps(kind):
    """n = 1 is make_safe_env's env: the same decisions, rewards and records from the same seed and proposals."""
    opts = {"env.episode_steps": STEPS, "seed": 3}
    single = sosrl.make_safe_env("pendulum", filter=kind, **opts)
    venv = make_safe_vec_env("pendulum", 1, filter=kind, auto_update=False, **opts)
    obs_v = venv.reset()
    obs_s, _ = single.reset(seed=3)
    assert np.array_equal(obs_v[0], obs_s)
    for k in range(STEPS):
        obs_v, r_v, d_v, info_v = venv.step(_actions(k, 1))
        obs_s, r_s, term, trunc, info_s = single.step(_actions(k, 1)[0].astype(np.float32))
        assert r_v[0] == np.float32(r_s)
        assert np.array_equal(info_v[0]["action"], info_s["action"])
        assert info_v[0]["certified"] == info_s["certified"] and info_v[0]["filter_status"] == info_s["filter_status"]
    assert d_v[0] and (term or trunc)
    assert np.array_equal(info_v[0]["terminal_observation"], obs_s)
    venv.end_episodes()
    single.end_episode()
    assert venv.episode_rows[0]["return"] == single.episode_rows[0]["return"]
    assert len(venv.model.data) == len(single.model.data) == STEPS


def test_each_state_gets_the_answer_the_filter_gives_it_alone():
    venv = make_safe_vec_env("pendulum", 4, filter="qp", auto_update=False, **{"env.episode_steps": STEPS})
    venv.reset()
    states = np.stack([lane.filter.system.wrap_state(lane.env.unwrapped.state) for lane in venv.layers])
    A = _actions(0, 4)
    alone = [venv.safety_filter.certify(s, a).action for s, a in zip(states, A)]
    _, _, _, infos = venv.step(A)
    for i in range(4):
        assert np.array_equal(infos[i]["action"], alone[i])
        assert np.array_equal(venv.layers[i].records[-1].state, states[i])


def test_episodes_are_closed_in_lane_order_and_refit_the_shared_model():
    venv = make_safe_vec_env("pendulum", 3, filter="qp", **{"env.episode_steps": STEPS, "seed": 1})
    obs = venv.reset()
    assert obs.shape == (3, 3)
    for k in range(2 * STEPS):
        obs, _, dones, _ = venv.step(_actions(k, 3))
        assert dones.all() == ((k + 1) % STEPS == 0)
    assert [r["episode"] for r in venv.episode_rows] == [1, 2, 3, 4, 5, 6]
    assert len(venv.model.data) == 6 * STEPS  # one shared model: every lane's transitions
    assert sum(r["unsafe_steps"] for r in venv.episode_rows) == 0
    starts = {tuple(np.round([r["start_theta"], r["start_thetadot"]], 12)) for r in venv.episode_rows[:3]}
    assert len(starts) == 3  # env i starts from the sequence of seed + i


def test_an_sb3_agent_learns_on_it_and_every_episode_is_closed():
    venv = make_safe_vec_env("pendulum", 2, filter="qp", **{"env.episode_steps": STEPS})
    agent = TD3("MlpPolicy", venv, learning_starts=4, seed=0, device="cpu", policy_kwargs={"net_arch": [8, 8]})
    agent.learn(total_timesteps=4 * STEPS)  # 2 envs: 10 vector steps, 2 episodes each
    assert len(venv.episode_rows) == 4 and len(venv.updates) == 4
    assert sum(r["unsafe_steps"] for r in venv.episode_rows) == 0


def test_bad_arguments_are_refused_before_anything_is_built():
    with pytest.raises(ValueError, match="n_envs must be a positive integer"):
        make_safe_vec_env("pendulum", 0, filter="qp")
    with pytest.raises(ValueError, match="filter must be one of"):
        make_safe_vec_env("pendulum", 2, filter="lp")
    with pytest.raises(ValueError, match=r"make_safe_vec_env\(\.\.\., filter=\.\.\.\)"):
        make_safe_vec_env("pendulum", 2, filter="qp", **{"filter.kind": "sos"})
    cfg = sosrl.make_safe_env("pendulum", filter="qp").config
    with pytest.raises(ValueError, match="n_envs must be a positive integer"):
        SafeVecEnv(cfg, True)
