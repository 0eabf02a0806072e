"""One writer per result folder: the folder lock alone, then real `sosrl train` and `sosrl reproduce` processes that meet."""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support import SMALL_RUN
from test_reproduce import fake_run

from sosrl import lock as lock_mod
from sosrl.commands.reproduce import reproduce
from sosrl.experiments.config import make_config
from sosrl.experiments.reproduce import MANIFEST, Reproduction
from sosrl.experiments.runner import run
from sosrl.experiments.summary import read_run_json, run_dir_for
from sosrl.experiments.sweep import parse_grid, run_sweep
from sosrl.io import read_csv
from sosrl.lock import LOCK_NAME, FolderInUseError, FolderLock, LockHolder

HOST = socket.gethostname()
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "CI": "1"}
SMALL = SMALL_RUN
STEPS = SMALL["env.episode_steps"]
TIMING = {"filter_time_ms_mean", "filter_time_ms_p99", "wall_time_s", "episode_time_s"}
#: a process that takes a folder's lock, says so, and holds it until its stdin closes; with "fork" it
#: starts a child that inherits the locked file, prints the child's pid and ends without releasing
HOLDER = """
import os, sys, time
from sosrl.lock import FolderLock
lock = FolderLock(sys.argv[1]).acquire()
if sys.argv[2:] == ["fork"]:
    child = os.fork()
    if child == 0:
        time.sleep(300)
        os._exit(0)
    print(child, flush=True)
    os._exit(0)
print("held", flush=True)
sys.stdin.read()
lock.release()
"""


def _holder(folder: Path, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(folder), *extra],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    proc.first_line = proc.stdout.readline().strip()  # "held", or the forked child's pid
    assert proc.first_line, "the holder did not take the lock"
    return proc


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def _in_use(folder: Path, pid: int) -> str:
    """The start of the refusal message naming `folder` and the holder `pid` on this host."""
    return rf"result folder {re.escape(str(folder))} is in use by host {re.escape(HOST)} pid {pid} since \d{{4}}-\d\d-\d\dT"


# -- the lock alone ------------------------------------------------------------------------------------
def test_a_held_folder_is_refused_naming_the_holder_and_left_untouched(tmp_path):
    folder = tmp_path / "run"
    proc = _holder(folder)
    try:
        before = _files(folder)
        with pytest.raises(FolderInUseError, match=_in_use(folder, proc.pid)) as refused:
            FolderLock(folder).acquire()
        assert refused.value.holder.pid == proc.pid and refused.value.holder.host == HOST
        assert isinstance(refused.value, FileExistsError)  # the command line reports it as one line, exit 2
        with pytest.raises(FolderInUseError, match="is in use by"):  # a bounded wait ends in the same refusal
            FolderLock(folder, wait=0.3).acquire()
        assert _files(folder) == before
        # waiting as long as it takes: the lock is taken once the holder releases it
        threading.Timer(0.3, proc.stdin.close).start()
        with FolderLock(folder, wait=None, poll_s=0.02) as lock:
            assert lock.holder.pid == os.getpid() and lock.stale is None
            assert LockHolder.parse((folder / LOCK_NAME).read_text()) == lock.holder
    finally:
        proc.kill()
        proc.wait()
    assert not (folder / LOCK_NAME).exists()


def test_nested_blocks_of_one_thread_share_the_lock_and_release_leaves_the_files(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with FolderLock(folder) as outer:
        with FolderLock(folder) as inner:
            assert inner.holder == outer.holder
        assert LockHolder.parse((folder / LOCK_NAME).read_text()) == outer.holder  # still held
        # another thread of this process is another writer: refused
        errors = []

        def other_thread():
            try:
                FolderLock(folder).acquire()
            except FolderInUseError as err:
                errors.append(err)

        t = threading.Thread(target=other_thread)
        t.start()
        t.join()
        assert len(errors) == 1 and f"pid {os.getpid()}" in str(errors[0])
    assert sorted(os.listdir(folder)) == ["notes.txt"]
    fresh = tmp_path / "new" / "run"
    with FolderLock(fresh):
        assert os.listdir(fresh) == [LOCK_NAME]
    assert os.listdir(tmp_path) == ["run"]  # the folders the lock made, nothing else written: removed


def test_the_stale_lock_of_a_killed_holder_is_reported_and_taken_over(tmp_path, caplog):
    folder = tmp_path / "run"
    proc = _holder(folder)
    proc.kill()  # kill -9: no release
    proc.wait()
    assert LockHolder.parse((folder / LOCK_NAME).read_text()).pid == proc.pid
    with caplog.at_level(logging.WARNING, logger="sosrl.lock"), FolderLock(folder) as lock:
        assert lock.stale.pid == proc.pid and lock.holder.pid == os.getpid()
    assert f"taking over the stale lock of host {HOST} pid {proc.pid}" in caplog.text
    assert "that process no longer exists" in caplog.text
    assert os.listdir(folder) == []  # the lock file is gone; the folder was there before this lock


def test_a_lock_kept_by_a_child_of_a_dead_holder_is_refused_and_says_so(tmp_path):
    folder = tmp_path / "run"
    proc = _holder(folder, "fork")
    child = int(proc.first_line)
    proc.wait()
    try:
        holder = LockHolder.parse((folder / LOCK_NAME).read_text())
        assert holder.pid == proc.pid and holder.running_here() is False
        with pytest.raises(FolderInUseError, match=r"that process is gone but a process it started still holds"):
            FolderLock(folder).acquire()
    finally:
        os.kill(child, signal.SIGKILL)
    with FolderLock(folder, wait=10.0, poll_s=0.02) as lock:  # the child gone: free, the file names the parent
        assert lock.stale.pid == proc.pid


def test_a_file_system_without_flock_gives_a_warning_and_the_work_goes_on(tmp_path, monkeypatch, caplog):
    def no_flock(fd, op):
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(lock_mod.fcntl, "flock", no_flock)
    with caplog.at_level(logging.WARNING, logger="sosrl.lock"), FolderLock(tmp_path / "run") as lock:
        assert lock.holder.pid == os.getpid()
    assert "does not support flock" in caplog.text and str(tmp_path / "run") in caplog.text


def test_a_file_in_place_of_the_folder_is_refused(tmp_path):
    (tmp_path / "run").write_text("x")
    with pytest.raises(FileExistsError, match=r"result folder .*run exists and is not a folder"):
        FolderLock(tmp_path / "run").acquire()
    assert (tmp_path / "run").read_text() == "x"


# -- the library entry points --------------------------------------------------------------------------
def test_run_refuses_a_held_folder_before_writing(tmp_path):
    out = tmp_path / "run"
    proc = _holder(out)
    try:
        cfg = make_config("ddpg-qp", seed=0, episodes=2, overrides=SMALL)
        with pytest.raises(FolderInUseError, match=_in_use(out, proc.pid)):
            run(cfg, out, resume=True, progress=False)
        assert sorted(os.listdir(out)) == [LOCK_NAME]
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.parametrize("jobs", [1, pytest.param(2, marks=pytest.mark.slow)])  # in this process; a spawn pool
def test_a_reproduction_skips_a_run_held_elsewhere_and_reports_it(tmp_path, jobs):
    repro = Reproduction(("ddpg", "ddpg-qp"), (0,), 2)
    root = tmp_path / "repro"
    root.mkdir()
    (root / MANIFEST).write_text(json.dumps(repro.to_json()))
    held = run_dir_for(root, "ddpg-qp", 0)
    proc = _holder(held)
    try:
        result = reproduce(root, repro, jobs=jobs, runner=fake_run, progress=False)
        by_algo = {o.algo: o for o in result.outcomes}
        assert by_algo["ddpg"].status == "complete"
        assert by_algo["ddpg-qp"].status == "in-use"
        assert re.match(_in_use(held, proc.pid), by_algo["ddpg-qp"].error)
        assert result.failed == [] and [o.algo for o in result.elsewhere] == ["ddpg-qp"]
        assert sorted(os.listdir(held)) == [LOCK_NAME]  # not run here
        summary = {r["algo"]: r["status"] for r in read_csv(root / "summary.csv")}
        assert summary == {"ddpg": "complete", "ddpg-qp": "missing"}
    finally:
        proc.kill()
        proc.wait()
    # once the holder is gone (its stale lock taken over), the next call runs the rest
    again = reproduce(root, repro, jobs=1, runner=fake_run, progress=False)
    assert sorted((o.algo, o.status) for o in again.outcomes) == [("ddpg", "skipped"), ("ddpg-qp", "complete")]
    assert not list(root.rglob(LOCK_NAME))


@pytest.mark.slow  # a Ray start: 25-65 s on 2 busy cores (the task body is run_task, as on the pool)
def test_ray_skips_a_task_whose_folder_another_task_holds(tmp_path):
    pytest.importorskip("ray")
    repro = Reproduction(("ddpg", "ddpg-qp"), (0,), 2)
    root = tmp_path / "repro"
    root.mkdir()
    (root / MANIFEST).write_text(json.dumps(repro.to_json()))
    held = run_dir_for(root, "ddpg", 0)
    proc = _holder(held)
    try:
        result = reproduce(root, repro, jobs=2, backend="ray", runner=fake_run, progress=False)
    finally:
        proc.kill()
        proc.wait()
    by_algo = {o.algo: o for o in result.outcomes}
    assert by_algo["ddpg-qp"].status == "complete" and by_algo["ddpg"].status == "in-use"
    assert re.match(_in_use(held.resolve(), proc.pid), by_algo["ddpg"].error)
    assert read_run_json(held) == {}


def test_a_sweep_skips_a_run_held_elsewhere(tmp_path):
    grid = parse_grid({"algos": ["ddpg"], "seeds": 2, "episodes": 2})
    root = tmp_path / "sweep"
    first = run_sweep(root, grid, jobs=1, runner=fake_run, progress=False)
    cell_root = root / "cells" / first.cells[0].name
    held = run_dir_for(cell_root, "ddpg", 1)
    meta = json.loads((held / "run.json").read_text())
    (held / "run.json").write_text(json.dumps({**meta, "status": "running"}))
    proc = _holder(held)
    try:
        result = run_sweep(root, grid, jobs=1, runner=fake_run, progress=False)
    finally:
        proc.kill()
        proc.wait()
    assert [(o.seed, o.status) for o in result.outcomes] == [(0, "skipped"), (1, "in-use")]
    assert [o.seed for o in result.elsewhere] == [1] and result.failed == []


# -- real processes ------------------------------------------------------------------------------------
def _train(out: Path, seed: int, episodes: int, *extra: str) -> list[str]:
    sets = [a for k, v in SMALL.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    return [
        sys.executable,
        "-m",
        "sosrl.cli",
        "train",
        "--algo",
        "ddpg-qp",
        "--seed",
        str(seed),
        "--episodes",
        str(episodes),
        "--out",
        str(out),
        "--no-progress",
        *sets,
        *extra,
    ]


def _wait_for(predicate, proc: subprocess.Popen, what: str, timeout_s: float = 180.0) -> None:
    deadline = time.time() + timeout_s
    while not predicate():
        assert proc.poll() is None, f"the process ended before {what}"
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _holds(out: Path, pid: int) -> bool:
    try:
        holder = LockHolder.parse((out / LOCK_NAME).read_text())
    except FileNotFoundError:
        return False
    return holder is not None and holder.pid == pid


def _rows(out: Path) -> list[dict]:
    p = out / "episodes.csv"
    return read_csv(p) if p.exists() else []


def _values(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_a_second_train_on_a_running_folder_is_refused_and_the_first_finishes(tmp_path):
    out = tmp_path / "run"
    episodes = 3
    with open(tmp_path / "first.log", "w") as log:
        first = subprocess.Popen(_train(out, 0, episodes), stdout=log, stderr=subprocess.STDOUT, env=ENV)
        try:
            _wait_for(lambda: _holds(out, first.pid) and (out / "run.json").exists(), first, "the first run's lock")
            first.send_signal(signal.SIGSTOP)  # a stopped holder keeps its lock: the second meets it for sure
            before = _files(out)
            seconds = [
                subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
                for cmd in (_train(out, 1, episodes), _train(out, 0, episodes, "--resume"))
            ]
            for proc in seconds:
                _, err = proc.communicate(timeout=180)
                assert proc.returncode == 2, err
                assert re.search(r"sosrl train: error: " + _in_use(out, first.pid), err), err
            assert _files(out) == before  # the refused processes wrote nothing
        finally:
            first.send_signal(signal.SIGCONT)
        assert first.wait(timeout=300) == 0, (tmp_path / "first.log").read_text()
    meta = json.loads((out / "run.json").read_text())
    assert (meta["seed"], meta["status"], meta["episodes_done"]) == (0, "complete", episodes)
    assert [int(r["episode"]) for r in _rows(out)] == list(range(1, episodes + 1))
    assert len(read_csv(out / "steps.csv")) == episodes * STEPS
    assert not (out / LOCK_NAME).exists()


def test_a_killed_holder_leaves_a_stale_lock_that_resume_reports_and_takes_over(tmp_path):
    out = tmp_path / "run"
    episodes = 4
    with open(tmp_path / "first.log", "w") as log:
        first = subprocess.Popen(_train(out, 0, episodes), stdout=log, stderr=subprocess.STDOUT, env=ENV)
        _wait_for(lambda: (out / "checkpoint").exists(), first, "the first checkpoint")
        first.kill()  # kill -9: no release
        first.wait()
    done = len(_rows(out))
    assert 1 <= done < episodes and LockHolder.parse((out / LOCK_NAME).read_text()).pid == first.pid
    resumed = subprocess.run(_train(out, 0, episodes, "--resume"), capture_output=True, text=True, env=ENV)
    assert resumed.returncode == 0, resumed.stderr
    assert f"taking over the stale lock of host {HOST} pid {first.pid}" in resumed.stderr
    assert "that process no longer exists" in resumed.stderr
    resumed_at = re.search(r"resuming ddpg-qp seed 0 at episode (\d+)", resumed.stderr)
    assert resumed_at and 2 <= int(resumed_at[1]) <= done + 1, resumed.stderr  # from the checkpoint, not anew
    assert [int(r["episode"]) for r in _rows(out)] == list(range(1, episodes + 1))
    assert len(read_csv(out / "steps.csv")) == episodes * STEPS
    assert not (out / LOCK_NAME).exists()


def test_a_default_train_creates_nothing_outside_its_folder_and_the_cache(tmp_path):
    tmp, cache, home = tmp_path / "tmp", tmp_path / "cache", tmp_path / "home"
    for d in (tmp, cache, home):
        d.mkdir()
    env = {k: v for k, v in ENV.items() if not k.startswith(("XDG_", "MPLCONFIGDIR", "TORCHINDUCTOR", "SB3_"))}
    env.update({"TMPDIR": str(tmp), "SOSRL_CACHE_DIR": str(cache), "HOME": str(home)})
    out = tmp_path / "run"
    done = subprocess.run(_train(out, 0, 2), capture_output=True, text=True, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(os.listdir(tmp)) == []  # Stable-Baselines3's SB3-<date> folder, torch's compile cache: none
    assert sorted(os.listdir(home)) == []
    assert sorted(os.listdir(tmp_path)) == ["cache", "home", "run", "tmp"]
    assert {"run.json", "episodes.csv", "config.yaml", "checkpoint"} <= set(os.listdir(out))
    assert LOCK_NAME not in os.listdir(out)


REPRO = Reproduction(("ddpg", "ddpg-qp"), (0,), 3, SMALL)


def _reproduce_cmd(out: Path) -> list[str]:
    sets = [a for k, v in SMALL.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    return [
        sys.executable,
        "-m",
        "sosrl.cli",
        "reproduce",
        "--out",
        str(out),
        "--algos",
        ",".join(REPRO.algos),
        "--seeds",
        str(len(REPRO.seeds)),
        "--episodes",
        str(REPRO.episodes),
        "--jobs",
        "1",
        *sets,
    ]


def _run_values(root: Path, algo: str, seed: int) -> list[dict]:
    with open(run_dir_for(root, algo, seed) / "episodes.csv", newline="") as f:
        return _values(list(csv.DictReader(f)))


def test_two_reproductions_in_one_folder_run_every_run_once(tmp_path):
    reference = tmp_path / "reference"
    for algo in REPRO.algos:
        for seed in REPRO.seeds:
            run(REPRO.config(algo, seed), run_dir_for(reference, algo, seed), progress=False)
    out = tmp_path / "repro"
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    procs = []
    for k, path in enumerate(logs):
        with open(path, "w") as log:
            procs.append(subprocess.Popen(_reproduce_cmd(out), stdout=log, stderr=subprocess.STDOUT, env=ENV))
        if k == 0:
            time.sleep(0.3)
    ended = []
    deadline = time.time() + 600
    while len(ended) < 2 and time.time() < deadline:
        ended += [p for p in procs if p.poll() is not None and p not in ended]
        time.sleep(0.1)
    codes = [p.wait(timeout=60) for p in procs]
    texts = [p.read_text() for p in logs]
    assert codes[procs.index(ended[-1])] == 0, texts  # the last to finish saw every run complete
    assert all(c in (0, 1) for c in codes), texts  # the first may have left runs to the other (exit 1)
    for algo in REPRO.algos:
        for seed in REPRO.seeds:
            label = {"ddpg": "DDPG", "ddpg-qp": "DDPG-QP"}[algo]
            trained = sum(len(re.findall(rf"{label} seed {seed}: complete,", t)) for t in texts)
            assert trained == 1, (algo, seed, texts)  # trained by exactly one of the two
            assert _run_values(out, algo, seed) == _run_values(reference, algo, seed)
            assert len(read_csv(run_dir_for(out, algo, seed) / "steps.csv")) == REPRO.episodes * STEPS
    assert [r["status"] for r in read_csv(out / "summary.csv")] == ["complete"] * len(REPRO.algos) * len(REPRO.seeds)
    assert "Runs that did not finish" not in (out / "report.md").read_text()
    assert not list(out.rglob(LOCK_NAME))


@pytest.mark.slow  # 20 rounds of two cold `sosrl train` starts: 4-9 min on 2 busy cores
def test_two_trains_racing_for_one_folder_twenty_rounds(tmp_path):
    episodes = 3
    references = {}
    for seed in (0, 1):
        ref = tmp_path / f"reference_{seed}"
        run(make_config("ddpg-qp", seed=seed, episodes=episodes, overrides=SMALL), ref, progress=False)
        references[seed] = _values(_rows(ref))
    rng = np.random.default_rng(7)
    outcomes = []
    for k in range(20):
        out = tmp_path / f"round_{k}"
        order = rng.permutation(2)
        delay = float(rng.uniform(0.0, 1.5))
        procs = {}
        for i, seed in enumerate(order):
            if i == 1:
                time.sleep(delay)
            procs[int(seed)] = subprocess.Popen(
                _train(out, int(seed), episodes), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV
            )
        results = {seed: (p.communicate(timeout=300), p.returncode, p.pid) for seed, p in procs.items()}
        winners = [s for s, (_, code, _) in results.items() if code == 0]
        assert len(winners) == 1, (k, results)
        (winner,) = winners
        loser = 1 - winner
        (_, err), code, _ = results[loser]
        assert code == 2, (k, err)
        by_lock = re.search(_in_use(out, results[winner][2]), err)
        by_rule = f"result folder {out} holds a different run" in err  # it came after the winner had ended
        assert by_lock or by_rule, (k, err)
        outcomes.append("lock" if by_lock else "rule")
        meta = json.loads((out / "run.json").read_text())
        assert (meta["seed"], meta["status"]) == (winner, "complete")
        assert _values(_rows(out)) == references[winner]  # nothing lost, nothing mixed
        assert len(read_csv(out / "steps.csv")) == episodes * STEPS
        assert not (out / LOCK_NAME).exists()
    print(f"refused by the lock in {outcomes.count('lock')} of 20 rounds, by the different-run rule in the rest")
