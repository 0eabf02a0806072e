"""agent.action_scale: the agent proposes in a part of the actuator box, the filter still applies any action of it,
and the replay buffer keeps applied actions beyond the agent's own box (`sosrl.layer.ProposalBox`)."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from support import SMALL_RUN

import sosrl
from sosrl.agents import replay_buffer_action
from sosrl.experiments import runner as runner_mod
from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run
from sosrl.layer import ProposalBox

SMALL = {**SMALL_RUN, "agent.replay_proposal": False}


def test_the_proposal_box_is_the_boxs_centre_plus_the_fraction_of_its_half_width():
    env = sosrl.make_safe_env("pendulum", filter="none")
    box = ProposalBox(env, [0.25])
    lo, hi = env.action_space.low, env.action_space.high
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    np.testing.assert_allclose(box.action_space.low, centre - 0.25 * half, rtol=1e-6)
    np.testing.assert_allclose(box.action_space.high, centre + 0.25 * half, rtol=1e-6)
    assert not np.allclose(box.action_space.high, hi)  # narrower than the actuator box


def test_the_proposal_box_passes_actions_on_unchanged():
    plain = sosrl.make_safe_env("car-following", filter="sos")
    narrowed = sosrl.make_safe_env("car-following", filter="sos", **{"agent.action_scale": [0.1]})
    assert (narrowed.action_space.low.tolist(), narrowed.action_space.high.tolist()) == ([-10.0], [10.0])
    assert (plain.action_space.low.tolist(), plain.action_space.high.tolist()) == ([-100.0], [100.0])
    for env in (plain, narrowed):
        env.reset(seed=0)
    for a in ([4.0], [-7.5], [9.0]):
        _, r1, *_, i1 = plain.step(np.array(a, np.float32))
        _, r2, *_, i2 = narrowed.step(np.array(a, np.float32))
        assert i1["a_rl"].tolist() == i2["a_rl"].tolist() == a
        assert i1["action"].tolist() == i2["action"].tolist()
        assert r1 == r2


@pytest.mark.parametrize("value", [[0.0], [1.5], [-0.1], "big"])
def test_bad_action_scales_are_refused_by_name(value):
    with pytest.raises(ValueError, match=r"agent\.action_scale"):
        make_config("ddpg-sosp", overrides={"agent.action_scale": value})


def test_an_action_scale_of_the_wrong_length_fails_before_any_file(tmp_path):
    cfg = make_config("ddpg-qp", episodes=1, overrides={**SMALL, "agent.action_scale": [0.5, 0.5]})
    with pytest.raises(ValueError, match=r"agent\.action_scale has 2 entries, the action has 1 components"):
        run(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()


def test_applied_actions_are_stored_up_to_the_actuator_box_in_the_agents_units():
    agent_box = spaces.Box(np.float32(-10.0), np.float32(10.0), (1,), np.float32)

    def scale(a):
        return 2.0 * (a - agent_box.low) / (agent_box.high - agent_box.low) - 1.0

    infos = [{"action": np.array([50.0]), "a_bar": np.array([-30.0])}]
    inside = replay_buffer_action("applied", scale, np.zeros((1, 1), np.float32), infos, limit=10.0)
    assert inside.tolist() == [[5.0]]  # 50 in a box of +-10: five half-widths out, kept
    clipped = replay_buffer_action("applied", scale, np.zeros((1, 1), np.float32), infos)
    assert clipped.tolist() == [[1.0]]  # the agent's own box (no action_scale)
    minus = replay_buffer_action("applied_minus_compensator", scale, np.zeros((1, 1), np.float32), infos, limit=10.0)
    assert minus.tolist() == [[8.0]]
    far = [{"action": np.array([500.0]), "a_bar": np.array([0.0])}]
    assert replay_buffer_action("applied", scale, np.zeros((1, 1), np.float32), far, limit=10.0).tolist() == [[10.0]]


def test_the_trainers_agent_proposes_in_the_narrowed_box_and_clips_replay_at_the_actuator_box(tmp_path):
    cfg = make_config("ddpg-sosp", seed=0, episodes=1, overrides={**SMALL, "agent.action_scale": [0.5]})
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    env_high = trainer.env.action_space.high
    np.testing.assert_allclose(trainer.agent.action_space.high, 0.5 * env_high, rtol=1e-6)
    assert trainer.agent.replay_limit.tolist() == [2.0]
    default = runner_mod.Trainer(make_config("ddpg-sosp", seed=0, episodes=1, overrides=SMALL), tmp_path / "d")
    assert default.agent.action_space.high.tolist() == env_high.tolist()
    assert default.agent.replay_limit == 1.0
