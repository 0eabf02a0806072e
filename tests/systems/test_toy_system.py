"""A new system is one file: a double integrator registered in tests/toy_system.py alone trains DDPG-SOSP through the
public API."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from toy_system import DT, TRUE_GAIN

from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run


def test_the_toy_system_is_registered_and_passes_the_env_checker():
    env = gym.make("sosrl/ToyDoubleIntegrator-v0")
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=0)
    s0 = info["state"]
    assert np.all(np.abs(s0) <= 0.05)
    _obs, _r, _term, _trunc, info = env.step(np.array([1.0], np.float32))
    assert info["state"][1] == pytest.approx(s0[1] + DT * TRUE_GAIN, abs=1e-12)
    assert info["state"][0] == pytest.approx(s0[0] + DT * info["state"][1], abs=1e-12)


def test_toy_system_trains_ddpg_sosp_with_certified_steps(tmp_path):
    cfg = make_config(
        "ddpg-sosp",
        seed=0,
        episodes=2,
        overrides={
            "env_id": "sosrl/ToyDoubleIntegrator-v0",
            "barrier.resynthesize": False,
            "agent.actor_layers": [16, 16],
            "agent.critic_layers": [16, 16],
            "agent.learning_starts": 20,
            "model.prior_bound": 0.2,
        },
    )
    res = run(cfg, tmp_path / "toy", progress=False)
    assert res.status == "complete" and len(res.episodes) == 2
    rows = res.episodes
    # the system's own metric column, the start columns named after its states
    assert {"max_abs_x", "start_x", "start_v"} <= set(rows[0])
    # episode 2 runs with the GP fitted on episode 1: its steps are certified by the SOS filter
    steps = [r for r in (tmp_path / "toy" / "steps.csv").read_text().splitlines()[1:] if r.startswith("2,")]
    assert len(steps) == 40
    header = (tmp_path / "toy" / "steps.csv").read_text().splitlines()[0].split(",")
    cert = header.index("certified")
    n_cert = sum(int(r.split(",")[cert]) for r in steps)
    assert n_cert >= 30, n_cert
    assert int(rows[1]["unsafe_steps"]) == 0
