"""Bad input is refused before any work starts: exit 2, one line naming the key, nothing written."""

import pytest

from sosrl.cli import main


@pytest.mark.parametrize(
    "argv, names",
    [
        (["train", "--algo", "ddpg", "--episodes", "0"], "episodes"),
        (["train", "--algo", "ddpg", "--episodes", "-4"], "episodes"),
        (["train", "--algo", "ddpg-qp", "--set", "model.k_delta=0"], "model.k_delta"),
        (["train", "--algo", "ddpg-qp", "--set", "model.no_such_key=1"], "model.no_such_key"),
        (["train", "--algo", "ddpg-qp", "--set", "agent.batch_size=abc"], "agent.batch_size"),
        (["train", "--algo", "ddpg-qp", "--set", "env.theta0_bound=-1"], "env.theta0_bound"),
        (["train", "--algo", "ddpg-qp", "--config", "/no/such/file.yaml"], "/no/such/file.yaml"),
        (
            [
                "train",
                "--algo",
                "ddpg-sosp",
                "--set",
                "barrier.resynthesize=false",
                "--set",
                "filter.barrier=paper-ellipse",
            ],
            "start box",
        ),
        (["train", "--algo", "ddpg-sosp", "--set", "barrier.degree=0"], "barrier.degree"),
        (["barrier", "--degree", "0"], "degree"),
        (["barrier", "--bound", "-1"], "--bound"),
        (["reproduce", "--seeds", "0"], "--seeds"),
    ],
)
def test_bad_input_is_named_and_changes_nothing(tmp_path, capsys, argv, names):
    out = tmp_path / "out"
    code = main([*argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert names in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_unknown_algorithm_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--algo", "ppo", "--out", "x"])
    assert exc.value.code == 2 and "ppo" in capsys.readouterr().err
