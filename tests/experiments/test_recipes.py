"""Learning recipes and their options: the `paper` recipe is today's behaviour, strict keys, shaped training
reward with unshaped reported returns, replay-buffer actions, noise schedules, compensator rules, observations."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from test_training import SMALL, _values, interrupt_after

from sosrl.agents import DecayingNoise, make_noise
from sosrl.cli import build_parser, main
from sosrl.commands.reproduce import settings_from_args
from sosrl.compensator import Compensator, limit_opposing
from sosrl.experiments import config as config_mod
from sosrl.experiments import runner as runner_mod
from sosrl.experiments.config import ALGOS, DEFAULT_RECIPE, RECIPES, make_config
from sosrl.experiments.reproduce import Reproduction, prepare_folder
from sosrl.experiments.runner import run
from sosrl.io import read_csv
from sosrl.systems import PendulumSystem

DATA = Path(__file__).parents[1] / "data"
#: the frozen runs were written on another machine: float32 networks and BLAS kernels round differently on other CPUs
#: (OpenBLAS's Sandybridge kernels with torch's default CPU capability move these values by up to 1e-5 relative over
#: two episodes), so values agree at this relative tolerance; bit-identity is a same-machine test
#: (test_training.test_same_seed_gives_identical_results)
REL = 1e-3
#: safety decisions are exact; an intervention is a decision at a margin, which rounding may flip on a step or two
SAFETY_COUNTS = ("unsafe_steps", "uncertified_steps", "episode", "gp_points")
INTERVENTION_SLACK = 2
FLOAT32 = 1e-5  # the replay buffer stores float32


# -- the paper's recipe is today's behaviour ---------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_paper_recipe_reproduces_the_frozen_runs(tmp_path, algo):
    """Two episodes of each algorithm against episodes.csv written before the recipe options existed."""
    frozen = json.loads((DATA / "paper_recipe_seed0.json").read_text())["runs"][algo]
    cfg = make_config(algo, seed=0, episodes=2, recipe="paper")
    run(cfg, tmp_path / algo, progress=False)
    rows = read_csv(tmp_path / algo / "episodes.csv")
    steps = read_csv(tmp_path / algo / "steps.csv")
    assert len(rows) == len(frozen) == 2
    for got, want in zip(rows, frozen):
        # a step from outside the certified set is recovering, never certified (sosrl.filters.base): the frozen
        # runs, written before, counted those whose condition was proved (status "recovering") as certified
        proved_recovering = sum(
            r["status"] == "recovering" for r in steps if int(float(r["episode"])) == int(float(got["episode"]))
        )
        for key, value in want.items():
            if value is None:
                assert got[key] == "", key
            elif key == "uncertified_steps":  # a safety count, exact, less the proofs from outside the set
                assert float(got[key]) - proved_recovering == value, key
            elif key in SAFETY_COUNTS:
                assert float(got[key]) == value, key
            elif key == "intervention_steps":
                assert abs(float(got[key]) - value) <= INTERVENTION_SLACK, key
            else:
                assert float(got[key]) == pytest.approx(value, rel=REL, abs=1e-9), key
    assert yaml.safe_load((tmp_path / algo / "config.yaml").read_text())["recipe"] == "paper"
    assert json.loads((tmp_path / algo / "run.json").read_text())["recipe"] == "paper"


def test_paper_recipe_is_the_papers_ddpg():
    a = make_config("ddpg-sosp", recipe="paper").agent
    assert (a.kind, a.actor_layers, a.actor_lr, a.critic_lr, a.tau, a.batch_size) == (
        "ddpg",
        (400, 300),
        1e-4,
        1e-3,
        0.001,
        64,
    )
    assert (a.noise_kind, a.noise_sigma, a.noise_decay_steps, a.replay_action, a.intervention_penalty) == (
        "ou",
        0.3,
        0,
        "agent",
        0.0,
    )
    assert (a.train_freq, a.gradient_steps, a.observation, a.observation_scale) == (1, 1, "env", ())
    c = make_config("ddpg-sosp", recipe="paper").compensator
    assert (c.enabled, c.target, c.opposing) == (True, "total", "allow")
    assert RECIPES["paper"] == {} and DEFAULT_RECIPE in RECIPES


# -- resolution and strictness -----------------------------------------------------------------------------
def test_resolution_order_defaults_recipe_preset_file_overrides(monkeypatch):
    monkeypatch.setitem(
        config_mod.RECIPES,
        "trial",
        {"agent.tau": 0.01, "agent.noise_sigma": 0.2, "compensator.enabled": True, "agent.kind": "td3"},
    )
    cfg = make_config("ddpg", recipe="trial")
    assert cfg.recipe == "trial" and cfg.agent.tau == 0.01 and cfg.agent.kind == "td3"
    assert not cfg.compensator.enabled  # the algorithm preset wins over the recipe
    assert make_config("ddpg-qp", recipe="trial").compensator.enabled
    cfg = make_config("ddpg", recipe="trial", base={"agent": {"tau": 0.02}})
    assert cfg.agent.tau == 0.02 and cfg.agent.noise_sigma == 0.2
    cfg = make_config("ddpg", recipe="trial", base={"agent": {"tau": 0.02}}, overrides={"agent.tau": 0.03})
    assert cfg.agent.tau == 0.03
    assert make_config("ddpg", recipe="trial").config_hash != make_config("ddpg", recipe="paper").config_hash
    # the same recipe for every algorithm: the agent sections agree
    agents = {make_config(a, recipe="trial").agent for a in ALGOS}
    assert len(agents) == 1


def test_unknown_or_conflicting_recipe_is_named(monkeypatch):
    with pytest.raises(ValueError, match=r"recipe must be one of .*'tuned-by-hand'"):
        make_config("ddpg", recipe="tuned-by-hand")
    monkeypatch.setitem(config_mod.RECIPES, "trial", {})
    with pytest.raises(ValueError, match=r"recipe 'paper' in the configuration differs from the chosen recipe 'trial'"):
        make_config("ddpg", recipe="trial", base={"recipe": "paper"})
    assert make_config("ddpg", recipe="trial", base={"recipe": "trial"}).recipe == "trial"


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"agent.replay_action": "filtered"}, "agent.replay_action"),
        ({"agent.noise_kind": "pink"}, "agent.noise_kind"),
        ({"agent.noise_decay_steps": -1}, "agent.noise_decay_steps"),
        ({"agent.noise_final_sigma": -0.1}, "agent.noise_final_sigma"),
        ({"agent.gradient_steps": 0}, "agent.gradient_steps"),
        ({"agent.train_freq": 0}, "agent.train_freq"),
        ({"agent.intervention_penalty": -1}, "agent.intervention_penalty"),
        ({"agent.observation": "pixels"}, "agent.observation"),
        ({"agent.observation_scale": [1.0, 0.0, 5.0]}, "agent.observation_scale"),
        ({"agent.observation_scale": "big"}, "agent.observation_scale"),
        ({"agent.target_policy_noise": -0.1}, "agent.target_policy_noise"),
        ({"agent.target_noise_clip": -1}, "agent.target_noise_clip"),
        ({"compensator.target": "everything"}, "compensator.target"),
        ({"compensator.opposing": "sometimes"}, "compensator.opposing"),
        ({"compensator.oppose": "zero"}, "compensator.oppose"),
    ],
)
def test_bad_recipe_values_are_named(overrides, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        make_config("ddpg-qp", overrides=overrides)


def test_td3_target_smoothing_noise_is_configurable_and_sb3s_by_default():
    import sosrl
    from sosrl.agents import make_agent

    env = sosrl.make_safe_env("pendulum", filter="none")
    default = make_agent(make_config("ddpg-sosp").agent, env, seed=0)
    assert (default.target_policy_noise, default.target_noise_clip) == (0.2, 0.5)  # SB3's own TD3 values
    small = {"agent.target_policy_noise": 0.003, "agent.target_noise_clip": 0.0075}
    agent = make_agent(make_config("ddpg-sosp", overrides=small).agent, env, seed=0)
    assert (agent.target_policy_noise, agent.target_noise_clip) == (0.003, 0.0075)


def test_observation_scale_of_the_wrong_length_fails_before_any_file(tmp_path):
    cfg = make_config("ddpg-qp", episodes=1, overrides={**SMALL, "agent.observation_scale": [1.0, 5.0]})
    with pytest.raises(ValueError, match=r"agent.observation_scale has 2 entries, the 'env' observation has 3"):
        run(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()


# -- the training reward is shaped, every reported return is not -------------------------------------------
def test_intervention_penalty_shapes_the_training_reward_only(tmp_path):
    c = 0.5
    cfg = make_config("ddpg-qp", seed=0, episodes=2, overrides={**SMALL, "agent.intervention_penalty": c})
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    trainer.out.mkdir(parents=True)
    trainer.train()
    steps = read_csv(tmp_path / "r" / "steps.csv")
    system = PendulumSystem()
    env_reward = np.array(
        [system.reward([float(s["theta"]), float(s["thetadot"])], [float(s["action"])]) for s in steps]
    )
    penalty = c * np.array([float(s["a_cbf"]) ** 2 for s in steps])
    assert penalty.sum() > 1.0  # the filter intervened: the test can tell shaped from unshaped
    buf = trainer.agent.replay_buffer
    n = buf.pos
    np.testing.assert_allclose(buf.rewards[:n, 0], (env_reward - penalty)[:n], rtol=FLOAT32, atol=FLOAT32)
    # episodes.csv reports the environment's reward, not the shaped one
    for k, row in enumerate(trainer.rows):
        ep_steps = slice(40 * k, 40 * (k + 1))
        # the env applies the float32 action, steps.csv records the float64 one: 1e-7 relative covers the rounding
        assert row["return"] == pytest.approx(env_reward[ep_steps].sum(), rel=1e-7)
    shaped = [sum((env_reward - penalty)[40 * k : 40 * (k + 1)]) for k in range(2)]
    assert [r["return"] for r in trainer.rows] != pytest.approx(shaped, rel=1e-6)


def test_replay_buffer_can_store_the_applied_action_minus_the_compensator(tmp_path):
    cfg = make_config(
        "ddpg-qp",
        seed=1,
        episodes=3,
        overrides={
            **SMALL,
            "agent.replay_action": "applied_minus_compensator",
            "compensator.enabled": True,
            "compensator.max_iter": 50,
        },
    )
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    trainer.out.mkdir(parents=True)
    trainer.train()
    steps = read_csv(tmp_path / "r" / "steps.csv")
    a_bar = np.array([float(s["a_bar"]) for s in steps])
    applied = np.array([float(s["action"]) for s in steps])
    assert np.abs(a_bar).max() > 0.1  # the compensator was active (fitted after episode 1)
    buf = trainer.agent.replay_buffer
    n = buf.pos
    expected = np.clip((applied - a_bar) / 15.0, -1.0, 1.0)[:n]
    np.testing.assert_allclose(buf.actions[:n, 0, 0], expected, atol=FLOAT32)


def test_replay_proposal_stores_the_punished_proposal_beside_the_applied_action(tmp_path):
    c = 0.02
    cfg = make_config(
        "ddpg-qp",
        seed=1,
        episodes=2,
        overrides={
            **SMALL,
            "agent.replay_action": "applied_minus_compensator",
            "agent.replay_proposal": True,
            "agent.proposal_penalty": c,
            "compensator.enabled": False,
        },
    )
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    trainer.out.mkdir(parents=True)
    trainer.train()
    steps = read_csv(tmp_path / "r" / "steps.csv")
    intervened = np.array([s["intervened"] in ("1", "True") for s in steps])
    assert 0 < intervened.sum() < len(steps)  # both kinds of step occur: the test can tell them apart
    system = PendulumSystem()
    # the expected buffer, built from steps.csv alone: per step the proposal first (if intervened), then the
    # applied action
    exp_actions, exp_rewards = [], []
    for s, hit in zip(steps, intervened):
        applied, a_cbf = float(s["action"]), float(s["a_cbf"])
        reward = system.reward([float(s["theta"]), float(s["thetadot"])], [applied])
        if hit:
            exp_actions.append(np.clip(float(s["a_rl"]) / 15.0, -1.0, 1.0))
            exp_rewards.append(reward - c * a_cbf**2)
        exp_actions.append(np.clip(applied / 15.0, -1.0, 1.0))
        exp_rewards.append(reward)
    buf = trainer.agent.replay_buffer
    n = buf.pos
    assert n == len(steps) + intervened.sum()
    np.testing.assert_allclose(buf.actions[:n, 0, 0], exp_actions, atol=FLOAT32)
    np.testing.assert_allclose(buf.rewards[:n, 0], exp_rewards, rtol=FLOAT32, atol=FLOAT32)
    # a proposal and its applied twin share the observation and the next observation
    first = np.cumsum(intervened + 1) - (intervened + 1)  # buffer index of each step's first transition
    for i in np.flatnonzero(intervened):
        k = first[i]
        np.testing.assert_array_equal(buf.observations[k], buf.observations[k + 1])
        np.testing.assert_array_equal(buf.next_observations[k], buf.next_observations[k + 1])
    with pytest.raises(ValueError, match=r"replay_proposal.*not agent"):
        make_config("ddpg-qp", overrides={"agent.replay_action": "agent", "agent.replay_proposal": True})
    with pytest.raises(ValueError, match="proposal_penalty"):
        make_config(
            "ddpg-qp",
            overrides={"agent.replay_action": "applied", "agent.replay_proposal": True, "agent.proposal_penalty": -1.0},
        )


# -- exploration noise -------------------------------------------------------------------------------------
def test_decaying_noise_follows_its_linear_schedule():
    np.random.seed(3)
    unit = np.random.normal(0.0, 1.0, size=(6, 1))
    np.random.seed(3)
    noise = DecayingNoise(NormalActionNoise(np.zeros(1), np.ones(1)), sigma=0.4, final_sigma=0.1, decay_steps=3)
    sigmas = [0.4, 0.3, 0.2, 0.1, 0.1, 0.1]
    for k in range(6):
        assert noise.current_sigma == pytest.approx(sigmas[k], abs=1e-12)
        np.testing.assert_allclose(noise(), sigmas[k] * unit[k], atol=1e-12)
    with pytest.raises(ValueError, match="decay_steps"):
        DecayingNoise(NormalActionNoise(np.zeros(1), np.ones(1)), 0.1, 0.0, 0)


def test_make_noise_kinds():
    paper = make_config("ddpg", recipe="paper").agent
    ou = make_noise(paper, 1)
    assert type(ou) is OrnsteinUhlenbeckActionNoise and ou._sigma[0] == 0.3 and ou._theta == 0.15
    gauss = make_config(
        "ddpg", recipe="paper", overrides={"agent.noise_kind": "gaussian", "agent.noise_sigma": 0.2}
    ).agent
    assert type(make_noise(gauss, 1)) is NormalActionNoise
    decay = make_config(
        "ddpg", recipe="paper", overrides={"agent.noise_decay_steps": 100, "agent.noise_final_sigma": 0.05}
    ).agent
    d = make_noise(decay, 1)
    assert isinstance(d, DecayingNoise) and (d.sigma, d.final_sigma, d.decay_steps) == (0.3, 0.05, 100)
    assert make_noise(make_config("ddpg", recipe="paper", overrides={"agent.noise_kind": "none"}).agent, 1) is None


def test_a_decaying_schedule_survives_an_interrupt(tmp_path, monkeypatch):
    over = {
        **SMALL,
        "agent.kind": "td3",
        "agent.noise_kind": "gaussian",
        "agent.noise_sigma": 0.3,
        "agent.noise_decay_steps": 100,
        "agent.replay_action": "applied_minus_compensator",
    }
    cfg = make_config("ddpg-qp", seed=4, episodes=4, overrides=over)
    run(cfg, tmp_path / "full", progress=False)
    interrupt_after(monkeypatch, cfg, tmp_path / "cut", 2)
    run(cfg, tmp_path / "cut", resume=True, progress=False)
    assert _values(read_csv(tmp_path / "cut" / "episodes.csv")) == _values(read_csv(tmp_path / "full" / "episodes.csv"))


# -- the compensator's targets and its rule where it opposes the actor --------------------------------------
def test_limit_opposing_known_answers():
    a_bar, a_rl = np.array([5.0, -2.0, 3.0, 1.0]), np.array([-6.0, -1.0, -1.0, 0.0])
    np.testing.assert_array_equal(limit_opposing(a_bar, a_rl, "allow"), a_bar)
    np.testing.assert_array_equal(limit_opposing(a_bar, a_rl, "zero"), [0.0, -2.0, 0.0, 1.0])
    np.testing.assert_array_equal(limit_opposing(a_bar, a_rl, "clip"), [5.0, -2.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"compensator.opposing"):
        limit_opposing(a_bar, a_rl, "never")


def test_compensator_targets():
    states = np.zeros((3, 2))
    a_bar, a_cbf = np.array([[1.0], [2.0], [0.0]]), np.array([[0.5], [0.0], [-1.0]])
    total = Compensator(2, target="total")
    total.add_episode(states, a_bar, a_cbf)
    np.testing.assert_array_equal(total.Y[:, 0], [1.5, 2.0, -1.0])
    corr = Compensator(2, target="correction")
    corr.add_episode(states, a_bar, a_cbf)
    np.testing.assert_array_equal(corr.Y[:, 0], [0.5, 0.0, -1.0])
    with pytest.raises(ValueError, match=r"compensator.target"):
        Compensator(2, target="mean")


def test_compensator_outputs_zero_once_its_window_holds_no_correction():
    """Corrections that stopped leave no stale output: after a window of zero targets abar_phi is 0."""
    rng = np.random.default_rng(0)
    comp = Compensator(2, target="correction", max_points=200)
    S = rng.uniform(-1, 1, (200, 2))
    comp.add_episode(S, np.zeros((200, 1)), 3.0 * np.ones((200, 1)))
    assert comp.fit()
    assert abs(comp.predict(np.zeros(2))[0] - 3.0) < 1.0  # it learned the corrections
    comp.add_episode(S, np.zeros((200, 1)), np.zeros((200, 1)))  # the window now holds no correction
    assert comp.fit()
    np.testing.assert_array_equal(comp.predict(np.zeros(2)), [0.0])
    assert not comp.fit()  # nothing left to change
    comp.add_episode(S[:50], np.zeros((50, 1)), -2.0 * np.ones((50, 1)))
    assert comp.fit() and comp.predict(S[0])[0] < -0.2  # corrections return, without the old ones


# -- observation features ----------------------------------------------------------------------------------
def test_state_observation_is_the_true_state_over_its_scale(tmp_path):
    cfg = make_config(
        "ddpg-qp",
        seed=0,
        episodes=1,
        overrides={**SMALL, "agent.observation": "state", "agent.observation_scale": [1.0, 5.0]},
    )
    trainer = runner_mod.Trainer(cfg, tmp_path / "r", progress=False)
    obs = trainer.vec.reset()
    np.testing.assert_allclose(obs[0], trainer.env.state / [1.0, 5.0], atol=1e-6)
    obs, *_ = trainer.vec.step(np.array([[3.0]], dtype=np.float32))
    np.testing.assert_allclose(obs[0], trainer.env.state / [1.0, 5.0], atol=1e-6)
    assert trainer.agent.observation_space.shape == (2,)
    scaled = make_config("ddpg-qp", overrides={**SMALL, "agent.observation_scale": [1.0, 1.0, 5.0]})
    trainer = runner_mod.Trainer(scaled, tmp_path / "s", progress=False)
    obs = trainer.vec.reset()[0]
    th, w = trainer.env.state
    np.testing.assert_allclose(obs, [np.cos(th), np.sin(th), w / 5.0], atol=1e-6)


# -- command line and reproductions ------------------------------------------------------------------------
def test_recipe_on_the_command_line(tmp_path, capsys, monkeypatch):
    assert (
        main(["train", "--algo", "ddpg", "--out", str(tmp_path / "x"), "--recipe", "paper", "--set", "agent.bogus=1"])
        == 2
    )
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["train", "--algo", "ddpg", "--out", "x", "--recipe", "nonesuch"])
    assert exc.value.code == 2 and "nonesuch" in capsys.readouterr().err
    args = build_parser().parse_args(["reproduce", "--out", "q", "--recipe", "paper"])
    assert settings_from_args(args).recipe == "paper"
    assert settings_from_args(build_parser().parse_args(["reproduce", "--out", "q"])).recipe == DEFAULT_RECIPE


def test_a_reproduction_of_another_recipe_is_refused(tmp_path, monkeypatch):
    monkeypatch.setitem(config_mod.RECIPES, "trial", {"agent.tau": 0.01})
    root = tmp_path / "repro"
    root.mkdir()
    first = Reproduction(("ddpg",), (0,), 2, recipe="paper")
    (root / "reproduction.json").write_text(json.dumps(first.to_json()))
    with pytest.raises(FileExistsError, match=r"recipe: 'paper' there, 'trial' now"):
        prepare_folder(root, Reproduction(("ddpg",), (0,), 2, recipe="trial"))
    assert prepare_folder(root, Reproduction(("ddpg-qp",), (1,), 2, recipe="paper")).seeds == (0, 1)
    assert Reproduction(("ddpg",), (0,), 2, recipe="trial").config("ddpg", 0).agent.tau == 0.01
    with pytest.raises(ValueError, match="unknown recipe 'nonesuch'"):
        Reproduction(recipe="nonesuch")


def test_every_ablation_candidate_is_a_valid_configuration(monkeypatch):
    path = Path(__file__).parents[2] / "benchmarks" / "ablation.py"
    spec = importlib.util.spec_from_file_location("ablation", path)
    ablation = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "ablation", ablation)  # dataclasses look their module up
    spec.loader.exec_module(ablation)
    required = {
        "paper",
        "base",
        "replay-agent",
        "replay-applied",
        "no-compensator",
        "comp-correction",
        "comp-no-oppose",
        "penalty-0.01",
        "ddpg",
        "sac",
        "grad-2",
        "obs-state",
        "noise-constant",
        "noise-ou",
    }
    assert required <= set(ablation.CANDIDATES)
    for cand in ablation.CANDIDATES.values():
        for algo in ALGOS:
            make_config(algo, overrides=cand.overrides, recipe=cand.recipe)  # raises on a bad key or value
    assert ablation._ranges([1, 2, 3, 7, 9, 10]) == "1-3 7 9-10" and ablation._ranges([]) == "none"
