"""Strict configuration: unknown keys, wrong types and out-of-range values are named errors."""

import pytest

from sosrl.cli import main
from sosrl.experiments.config import make_config, parse_overrides
from sosrl.systems import PendulumSystem


def test_presets():
    assert make_config("ddpg").filter["kind"] == "none" and not make_config("ddpg").compensator.enabled
    qp = make_config("ddpg-qp", recipe="paper")
    assert qp.filter["kind"] == "qp" and qp.model.k_delta == 1.5 and qp.compensator.enabled
    assert make_config("ddpg-qp", overrides={"filter.gamma_b": 0.3}).filter == {
        "kind": "qp",
        "certify_k_delta": 2.0,
        "gamma_b": 0.3,
    }


def test_paper_hyperparameters_are_the_paper_recipe():
    a = make_config("ddpg", recipe="paper").agent
    assert (a.actor_layers, a.critic_layers, a.actor_lr, a.critic_lr, a.tau, a.gamma, a.batch_size) == (
        (400, 300),
        (400, 300),
        1e-4,
        1e-3,
        0.001,
        0.99,
        64,
    )
    assert (a.noise_sigma, a.noise_theta, a.noise_dt, a.replay_action) == (0.3, 0.15, 0.01, "agent")
    e = make_config("ddpg").env
    assert (e.max_torque, e.max_speed, e.dt, e.nominal_mass, e.nominal_length) == (15.0, 60.0, 0.05, 1.4, 1.4)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"model.k_deltaa": 1}, "model.k_deltaa"),
        ({"nosuch.key": 1}, "nosuch"),
        ({"model.k_delta": 0}, "model.k_delta"),
        ({"model.k_delta": "big"}, "model.k_delta"),
        ({"agent.kind": "ppo"}, "agent.kind"),
        ({"agent.batch_size": 2.5}, "agent.batch_size"),
        ({"env.theta0_bound": 1.5}, "theta0_bound"),
        ({"env.max_torque": -1}, "max_torque"),
        ({"filter.no_such_option": 1}, "filter.no_such_option"),
        ({"barrier.colour": 1}, "barrier.colour"),
        ({"barrier.regions": 2}, "barrier.regions"),
        ({"barrier.wall_gamma": 0}, "barrier.wall_gamma"),
        ({"barrier.wall_gamma": "one"}, "barrier.wall_gamma"),
        ({"barrier.recertify_first": "sometimes"}, "barrier.recertify_first"),
        ({"barrier.bound_headroom": -0.1}, "barrier.bound_headroom must be a number in"),
        ({"barrier.bound_headroom": True}, "barrier.bound_headroom must be a number, got True"),
        ({"barrier.method": "lmi"}, "barrier.method must be 'sos' or 'planes', got 'lmi'"),
        ({"barrier.lqr_r": [0.3, 0]}, "barrier.lqr_r must be a list of positive LQR weights"),
        ({"barrier.box_scales": [0.5, 0.9]}, "barrier.box_scales must be a list of fractions"),
        ({"barrier.excite_every": -1}, "barrier.excite_every must be an integer >= 0, got -1"),
        ({"barrier.excite_every": 1.5}, "barrier.excite_every must be an integer"),
        ({"barrier.excite_until": -2}, "barrier.excite_until must be an integer >= 0, got -2"),
        ({"barrier.tube_at": [0, 40]}, "barrier.tube_at must be a list of episodes >= 1"),
        ({"barrier.tube_directions": 5}, "barrier.tube_directions must be an integer >= 10, got 5"),
        ({"barrier.tube_headroom": -1}, "barrier.tube_headroom must be a number in"),
        ({"barrier.tube_regrow": "yes"}, "barrier.tube_regrow must be true or false"),
        ({"barrier.tube_keep": -1}, "barrier.tube_keep must be an integer >= 0"),
        ({"barrier.tube_keep": True}, "barrier.tube_keep must be an integer"),
        ({"filter.slack_penalty": "abc"}, "filter.slack_penalty must be a number, got 'abc'"),
        ({"filter.gamma_b": [0.5]}, "filter.gamma_b must be a number"),
        ({"compensator.enabled": "yes"}, "compensator.enabled"),
    ],
)
def test_bad_values_are_named(overrides, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        make_config("ddpg-qp", overrides=overrides)


@pytest.mark.parametrize("episodes", [0, -3])
def test_bad_episode_count(episodes):
    with pytest.raises(ValueError, match="episodes"):
        make_config("ddpg", episodes=episodes)


def test_unknown_algorithm():
    with pytest.raises(ValueError, match="algo"):
        make_config("ppo-cbf")


def test_overrides_are_parsed_not_evaluated():
    assert parse_overrides(["a.b=2", "c=[1, 2]", "d=true", "e=__import__('os')"]) == {
        "a.b": 2,
        "c": [1, 2],
        "d": True,
        "e": "__import__('os')",
    }
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["novalue"])


def test_cli_reports_bad_input_in_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["train", "--algo", "ddpg", "--out", str(out), "--set", "model.k_delta=-1"])
    err = capsys.readouterr().err
    assert code == 2 and "model.k_delta" in err and "Traceback" not in err
    assert not out.exists()


def test_config_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("model:\n  k_delta: 2.5\nagent:\n  tau: 0.01\n")
    from sosrl.experiments.config import load_config_file

    cfg = make_config("ddpg-qp", base=load_config_file(p), overrides={"agent.tau": 0.02})
    assert cfg.model.k_delta == 2.5 and cfg.agent.tau == 0.02
    p.write_text("model:\n  k_dleta: 2.5\n")
    with pytest.raises(ValueError, match="k_dleta"):
        make_config("ddpg-qp", base=load_config_file(p))


def test_sosp_defaults_to_the_switched_barrier():
    b = make_config("ddpg-sosp").barrier
    assert (b["regions"], b["wall_gamma"], b["warm_start"]) == (3, 1.0, None)
    # None: the system's own warm start
    assert PendulumSystem().warm_start_barrier == "pendulum-warm-switched"


def test_system_option_sets_the_env_id_and_refuses_a_contradiction():
    from sosrl.experiments.config import with_system

    assert with_system({"seed": 1}, None) == {"seed": 1}
    assert with_system({}, "pendulum") == {}  # the default system: reproductions keep their identity
    assert with_system({}, "sosrl/SafePendulum-v0") == {}
    with pytest.raises(ValueError, match="unknown system 'nope'"):
        with_system({}, "nope")
    with pytest.raises(ValueError, match="name different systems"):
        with_system({"env_id": "sosrl/SafeCartPole-v0"}, "pendulum")
    with pytest.raises(ValueError, match="unknown system 'sosrl/Other-v0'"):
        with_system({"env_id": "sosrl/Other-v0"}, "pendulum")


def test_numbers_read_as_yaml_1_2_in_overrides_and_files(tmp_path):
    """`--set filter.slack_penalty=2.36e13` is a number (YAML 1.1 reads an exponent without a sign as a string)."""
    from sosrl.experiments.config import load_config_file, parse_overrides

    assert parse_overrides(["filter.slack_penalty=2.36e13", "model.k_delta=1e0", "a=-3e-2", "b=1.5", "c=abc"]) == {
        "filter.slack_penalty": 2.36e13,
        "model.k_delta": 1.0,
        "a": -0.03,
        "b": 1.5,
        "c": "abc",
    }
    (tmp_path / "c.yaml").write_text("filter:\n  slack_penalty: 1e6\n")
    assert load_config_file(tmp_path / "c.yaml") == {"filter": {"slack_penalty": 1e6}}
    cfg = make_config("ddpg-qp", overrides=parse_overrides(["filter.slack_penalty=2.36e13"]))
    assert cfg.filter["slack_penalty"] == 2.36e13


def test_a_config_or_grid_file_that_cannot_be_read_is_named(tmp_path):
    """A config file and a grid file are read by one reader: a missing file, a folder and bad YAML each raise a
    ValueError naming the kind of file and its path."""
    import re

    from sosrl.config.text import load_config_file
    from sosrl.experiments.sweep_grid import load_grid

    missing, folder, bad = tmp_path / "none.yaml", tmp_path / "folder", tmp_path / "bad.yaml"
    folder.mkdir()
    bad.write_text("a: [1, 2\n")
    for load, what in ((load_config_file, "config file"), (load_grid, "grid file")):
        with pytest.raises(ValueError, match=re.escape(f"{what} {missing} does not exist")):
            load(missing)
        with pytest.raises(ValueError, match=re.escape(f"{what} {folder} is not a file")):
            load(folder)
        with pytest.raises(ValueError, match=re.escape(f"{what} {bad} is not valid YAML")):
            load(bad)
