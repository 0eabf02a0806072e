"""`--tensorboard`: per-episode scalars in event files equal episodes.csv, once per episode, also when resumed."""

from __future__ import annotations

import sys

import pytest
from support import SMALL_RUN

from sosrl.cli import main
from sosrl.commands.reproduce import reproduce
from sosrl.experiments import runner as runner_mod
from sosrl.experiments.config import make_config
from sosrl.experiments.episode_logger import EPISODE_SCALARS, TensorBoardLogger
from sosrl.experiments.reproduce import Reproduction
from sosrl.experiments.runner import run
from sosrl.extras import MissingExtraError
from sosrl.io import read_csv

SMALL = SMALL_RUN
SMALL_ARGS = [a for k, v in SMALL.items() for a in ("--set", f"{k}={v}".replace(" ", ""))]
FLOAT32 = 1e-6  # event files store scalars as 32-bit floats
STEPS = 40  # env.episode_steps above: the x-axis is environment steps


def scalars(log_dir) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def assert_matches_csv(logged: dict, rows: list[dict]) -> None:
    for name, column in EPISODE_SCALARS.items():
        if column == "certified_area":
            assert name not in logged  # the QP run re-synthesizes no barrier
            continue
        assert [s for s, _ in logged[name]] == [STEPS * (i + 1) for i in range(len(rows))], name
        assert [v for _, v in logged[name]] == pytest.approx(
            [float(r[column]) for r in rows], rel=FLOAT32, abs=FLOAT32
        ), name


def test_train_writes_the_episode_scalars_and_sb3s_own(tmp_path):
    pytest.importorskip("tensorboard")
    out, tb = tmp_path / "run", tmp_path / "tb"
    assert (
        main(
            [
                "train",
                "--algo",
                "ddpg-qp",
                "--seed",
                "2",
                "--episodes",
                "3",
                "--out",
                str(out),
                "--tensorboard",
                str(tb),
                "--no-progress",
                *SMALL_ARGS,
            ]
        )
        == 0
    )
    logged = scalars(tb)
    assert_matches_csv(logged, read_csv(out / "episodes.csv"))
    assert "train/critic_loss" in logged  # the agent's SB3 logger writes to the same files
    assert sum(float(r["intervention_steps"]) for r in read_csv(out / "episodes.csv")) == pytest.approx(
        sum(v for _, v in logged["safety/intervention_steps"])
    )


def test_a_resumed_run_logs_each_episode_once(tmp_path, monkeypatch):
    pytest.importorskip("tensorboard")
    cfg = make_config("ddpg-qp", seed=4, episodes=4, overrides=SMALL)
    out, tb = tmp_path / "run", tmp_path / "tb"
    original = runner_mod.Trainer.end_episode

    def interrupting(self, recs):  # Ctrl-C while episode 3 is closed: it is lost, and must not be logged
        if len(self.rows) == 2:
            raise KeyboardInterrupt("interrupted by the test")
        original(self, recs)

    monkeypatch.setattr(runner_mod.Trainer, "end_episode", interrupting)
    logger = TensorBoardLogger(tb)
    with pytest.raises(KeyboardInterrupt, match="interrupted by the test"):
        run(cfg, out, progress=False, episode_logger=logger)
    logger.close()
    assert [s for s, _ in scalars(tb)["episode/return"]] == [STEPS, 2 * STEPS]
    monkeypatch.setattr(runner_mod.Trainer, "end_episode", original)
    logger = TensorBoardLogger(tb)
    run(cfg, out, resume=True, progress=False, episode_logger=logger)
    logger.close()
    assert len(list(tb.glob("events.out.tfevents.*"))) == 2  # one file per session, read as one run
    assert_matches_csv(scalars(tb), read_csv(out / "episodes.csv"))


def test_reproduce_logs_one_folder_per_run(tmp_path):
    pytest.importorskip("tensorboard")
    root, tb = tmp_path / "repro", tmp_path / "tb"
    reproduce(root, Reproduction(("ddpg",), (0, 1), 1, SMALL), jobs=1, progress=False, tensorboard=tb)
    for seed in (0, 1):
        rows = read_csv(root / "runs" / "ddpg" / f"seed_{seed}" / "episodes.csv")
        logged = scalars(tb / "ddpg" / f"seed_{seed}")
        assert logged["episode/return"] == [(STEPS, pytest.approx(float(rows[0]["return"]), rel=FLOAT32))]


class _StubAgent:
    def set_logger(self, logger):
        self.logger = logger


def test_missing_values_are_skipped_and_the_barrier_area_is_logged(tmp_path):
    pytest.importorskip("tensorboard")
    logger = TensorBoardLogger(tmp_path / "tb")
    assert not (tmp_path / "tb").exists()  # nothing is written before training starts
    with pytest.raises(RuntimeError, match="before attach"):
        logger.log_episode({"return": -1.0}, step=1)
    logger.attach(_StubAgent())
    logger.log_episode(
        {
            "return": -1.5,
            "unsafe_steps": 0,
            "certified_area": 33.5,
            "filter_time_ms_mean": "nan",
            "uncertified_steps": "",
        },
        step=200,
    )
    logger.close()
    assert scalars(tmp_path / "tb") == {
        "episode/return": [(200, -1.5)],
        "safety/unsafe_steps": [(200, 0.0)],
        "barrier/certified_area": [(200, 33.5)],
    }


def test_missing_tensorboard_is_a_clear_error_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as if it were not installed
    with pytest.raises(
        MissingExtraError,
        match=r"--tensorboard needs the optional package 'tensorboard'.*"
        r"pip install 'sosrl\[tensorboard\]'",
    ):
        TensorBoardLogger(tmp_path / "tb")
    assert (
        main(
            [
                "train",
                "--algo",
                "ddpg",
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "run"),
                "--tensorboard",
                str(tmp_path / "tb"),
                *SMALL_ARGS,
            ]
        )
        == 2
    )
    assert "pip install 'sosrl[tensorboard]'" in capsys.readouterr().err
    assert (
        main(["reproduce", "--out", str(tmp_path / "repro"), "--episodes", "1", "--tensorboard", str(tmp_path / "tb")])
        == 2
    )
    assert not (tmp_path / "run").exists() and not (tmp_path / "repro").exists() and not (tmp_path / "tb").exists()
