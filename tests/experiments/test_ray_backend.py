"""The Ray backend: the same episodes as the local pool, resume of interrupted reproductions, failures, errors."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import SMALL_RUN
from test_reproduce import fake_run

from sosrl.cli import main
from sosrl.commands.reproduce import reproduce
from sosrl.experiments import runner as runner_mod
from sosrl.experiments.backends import RayBackend, make_backend
from sosrl.experiments.reproduce import Reproduction, execute, plan
from sosrl.experiments.summary import read_run_json, run_dir_for
from sosrl.extras import MissingExtraError

SMALL = SMALL_RUN
TIMING = {"filter_time_ms_mean", "filter_time_ms_p99", "wall_time_s", "episode_time_s"}
EPISODES = 5
REPRO = Reproduction(("ddpg", "ddpg-qp"), (0,), EPISODES, SMALL)


def values(root: Path, algo: str, seed: int = 0) -> list[dict]:
    """episodes.csv of one run without its timing columns (those differ between any two runs)."""
    with open(run_dir_for(root, algo, seed) / "episodes.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The 2-run reproduction on the local process pool (2 workers)."""
    root = tmp_path_factory.mktemp("local") / "repro"
    result = reproduce(root, REPRO, jobs=2, backend="local", progress=False)
    assert [o.status for o in result.outcomes] == ["complete", "complete"]
    return root


def test_ray_gives_the_local_pools_episodes(tmp_path, reference):
    ray = pytest.importorskip("ray")
    root = tmp_path / "repro"
    result = reproduce(root, REPRO, jobs=2, backend="ray", progress=False)
    assert sorted((o.algo, o.status, o.episodes_done) for o in result.outcomes) == [
        ("ddpg", "complete", EPISODES),
        ("ddpg-qp", "complete", EPISODES),
    ]
    for algo in REPRO.algos:
        assert values(root, algo) == values(reference, algo)
        assert read_run_json(run_dir_for(root, algo, 0))["torch_threads"] == 1  # one thread per task
    assert not ray.is_initialized()  # the backend shut down the instance it started
    assert not any(p.name.startswith(("session_", "ray")) for p in root.iterdir())  # Ray's files stay out
    # the same command again: every run complete, nothing runs and Ray is not even started
    again = reproduce(root, REPRO, jobs=2, backend="ray", progress=False)
    assert [o.status for o in again.outcomes] == ["skipped", "skipped"]


@pytest.mark.slow  # the resume rules are the local pool's (test_reproduce); this checks them under Ray
def test_a_run_left_running_is_continued_under_ray_and_complete_ones_skipped(tmp_path, reference, monkeypatch):
    pytest.importorskip("ray")
    root = tmp_path / "repro"
    original = runner_mod.Trainer.end_episode

    def stop_qp_after_3(self, recs):  # Ctrl-C while DDPG-QP closes its 4th episode
        if self.cfg.algo == "ddpg-qp" and len(self.rows) == 3:
            raise KeyboardInterrupt("interrupted by the test")
        original(self, recs)

    monkeypatch.setattr(runner_mod.Trainer, "end_episode", stop_qp_after_3)
    # the backend stops the other runs and raises its own (bare) KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt, match=r"^$"):
        reproduce(root, REPRO, jobs=1, backend="local", progress=False)
    monkeypatch.setattr(runner_mod.Trainer, "end_episode", original)
    assert read_run_json(run_dir_for(root, "ddpg", 0))["status"] == "complete"
    meta = read_run_json(run_dir_for(root, "ddpg-qp", 0))
    assert (meta["status"], meta["episodes_done"]) == ("running", 3)

    result = reproduce(root, REPRO, jobs=2, backend="ray", progress=False)
    assert sorted((o.algo, o.status) for o in result.outcomes) == [("ddpg", "skipped"), ("ddpg-qp", "complete")]
    for algo in REPRO.algos:
        assert values(root, algo) == values(reference, algo)


LONG = Reproduction(("ddpg", "ddpg-qp"), (0,), 12, SMALL)  # long enough to be stopped part-way


def _cmd(out: Path) -> list[str]:
    sets = [a for k, v in SMALL.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    return [
        sys.executable,
        "-m",
        "sosrl.cli",
        "reproduce",
        "--out",
        str(out),
        "--algos",
        "ddpg,ddpg-qp",
        "--seeds",
        "1",
        "--episodes",
        str(LONG.episodes),
        "--backend",
        "ray",
        "--jobs",
        "2",
        *sets,
    ]


@pytest.mark.slow  # a local-pool reference, two Ray starts, four worker start-ups: 1-2 min on 2 busy cores
def test_a_reproduction_stopped_part_way_resumes_under_ray(tmp_path):
    """A real `sosrl reproduce --backend ray` process, stopped by SIGTERM mid-run, then run again."""
    pytest.importorskip("ray")
    reference = tmp_path / "reference"
    reproduce(reference, LONG, jobs=2, backend="local", progress=False)
    out = tmp_path / "repro"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CI": "1"}
    proc = subprocess.Popen(
        _cmd(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True
    )
    deadline = time.time() + 180

    def done(algo):
        return int(read_run_json(run_dir_for(out, algo, 0)).get("episodes_done", 0))

    while max(done("ddpg"), done("ddpg-qp")) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 130, err
    assert "interrupted; finished runs and episodes are saved" in err
    statuses = {a: read_run_json(run_dir_for(out, a, 0)) for a in LONG.algos}
    # a run not yet started has no run.json ({}); at least one started run was stopped part-way
    assert any(m.get("status") == "running" and m["episodes_done"] < LONG.episodes for m in statuses.values()), statuses
    resumed = subprocess.run(_cmd(out), check=False, capture_output=True, text=True, env=env, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    for algo in LONG.algos:
        assert values(out, algo) == values(reference, algo)  # nothing lost, nothing doubled
        with open(run_dir_for(out, algo, 0) / "steps.csv", newline="") as f:
            assert len(list(csv.DictReader(f))) == LONG.episodes * 40


def worker_threads() -> dict:
    """The BLAS/OpenMP and torch threads of this process."""
    import torch
    from threadpoolctl import threadpool_info

    return {"blas": sorted({i["num_threads"] for i in threadpool_info()}), "torch": torch.get_num_threads()}


def failing_run(cfg, out_dir, resume=False, progress=True):
    """A picklable runner that fails for DDPG, else writes a small finished run and its worker's threads."""
    if cfg.algo == "ddpg":
        raise RuntimeError("solver exploded")
    result = fake_run(cfg, out_dir, resume, progress)
    (Path(out_dir) / "threads.json").write_text(json.dumps(worker_threads()))
    return result


@pytest.mark.parametrize("backend", ["local", pytest.param("ray", marks=pytest.mark.slow)])
def test_a_failed_task_does_not_stop_the_others_and_workers_have_one_thread(tmp_path, monkeypatch, backend):
    if backend == "ray":
        pytest.importorskip("ray")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)  # the backend, not the caller, sets one thread per worker
    todo, _ = plan(tmp_path / "r", Reproduction(("ddpg", "ddpg-qp"), (0, 1), 2))
    outcomes = execute(todo, runner=failing_run, progress=False, backend=make_backend(backend, 2, n_tasks=4))
    assert sorted((o.algo, o.seed, o.status) for o in outcomes) == [
        ("ddpg", 0, "failed"),
        ("ddpg", 1, "failed"),
        ("ddpg-qp", 0, "complete"),
        ("ddpg-qp", 1, "complete"),
    ]
    assert all(o.error == "RuntimeError: solver exploded" for o in outcomes if o.status == "failed")
    for seed in (0, 1):
        threads = json.loads((run_dir_for(tmp_path / "r", "ddpg-qp", seed) / "threads.json").read_text())
        assert threads == {"blas": [1], "torch": 1}


def test_backend_settings_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    with pytest.raises(ValueError, match="--backend must be one of local, ray; got 'dask'"):
        make_backend("dask")
    with pytest.raises(ValueError, match="--address is for --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(ValueError, match="--jobs must be a positive integer, got 0"):
        make_backend("ray", jobs=0)
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--address", "auto"]) == 2
    assert "--address is for --backend ray" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    with pytest.raises(
        MissingExtraError,
        match=r"--backend ray needs the optional package 'ray'.*"
        r"pip install 'sosrl\[ray\]'",
    ):
        RayBackend(2)
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--backend", "ray", "--episodes", "1"]) == 2
    assert "pip install 'sosrl[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_an_unreachable_cluster_is_refused_before_anything_is_written(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "x"
    # port 1 on this machine: nothing listens there
    assert (
        main(
            [
                "reproduce",
                "--out",
                str(out),
                "--algos",
                "ddpg",
                "--seeds",
                "1",
                "--episodes",
                "1",
                "--backend",
                "ray",
                "--address",
                "127.0.0.1:1",
            ]
        )
        == 2
    )
    assert "cannot reach the Ray cluster at --address 127.0.0.1:1" in capsys.readouterr().err
    assert not out.exists()
