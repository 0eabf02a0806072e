"""Safe excitation (sosrl.excitation): the schedule, the edge action's known answers, the layer's substitution,
the episodes it runs in through make_safe_env and the runner, and what the agent stores from it."""

from __future__ import annotations

import numpy as np
import pytest

import sosrl
from sosrl.agents import make_agent
from sosrl.excitation import ExcitationSchedule, edge_action
from sosrl.experiments.config import make_config
from sosrl.experiments.runner import run
from sosrl.io import read_csv
from sosrl.safe_vec_env import make_safe_vec_env
from sosrl.systems import make_system

STEPS = 6
EXCITE = {"env.episode_steps": STEPS, "barrier.excite_every": 2, "barrier.excite_until": 4}


class _PlaneFilter:
    """A filter stand-in whose set is the half-plane `sign * theta <= 0.5` of the pendulum."""

    def __init__(self, sign: float):
        self.system = make_system("pendulum")
        self.sign = sign

    def barrier_value(self, x, wrapped=False):
        return 0.5 - self.sign * float(x[0])


def _drive(env, seed: int) -> list[dict]:
    env.reset(seed=seed)
    infos = []
    for _ in range(STEPS):
        *_, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_schedule_episodes_and_defaults():
    assert [e for e in range(1, 12) if ExcitationSchedule(2, 9).active(e)] == [2, 4, 6, 8]
    assert not any(ExcitationSchedule(0, 50).active(e) for e in range(1, 60))
    half = ExcitationSchedule.from_options({"excite_every": 5}, episodes=100)
    assert (half.every, half.until) == (5, 50)
    assert not ExcitationSchedule.from_options({}, episodes=100).enabled


def test_schedule_refuses_bad_values():
    with pytest.raises(ValueError, match=r"barrier\.excite_every must be an integer >= 0, got -1"):
        ExcitationSchedule(-1, 3)
    with pytest.raises(ValueError, match=r"needs barrier\.excite_until with make_safe_env"):
        ExcitationSchedule.from_options({"excite_every": 1}, None, "make_safe_env")


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_edge_action_pushes_towards_the_plane(sign):
    flt = _PlaneFilter(sign)
    # theta = 0.1 with no rate: the nominal successor nearest to the plane is the one of the largest torque
    # towards it
    a = edge_action(flt, np.array([0.1 * sign, 0.0]))
    expected = flt.system.action_high if sign > 0 else flt.system.action_low
    assert a.tolist() == np.asarray(expected, float).tolist()


def test_layer_substitutes_the_excitation_action():
    env = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": STEPS})
    push = np.array([0.75])
    env.layer.excitation = lambda s: push
    infos = _drive(env, 0)
    assert all(i["excited"] for i in infos)
    assert all(np.array_equal(i["a_nom"], push) for i in infos)
    assert all(np.allclose(i["a_rl"] + i["a_bar"], push, rtol=0, atol=1e-12) for i in infos)
    assert all(r.excited for r in env.records)


def test_make_safe_env_excites_on_its_schedule():
    env = sosrl.make_safe_env("pendulum", filter="sos", **EXCITE)
    excited = []
    for ep in range(1, 6):
        excited.append(all(i["excited"] for i in _drive(env, ep)))
        env.end_episode()
    assert excited == [False, True, False, True, False]
    assert [r.get("excited_steps") for r in env.episode_rows] == [None, STEPS, None, STEPS, None]


def test_excitation_needs_a_filter_and_one_env():
    with pytest.raises(ValueError, match=r"barrier\.excite_every needs a filter"):
        sosrl.make_safe_env("pendulum", filter="none", **EXCITE)
    with pytest.raises(ValueError, match="not available in make_safe_vec_env"):
        make_safe_vec_env("pendulum", 2, filter="sos", **EXCITE)


def test_agent_stores_the_applied_action_and_no_proposal_on_excited_steps():
    env = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": 40})
    cfg = make_config("ddpg-qp", overrides={"agent.learning_starts": 100, "agent.replay_proposal": True})
    agent = make_agent(cfg.agent, env, seed=0)
    hi = float(env.system.action_high[0])
    env.layer.excitation = lambda s: np.array([hi])  # the largest torque: the filter corrects some steps
    agent.learn(total_timesteps=39)  # within the episode: its records are the layer's
    recs = env.records
    assert any(r.intervened for r in recs)  # a proposal would have been replayed on these without excitation
    buf = agent.replay_buffer
    assert buf.pos == len(recs)
    stored = buf.actions[: buf.pos, 0, 0]
    want = [float(agent.policy.scale_action(np.array([r.action - r.a_bar], np.float32))[0, 0]) for r in recs]
    assert np.allclose(stored, np.clip(want, -1, 1), rtol=0, atol=1e-6)


def test_runner_records_excited_episodes(tmp_path):
    cfg = make_config("ddpg-sosp", seed=0, episodes=4, overrides={**EXCITE, "save_steps": True})
    run(cfg, tmp_path / "run", progress=False)
    rows = read_csv(tmp_path / "run" / "episodes.csv")
    assert [r["excited_steps"] for r in rows] == ["", str(STEPS), "", str(STEPS)]
