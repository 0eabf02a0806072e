"""A real `sosrl train` process stopped by SIGTERM, SIGINT or kill -9 loses at most the episode in progress."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sosrl.io import read_csv

SMALL = [
    "--set",
    "agent.actor_layers=[16,16]",
    "--set",
    "agent.critic_layers=[16,16]",
    "--set",
    "agent.learning_starts=30",
    "--set",
    "env.episode_steps=40",
    "--set",
    "agent.buffer_size=5000",
]
TIMING = {"filter_time_ms_mean", "filter_time_ms_p99", "wall_time_s", "episode_time_s"}
#: episodes per run: enough that the signal, sent after episode 2, lands before the run ends
EPISODES = 16


def _cmd(out, episodes, *extra):
    return [
        sys.executable,
        "-m",
        "sosrl.cli",
        "train",
        "--algo",
        "ddpg-qp",
        "--seed",
        "5",
        "--episodes",
        str(episodes),
        "--out",
        str(out),
        "--no-progress",
        *SMALL,
        *extra,
    ]


def _rows(out):
    p = Path(out) / "episodes.csv"
    return read_csv(p) if p.exists() else []


def _values(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    subprocess.run(_cmd(out, EPISODES), check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return _rows(out)


# SIGINT takes SIGTERM's path (the same handler): the slow tier runs it
@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow), signal.SIGKILL], ids=str
)
def test_signal_then_resume_equals_an_uninterrupted_run(tmp_path, reference, sig):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out, log = tmp_path / "run", tmp_path / "run.log"
    with open(log, "w") as err:  # a file, not a pipe: the child can never block on a full pipe
        # SIGINT back to its default in the child: a shell without job control starts background jobs (and so
        # this test, when the suite runs in the background) with SIGINT ignored, which Python keeps
        proc = subprocess.Popen(
            _cmd(out, EPISODES),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=env,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        deadline = time.time() + 120
        while len(_rows(out)) < 2 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, log.read_text()
        proc.send_signal(sig)
        proc.wait(timeout=60)
    done = len(_rows(out))
    assert 2 <= done < EPISODES
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "running"
    resumed = subprocess.run(_cmd(out, EPISODES, "--resume"), check=False, capture_output=True, text=True, env=env)
    assert resumed.returncode == 0, resumed.stderr
    assert _values(_rows(out)) == _values(reference)
    assert len(read_csv(out / "steps.csv")) == EPISODES * 40  # no duplicated or partial episodes
