"""`sosrl reproduce`: folder checks, resume skips finished runs, interrupts keep them, a fake runner end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_report import ep, write_run

from sosrl.cli import main
from sosrl.commands.reproduce import reproduce, settings_from_args
from sosrl.experiments.config import DEFAULT_RECIPE
from sosrl.experiments.reproduce import MANIFEST, Reproduction, execute, plan, prepare_folder
from sosrl.experiments.summary import read_csv, run_dir_for


class FakeRunner:
    """Writes a finished result folder like the runner would, and records every call."""

    def __init__(self, interrupt_on: tuple[str, int] | None = None):
        self.calls: list[tuple[str, int, bool]] = []
        self.interrupt_on = interrupt_on

    def __call__(self, cfg, out_dir, resume=False, progress=True):
        self.calls.append((cfg.algo, cfg.seed, resume))
        if (cfg.algo, cfg.seed) == self.interrupt_on:
            write_run(
                out_dir,
                cfg.algo,
                cfg.seed,
                [ep(-1.0, 0.5, 1.0)],
                status="running",
                config_hash=cfg.config_hash,
                n_planned=cfg.episodes,
            )
            raise KeyboardInterrupt("interrupted by the test")
        return fake_run(cfg, out_dir, resume, progress)


def fake_run(cfg, out_dir, resume=False, progress=True):
    """A picklable runner for the process pool: episode k has return -k - seed and max |theta| 0.1 k."""
    from types import SimpleNamespace

    eps = [ep(-float(k + cfg.seed), 0.1 * k, 1.0, wall=float(k)) for k in range(1, cfg.episodes + 1)]
    write_run(out_dir, cfg.algo, cfg.seed, eps, steps_per_episode=3, config_hash=cfg.config_hash)
    return SimpleNamespace(out_dir=Path(out_dir), status="complete", episodes=eps, wall_time_s=float(cfg.episodes))


SMALL = Reproduction(algos=("ddpg", "ddpg-qp"), seeds=(0, 1), episodes=2)


def test_reproduce_runs_everything_then_skips_completed_runs(tmp_path):
    root = tmp_path / "repro"
    runner = FakeRunner()
    result = reproduce(root, SMALL, jobs=1, runner=runner, progress=False)
    assert sorted(runner.calls) == [("ddpg", 0, True), ("ddpg", 1, True), ("ddpg-qp", 0, True), ("ddpg-qp", 1, True)]
    assert [o.status for o in result.outcomes] == ["complete"] * 4
    assert (run_dir_for(root, "ddpg-qp", 1) / "episodes.csv").exists()
    assert json.loads((root / MANIFEST).read_text())["episodes"] == 2

    again = FakeRunner()
    result = reproduce(root, SMALL, jobs=1, runner=again, progress=False)
    assert again.calls == []
    assert [o.status for o in result.outcomes] == ["skipped"] * 4

    # one run left unfinished: only that one is resumed
    meta_path = run_dir_for(root, "ddpg", 1) / "run.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "status": "running"}))
    third = FakeRunner()
    reproduce(root, SMALL, jobs=1, runner=third, progress=False)
    assert third.calls == [("ddpg", 1, True)]


def test_summary_and_report_come_from_the_result_files(tmp_path):
    root = tmp_path / "repro"
    result = reproduce(root, SMALL, jobs=1, runner=FakeRunner(), progress=False)
    rows = read_csv(root / "summary.csv")
    assert [(r["algo"], r["seed"]) for r in rows] == [("ddpg", "0"), ("ddpg", "1"), ("ddpg-qp", "0"), ("ddpg-qp", "1")]
    # seed 1: returns -2, -3 -> mean -2.5; max |theta| 0.2; 2 episodes x 3 steps
    r = rows[1]
    assert float(r["mean_return"]) == -2.5 and float(r["max_abs_theta"]) == 0.2 and r["steps"] == "6"
    assert r["violating_episodes"] == "0" and r["status"] == "complete"
    text = result.report_path.read_text()
    assert (
        f"Settings: 2 seeds (0, 1); 2 episodes of 200 steps per run; learning recipe `{DEFAULT_RECIPE}` for every "
        "algorithm."
    ) in text
    assert "| mean episode return | -2.00 ± 0.71 | -1093.18 | -2.00 ± 0.71 | -78.92 |" in text
    assert set(result.figures) >= {"max_theta", "max_thetadot", "return", "traces_ddpg-qp"}
    assert all(p.exists() for p in result.figures.values())
    assert "no step trace of DDPG-SOSP: Fig. 5 panel skipped" in result.figure_notes


def test_an_interrupt_keeps_finished_runs_and_the_next_call_finishes(tmp_path):
    root = tmp_path / "repro"
    runner = FakeRunner(interrupt_on=("ddpg-qp", 0))
    # the backend stops the other runs and raises its own (bare) KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt, match=r"^$"):
        reproduce(root, SMALL, jobs=1, runner=runner, progress=False)
    # seed-major order: a stopped reproduction holds whole seeds
    assert runner.calls == [("ddpg", 0, True), ("ddpg-qp", 0, True)]
    assert json.loads((run_dir_for(root, "ddpg", 0) / "run.json").read_text())["status"] == "complete"
    assert not (root / "report.md").exists()
    rest = FakeRunner()
    reproduce(root, SMALL, jobs=1, runner=rest, progress=False)
    assert rest.calls == [("ddpg-qp", 0, True), ("ddpg", 1, True), ("ddpg-qp", 1, True)]


def test_a_failed_run_does_not_stop_the_others(tmp_path):
    def runner(cfg, out_dir, resume=False, progress=True):
        if cfg.algo == "ddpg":
            raise RuntimeError("solver exploded")
        return fake_run(cfg, out_dir, resume, progress)

    result = reproduce(tmp_path / "r", SMALL, jobs=1, runner=runner, progress=False)
    assert sorted((o.algo, o.status) for o in result.outcomes) == [
        ("ddpg", "failed"),
        ("ddpg", "failed"),
        ("ddpg-qp", "complete"),
        ("ddpg-qp", "complete"),
    ]
    assert "RuntimeError: solver exploded" in result.failed[0].error
    assert "- DDPG seed 0: failed, 0 episodes: `RuntimeError: solver exploded`" in result.report_path.read_text()
    assert [r["status"] for r in read_csv(result.root / "summary.csv")] == ["failed", "failed", "complete", "complete"]


def test_a_folder_with_other_settings_is_refused(tmp_path):
    root = tmp_path / "repro"
    reproduce(root, SMALL, jobs=1, runner=FakeRunner(), progress=False)
    with pytest.raises(FileExistsError, match=r"holds a different reproduction .*episodes: 2 there, 3 now"):
        prepare_folder(root, Reproduction(SMALL.algos, SMALL.seeds, 3))
    with pytest.raises(FileExistsError, match="overrides"):
        prepare_folder(root, Reproduction(SMALL.algos, SMALL.seeds, 2, {"agent.noise_sigma": 0.2}))
    # more seeds and another algorithm extend the same reproduction
    merged = prepare_folder(root, Reproduction(("ddpg-sosp",), (0, 1, 2), 2))
    assert merged.algos == ("ddpg", "ddpg-qp", "ddpg-sosp") and merged.seeds == (0, 1, 2)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="holds no reproduction"):
        prepare_folder(other, SMALL)


def test_a_run_folder_of_another_config_is_refused_before_work(tmp_path):
    root = tmp_path / "repro"
    write_run(run_dir_for(root, "ddpg", 0), "ddpg", 0, [ep(-1.0, 0.1, 0.1)], config_hash="0123456789abcdef")
    runner = FakeRunner()
    with pytest.raises(FileExistsError, match="another configuration"):
        plan(root, SMALL)
    assert runner.calls == []


def test_overrides_are_validated_and_scoped(tmp_path):
    repro = Reproduction(("ddpg", "ddpg-qp"), (0,), 2, {"agent.noise_sigma": 0.2, "ddpg-qp:model.k_delta": 2.5})
    assert repro.config("ddpg", 0).agent.noise_sigma == 0.2
    assert repro.config("ddpg-qp", 0).model.k_delta == 2.5
    assert repro.config("ddpg", 0).model.k_delta != 2.5
    with pytest.raises(ValueError, match="not an algorithm"):
        Reproduction(overrides={"td4:agent.tau": 0.1})
    with pytest.raises(ValueError, match="unknown algorithm"):
        Reproduction(algos=("ddpg", "ppo"))
    runner = FakeRunner()
    with pytest.raises(ValueError, match=r"agent\.no_such_key"):
        reproduce(
            tmp_path / "r",
            Reproduction(seeds=(0,), episodes=1, overrides={"agent.no_such_key": 1}),
            runner=runner,
            progress=False,
        )
    assert runner.calls == [] and not (tmp_path / "r").exists()


def test_command_line_errors_exit_2_and_quick_preset(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--set", "agent.bogus=1"]) == 2
    assert "error: unknown config key 'agent.bogus'" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--algos", "ddpg,ppo"]) == 2
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--resume"]) == 2
    assert not (tmp_path / "x").exists()
    from sosrl.cli import build_parser

    args = build_parser().parse_args(
        ["reproduce", "--quick", "--out", "q", "--algos", "ddpg-sosp,ddpg", "--set", "agent.tau=0.01"]
    )
    s = settings_from_args(args)
    assert (s.algos, s.seeds, s.episodes, s.overrides, s.quick) == (
        ("ddpg-sosp", "ddpg"),
        (0,),
        6,
        {"agent.tau": 0.01},
        True,
    )
    args = build_parser().parse_args(["reproduce", "--quick", "--seeds", "2", "--episodes", "4", "--out", "q"])
    assert settings_from_args(args).seeds == (0, 1) and settings_from_args(args).episodes == 4


def test_parallel_execution_on_a_spawn_pool(tmp_path):
    root = tmp_path / "repro"
    repro = Reproduction(("ddpg", "ddpg-qp"), (0,), 2)
    todo, done = plan(root, repro)
    outcomes = execute(todo, jobs=2, runner=fake_run, progress=False)
    assert sorted((o.algo, o.status, o.episodes_done) for o in outcomes) == [
        ("ddpg", "complete", 2),
        ("ddpg-qp", "complete", 2),
    ]
    todo, done = plan(root, repro)
    assert todo == [] and len(done) == 2
