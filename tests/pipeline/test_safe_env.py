"""make_safe_env / SafeEnv: construction as the runner's, strict options, the between-episode update shared
with the runner, reset to a given state, public model accessors."""

from __future__ import annotations

import numpy as np
import pytest

import sosrl
from sosrl.experiments.config import make_config
from sosrl.experiments.results import action_columns
from sosrl.experiments.runner import EpisodeUpdate, run
from sosrl.filters import FILTERS
from sosrl.io import read_csv
from sosrl.layer import SafetyLayer
from sosrl.safe_env import SafeEnv

STEPS = 30
SHORT = {"env.episode_steps": STEPS}
EXACT = 1e-12  # same code path, same inputs: equal up to float formatting of the CSV


def drive(env: SafeEnv, actions, seed: int = 0):
    """One episode with the given actions; returns the infos."""
    env.reset(seed=seed)
    infos = []
    for a in actions:
        _, _, terminated, truncated, info = env.step(np.asarray(a, np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_exported_from_the_package_and_builds_the_configured_filter():
    env = sosrl.make_safe_env("pendulum", filter="qp", **SHORT)
    assert isinstance(env, SafeEnv) and isinstance(env.layer, SafetyLayer)
    assert env.layer.unwrapped.spec.id == "sosrl/SafePendulum-v0"
    assert type(env.safety_filter) is FILTERS["qp"]
    assert env.config.model.k_delta == 1.5  # the ddpg-qp preset (Cheng et al.'s k_d)
    assert env.compensator is not None and env.barrier_manager is None  # the default recipe's compensator
    none = sosrl.make_safe_env("sosrl/SafePendulum-v0", filter="none")
    assert type(none.safety_filter) is FILTERS["none"] and none.compensator is None
    assert none.config.env_id == "sosrl/SafePendulum-v0"


def test_sos_filter_gets_the_runners_barrier_resynthesis():
    env = sosrl.make_safe_env("pendulum", filter="sos", **SHORT)
    assert type(env.safety_filter) is FILTERS["sos"]
    assert env.barrier_manager is not None
    assert env.config.barrier["resynthesize"] is True


def test_options_are_run_config_keys_applied_and_checked():
    env = sosrl.make_safe_env("pendulum", filter="qp", seed=3, **{"model.k_delta": 3.0, "env.episode_steps": 7})
    assert (env.model.k_delta, env.system.episode_steps, env.config.seed) == (3.0, 7, 3)
    with pytest.raises(ValueError, match=r"model\.k_deltaa"):
        sosrl.make_safe_env("pendulum", filter="qp", **{"model.k_deltaa": 3.0})
    with pytest.raises(ValueError, match="k_delta"):
        sosrl.make_safe_env("pendulum", filter="qp", **{"model.k_delta": -1.0})
    with pytest.raises(ValueError, match="filter must be one of sos, qp, none; got 'cbf'"):
        sosrl.make_safe_env("pendulum", filter="cbf")
    with pytest.raises(ValueError, match="filter="):
        sosrl.make_safe_env("pendulum", filter="qp", **{"filter.kind": "sos"})
    with pytest.raises((ValueError, KeyError), match="no-such-system"):
        sosrl.make_safe_env("no-such-system", filter="none")


def test_end_episode_runs_after_the_episode_and_reset_never_runs_it():
    env = sosrl.make_safe_env("pendulum", filter="qp", **SHORT)
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    with pytest.raises(RuntimeError, match="while an episode is running"):
        env.end_episode()
    assert len(env.records) == 1  # refused: nothing changed
    drive(env, np.zeros((STEPS, 1)))  # the reset cuts the first episode: it is closed, not yet updated
    env.reset(seed=1)
    assert (len(env.model.data), env.model.n_refits, env.updates) == (0, 0, [])  # reset refit nothing
    update = env.end_episode()  # both closed episodes (the cut one and the full one)
    assert isinstance(update, EpisodeUpdate)
    assert [u.steps for u in env.updates] == [1, STEPS] and [u.episode for u in env.updates] == [1, 2]
    assert update.gp_points == len(env.model.data) == 1 + STEPS
    # one transition is below model.min_points (20): the first update keeps the prior, the second fits the GP
    assert [u.model_refit for u in env.updates] == [False, True]
    assert env.model.n_refits == 1 and env.model.source == "gp"
    assert update.compensator_refit and update.barrier is None and update.certified_area is None
    assert env.end_episode() is None  # nothing closed since
    # closed before the reset: the following reset does not hand the same episode over again
    drive(env, np.zeros((STEPS, 1)), seed=2)
    assert env.end_episode().episode == 3
    env.reset(seed=3)
    assert env.end_episode() is None and len(env.updates) == 3


def test_the_runner_and_end_episode_share_one_update(tmp_path):
    """Replaying a runner's agent actions from its start states through SafeEnv gives its episode rows."""
    over = {**SHORT, "env.episode_steps": STEPS}
    cfg = make_config("ddpg-qp", seed=2, episodes=2, overrides=over)
    run(cfg, tmp_path / "r", progress=False)
    steps, rows = read_csv(tmp_path / "r" / "steps.csv"), read_csv(tmp_path / "r" / "episodes.csv")
    env = sosrl.make_safe_env("pendulum", filter="qp", seed=2, **over)
    a_cols = action_columns(env.system, "a_rl")
    for ep in (1, 2):
        mine = [r for r in steps if int(r["episode"]) == ep]
        start = [float(mine[0][n]) for n in env.system.state_names]
        env.reset(options={"state": start})
        for r in mine:
            env.step(np.array([float(r[c]) for c in a_cols], np.float32))
        env.end_episode()
    compared = 0
    for theirs, ours in zip(rows, env.episode_rows, strict=True):
        for key, value in ours.items():
            if key.endswith("_s") or "time" in key:
                continue
            assert float(theirs[key]) == pytest.approx(float(value), rel=EXACT, abs=EXACT), key
            compared += 1
    assert compared >= 2 * 15
    assert [float(r["gp_points"]) for r in rows] == [u.gp_points for u in env.updates] == [STEPS, 2 * STEPS]
    assert [float(r["model_margin"]) for r in rows] == [u.model_margin for u in env.updates]


def test_reset_to_a_given_state_validates_first():
    env = sosrl.make_safe_env("pendulum", filter="qp", **SHORT)
    _, info = env.reset(seed=0, options={"state": [0.3, -0.2]})
    np.testing.assert_array_equal(info["state"], [0.3, -0.2])
    np.testing.assert_array_equal(env.unwrapped.state, [0.3, -0.2])
    env.step(np.zeros(1, np.float32))
    for bad, match in (([0.1], "2 finite numbers"), ([0.1, np.nan], "finite numbers"), (["x", 0.0], "finite numbers")):
        with pytest.raises(ValueError, match=match):
            env.reset(options={"state": bad})
    with pytest.raises(ValueError, match=r"unknown key.*'start'"):
        env.reset(options={"start": [0.0, 0.0]})
    assert len(env.records) == 1 and env.layer.finished == []  # the refused resets changed nothing


def test_model_accessors_are_public():
    env = sosrl.make_safe_env("pendulum", filter="qp", **SHORT)
    s = np.array([0.2, 0.1])
    iv = env.model.interval(s)
    assert iv.source == "prior" and iv.halfwidth > 0
    step = env.model.step_model(s)
    c, B = env.system.nominal_affine(s)
    np.testing.assert_allclose(step.c, c + env.model.e * iv.mean0, rtol=EXACT, atol=EXACT)
    np.testing.assert_allclose(step.B, B + np.outer(env.model.e, iv.mean1), rtol=EXACT, atol=EXACT)
    assert (step.w_lo, step.w_hi) == (-iv.halfwidth, iv.halfwidth)
    assert env.model.gps == [env.model.gp] and not env.model.gp.is_fitted
    drive(env, np.zeros((STEPS, 1)))
    env.end_episode()
    assert env.model.gp.is_fitted and env.model.interval(s).source == "gp"


def test_same_seed_same_steps_apart_from_the_filters_wall_time():
    """The determinism gymnasium's check_env asks of a seeded reset and step; only `filter_time_ms` (a wall
    clock measurement) differs, which is why check_env is run on the unwrapped envs (tests/systems/test_envs.py)."""
    from gymnasium.utils.env_checker import data_equivalence

    env = sosrl.make_safe_env("pendulum", filter="qp", **SHORT)
    action = np.array([7.5], np.float32)
    infos = []
    for _ in range(2):
        obs, _ = env.reset(seed=5)
        infos.append((obs, *env.step(action)))
    (obs0, o0, r0, *_, i0), (obs1, o1, r1, *_, i1) = infos
    assert data_equivalence((obs0, o0, r0), (obs1, o1, r1))
    assert [k for k in i0 if not data_equivalence(i0[k], i1[k])] in ([], ["filter_time_ms"])
    assert i0["intervened"] == i1["intervened"] and i0["action"] == pytest.approx(i1["action"], abs=EXACT)


def test_reward_scale_scales_the_training_reward_and_keeps_the_environments():
    plain = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": 3})
    scaled = sosrl.make_safe_env("pendulum", filter="qp", **{"env.episode_steps": 3, "agent.reward_scale": 0.01})
    plain.reset(seed=1)
    scaled.reset(seed=1)
    for _ in range(3):
        _, r_plain, _, _, i_plain = plain.step(np.array([0.3], np.float32))
        _, r_scaled, _, _, i_scaled = scaled.step(np.array([0.3], np.float32))
        assert r_plain < 0 and r_scaled == pytest.approx(0.01 * r_plain, rel=1e-12)
        assert i_scaled["env_reward"] == i_plain["env_reward"] == pytest.approx(r_plain, rel=1e-12)
    assert [r.reward for r in scaled.records] == pytest.approx([r.reward for r in plain.records], rel=1e-12)
    with pytest.raises(ValueError, match=r"agent\.reward_scale"):
        sosrl.make_safe_env("pendulum", filter="qp", **{"agent.reward_scale": 0.0})
