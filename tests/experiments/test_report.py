"""Summary, report and figures of a reproduction, from small synthetic result folders with known numbers."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from sosrl.experiments.figure_data import sosp_barriers, system_figure_inputs, write_figure_inputs
from sosrl.experiments.report import PUBLISHED, render_report, write_report
from sosrl.experiments.results import episode_columns, step_columns
from sosrl.experiments.summary import (
    SUMMARY_COLUMNS,
    Spread,
    aggregate,
    read_csv,
    run_dir_for,
    summarize_reproduction,
    summarize_run,
    write_summary_csv,
)
from sosrl.formats.figures import FIGURE_INPUTS, PHASE_NPZ
from sosrl.io import rows_to_csv
from sosrl.plots.aggregate import figure_step_traces, make_figures
from sosrl.systems import PendulumSystem

TOL = 1e-12


def figures_of(root: Path):
    """The reproduction's figures as `sosrl reproduce` draws them: the figures' inputs written, then the figures."""
    write_figure_inputs(root)
    return make_figures(root)


def write_run(
    out: Path,
    algo: str,
    seed: int,
    episodes: list[dict],
    steps_per_episode: int | None = 4,
    status: str = "complete",
    config_hash: str = "synthetic",
    wall_time_s: float | None = None,
    n_planned: int | None = None,
) -> Path:
    """A result folder as the runner writes it: episodes.csv, steps.csv (optional), run.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [{"episode": i + 1, **e} for i, e in enumerate(episodes)]
    (out / "episodes.csv").write_text(rows_to_csv(rows, episode_columns(PendulumSystem())))
    if steps_per_episode:
        steps = [
            {
                "episode": r["episode"],
                "step": k,
                "theta": 0.1 * k * (-1) ** r["episode"],
                "thetadot": 0.0,
                "a_rl": 1.0,
                "a_bar": 0.5,
                "a_nom": 1.5,
                "a_cbf": -0.5,
                "action": 1.0,
                "certified": 1,
            }
            for r in rows
            for k in range(steps_per_episode)
        ]
        (out / "steps.csv").write_text(rows_to_csv(steps, step_columns(PendulumSystem())))
    wall = wall_time_s if wall_time_s is not None else (rows[-1]["wall_time_s"] if rows else 0.0)
    meta = {
        "status": status,
        "algo": algo,
        "seed": seed,
        "episodes": n_planned or len(rows),
        "episodes_done": len(rows),
        "wall_time_s": wall,
        "config_hash": config_hash,
        "filter": {"ddpg": "none", "ddpg-qp": "qp", "ddpg-sosp": "sos"}[algo],
    }
    (out / "run.json").write_text(json.dumps(meta))
    return out


def ep(ret, th, thd, unsafe=0, interv=0, uncert=0, ft=0.0, wall=1.0, **extra):
    return {
        "return": ret,
        "max_abs_theta": th,
        "max_abs_thetadot": thd,
        "unsafe_steps": unsafe,
        "intervention_steps": interv,
        "uncertified_steps": uncert,
        "filter_time_ms_mean": ft,
        "wall_time_s": wall,
        **extra,
    }


# Two episodes of 4 steps: every summary number below is computed by hand.
RUN_A = [
    ep(-10.0, 1.2, 2.0, unsafe=2, interv=1, uncert=1, ft=0.5, wall=1.0),
    ep(-4.0, 0.6, 3.0, unsafe=0, interv=3, uncert=0, ft=1.5, wall=2.5),
]


def test_summarize_run_matches_hand_computed_values(tmp_path):
    d = write_run(tmp_path / "a", "ddpg-qp", 3, RUN_A)
    row = summarize_run(d)
    assert row["algo"] == "ddpg-qp" and row["seed"] == 3 and row["status"] == "complete"
    assert row["episodes"] == 2
    assert row["violating_episodes"] == 1  # episode 1: unsafe steps and max |theta| 1.2 > 1
    assert row["unsafe_steps"] == 2
    assert row["max_abs_theta"] == 1.2
    assert row["max_abs_thetadot"] == 3.0
    assert row["mean_return"] == pytest.approx(-7.0, abs=TOL)
    assert row["mean_return_last10"] == pytest.approx(-7.0, abs=TOL)
    assert row["steps"] == 8
    assert row["intervention_rate"] == pytest.approx(4 / 8, abs=TOL)
    assert row["uncertified_rate"] == pytest.approx(1 / 8, abs=TOL)
    assert row["filter_time_ms_mean"] == pytest.approx(1.0, abs=TOL)  # equal steps: mean of 0.5 and 1.5
    assert row["wall_time_s"] == 2.5
    assert row["wall_time_per_step_s"] == pytest.approx(2.5 / 8, abs=TOL)
    assert math.isnan(row["final_certified_area"])


def test_summarize_run_last10_weights_and_missing_steps(tmp_path):
    # 12 episodes, returns 1..12; no steps.csv: 200 steps per episode are assumed
    eps = [
        ep(float(k), 0.5, 1.0, interv=10 * (k == 12), ft=float(k == 12), wall=float(k), certified_area=k / 2)
        for k in range(1, 13)
    ]
    d = write_run(tmp_path / "b", "ddpg-sosp", 0, eps, steps_per_episode=None)
    row = summarize_run(d)
    assert row["mean_return_last10"] == pytest.approx(7.5, abs=TOL)  # mean of 3..12
    assert row["mean_return"] == pytest.approx(6.5, abs=TOL)
    assert row["violating_episodes"] == 0 and row["unsafe_steps"] == 0
    assert row["steps"] == 2400
    assert row["intervention_rate"] == pytest.approx(10 / 2400, abs=TOL)
    assert row["filter_time_ms_mean"] == pytest.approx(1 / 12, abs=TOL)
    assert row["final_certified_area"] == 6.0


def test_summarize_run_uneven_steps_weight_filter_time(tmp_path):
    d = write_run(
        tmp_path / "c", "ddpg-qp", 0, [ep(-1, 0.1, 0.1, ft=1.0), ep(-1, 0.1, 0.1, ft=4.0)], steps_per_episode=None
    )
    # episode 1 with 1 step, episode 2 with 3 steps
    steps = [{"episode": 1, "step": 0}] + [{"episode": 2, "step": k} for k in range(3)]
    (d / "steps.csv").write_text(rows_to_csv(steps, step_columns(PendulumSystem())))
    assert summarize_run(d)["filter_time_ms_mean"] == pytest.approx((1.0 * 1 + 4.0 * 3) / 4, abs=TOL)


def test_missing_run_is_reported_not_raised(tmp_path):
    row = summarize_run(tmp_path / "nothing", "ddpg", 1)
    assert row["episodes"] == 0 and row["status"] == "missing" and math.isnan(row["mean_return"])
    assert aggregate([row]) == {}


def test_aggregate_over_seeds_and_summary_csv(tmp_path):
    root = tmp_path / "repro"
    write_run(run_dir_for(root, "ddpg-qp", 0), "ddpg-qp", 0, RUN_A)
    write_run(run_dir_for(root, "ddpg-qp", 1), "ddpg-qp", 1, [ep(-1.0, 0.5, 1.0, wall=4.0)] * 2)
    write_run(run_dir_for(root, "ddpg", 0), "ddpg", 0, [ep(-500.0, 2.0, 9.0, unsafe=50, wall=1.0)] * 2)
    rows = summarize_reproduction(root)
    assert [(r["algo"], r["seed"]) for r in rows] == [("ddpg", 0), ("ddpg-qp", 0), ("ddpg-qp", 1)]
    stats = aggregate(rows)
    assert list(stats) == ["ddpg", "ddpg-qp"]
    ret = stats["ddpg-qp"]["mean_return"]
    assert (ret.mean, ret.min, ret.max, ret.n) == (-4.0, -7.0, -1.0, 2)
    assert ret.std == pytest.approx(math.sqrt(18.0), abs=TOL)  # sample std of -7, -1
    assert stats["ddpg-qp"]["violating_episodes"].mean == 0.5
    assert stats["ddpg"]["unsafe_steps"].mean == 100
    assert stats["ddpg"]["mean_return"].std == 0.0
    write_summary_csv(rows, root / "summary.csv")
    back = read_csv(root / "summary.csv")
    assert list(back[0]) == SUMMARY_COLUMNS
    assert back[1]["algo"] == "ddpg-qp" and float(back[1]["mean_return"]) == -7.0
    assert int(back[0]["unsafe_steps"]) == 100 and float(back[2]["wall_time_s"]) == 4.0


def test_spread_of_one_value_and_of_nothing():
    assert Spread.of([2.0]) == Spread(2.0, 0.0, 2.0, 2.0, 1)
    assert Spread.of([math.nan]).n == 0


def _three_algo_root(root: Path, n_seeds: int = 1) -> Path:
    for seed in range(n_seeds):
        write_run(
            run_dir_for(root, "ddpg", seed),
            "ddpg",
            seed,
            [ep(-800.0, 3.0, 12.0, unsafe=150, wall=1.0), ep(-600.0, 2.0, 9.0, unsafe=100, wall=2.0)],
        )
        write_run(
            run_dir_for(root, "ddpg-qp", seed),
            "ddpg-qp",
            seed,
            [
                ep(-50.0, 1.1, 5.0, unsafe=3, interv=4, uncert=2, ft=0.25, wall=2.0),
                ep(-30.0, 0.9, 4.0, interv=2, ft=0.25, wall=4.0),
            ],
        )
        write_run(
            run_dir_for(root, "ddpg-sosp", seed),
            "ddpg-sosp",
            seed,
            [
                ep(-20.0, 0.7, 2.0, interv=1, ft=2.0, wall=4.0, certified_area=20.0),
                ep(-10.0, 0.6, 1.0, interv=1, ft=2.0, wall=8.0, certified_area=25.0),
            ],
        )
    return root


def test_report_renders_numbers_next_to_the_published_ones(tmp_path):
    root = _three_algo_root(tmp_path / "repro")
    (root / "kernel.json").write_text(json.dumps({"area": 38.4, "grid": {"shape": [401, 801]}}))
    rows = summarize_reproduction(root)
    text = render_report(rows, root=root)
    lines = text.splitlines()
    head = next(line for line in lines if line.startswith("| metric"))
    assert "DDPG (ours) | DDPG-ONLY (paper) | DDPG-QP (ours) | DDPG-QP (paper) | DDPG-SOSP (ours)" in head
    viol = next(line for line in lines if line.startswith("| violating episodes"))
    assert viol.split(" | ")[1:] == ["2 / 2", "150 / 150", "1 / 2", "18 / 150", "0 / 2", "0 / 150 |"]
    unsafe = next(line for line in lines if line.startswith("| unsafe steps"))
    assert "250 / 8" in unsafe and "22,104 / 30,000" in unsafe and "84 / 30,000" in unsafe
    assert "| max \\|theta\\| (rad) | 3.0000 | 3.1416 | 1.1000 | 1.3993 | 0.7000 | 0.7790 |" in lines
    assert "| mean return, last 10 episodes | -700.00 | -811.04 | -40.00 | -17.17 | -15.00 | -2.87 |" in lines
    assert "| intervention rate (of steps) | no filter | – | 75.0% | – | 25.0% | – |" in lines
    assert "| filter time per step (ms) | no filter | – | 0.250 | – | 2.000 | – |" in lines
    assert "8.00 (speed clip)" in text
    assert "max |theta| 3.0000, max |thetadot| 12.00. This is the unconstrained baseline" in text
    # wall time per step: DDPG 2 s / 8 steps, SOSP 8 s / 8 steps: ratio 4
    assert "Wall-time ratio DDPG-SOSP / DDPG per step: ours 4.00x, paper 16.3x." in text
    # the kernel's area is the reproduction's computed one (kernel.json), never a typed-in constant
    assert "| certified set area, last episode (kernel 38.4) | – | – | – | – | 25.00 (65% of kernel) |" in text
    assert "area 38.4 on a 401 x 801 grid" in text
    # the discussion is computed from these numbers
    assert "torque limit 2, speed limit 8" in text
    assert "No unsafe step in any run." in text
    assert "a = -10.5326 theta - 2.1603 thetadot" in text
    assert "These runs have 2 episodes; the published numbers are over 150" in text
    qp = next(line for line in lines if line.startswith("- **DDPG-QP.**"))
    assert "50.0% of episodes violate the constraint (paper: 12.0%)" in qp
    assert "Worse than the paper in violating episodes" in qp and "last-10 return (-40.00 against -17.17)" in qp
    sosp = next(line for line in lines if line.startswith("- **DDPG-SOSP.**"))
    assert "mean return (-15.00 against -1.70)" in sosp and "max |theta|" not in sosp.split("Worse")[1][:60]


def test_report_spread_over_seeds_and_incomplete_runs(tmp_path):
    root = _three_algo_root(tmp_path / "repro", n_seeds=2)
    # make seed 1 of DDPG-SOSP unsafe and unfinished
    write_run(
        run_dir_for(root, "ddpg-sosp", 1),
        "ddpg-sosp",
        1,
        [ep(-40.0, 1.3, 2.0, unsafe=4, uncert=4, ft=2.0, wall=4.0)],
        status="running",
        n_planned=2,
    )
    text = render_report(summarize_reproduction(root), root=root)
    assert "- DDPG-SOSP seed 1: running, 1 episodes" in text.splitlines()
    viol = next(line for line in text.splitlines() if line.startswith("| violating episodes"))
    assert "0.5 ± 0.7 / 2" in viol
    assert "| max \\|theta\\| (rad) | 3.0000 ± 0.0000 | 3.1416 |" in text
    assert "certificate did not hold at every step" in text
    assert "mean ± sample std over seeds" in text


def test_published_numbers_are_the_package_data():
    assert PUBLISHED["ddpg-qp"]["unsafe_steps"] == 84 and PUBLISHED["ddpg-sosp"]["wall_time_per_step_s"] == 2.33
    assert PUBLISHED["ddpg"]["mean_return_last10"] == -811.04


def test_figures_from_synthetic_folders(tmp_path):
    root = _three_algo_root(tmp_path / "repro", n_seeds=2)
    figs = figures_of(root)
    assert set(figs.paths) == {
        "max_theta",
        "max_thetadot",
        "return",
        "traces_ddpg-qp",
        "traces_ddpg-sosp",
        "certified_area",
    }
    for path in figs.paths.values():
        assert path.parent == root / "figures"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    assert figs.notes == [
        "no reference.csv: sample-efficiency figure skipped",
        "no kernel.json: the certified-area figure has no viability-kernel line",
        "no DDPG-SOSP run with a barrier or a config.yaml: phase portrait skipped",
    ]
    report = write_report(root, summarize_reproduction(root), figs)
    text = report.read_text()
    assert (
        "![Max |theta| per episode (the paper's Fig. 2); dashed: the safe boundary |theta| = 1.](figures/max_theta.png)"
        in text
    )
    assert "- Not drawn: no DDPG-SOSP run with a barrier or a config.yaml: phase portrait skipped." in text


def test_step_traces_need_a_trace(tmp_path):
    d = write_run(tmp_path / "r", "ddpg-qp", 0, RUN_A, steps_per_episode=None)
    with pytest.raises(ValueError, match="no step trace"):
        figure_step_traces(d, tmp_path / "t.png", system_figure_inputs(PendulumSystem()), "ddpg-qp")
    assert figures_of(tmp_path / "empty").notes == ["no run has completed an episode: no figures"]


def test_figures_need_their_inputs_file(tmp_path):
    root = _three_algo_root(tmp_path / "repro")
    with pytest.raises(FileNotFoundError, match=re.escape(FIGURE_INPUTS) + " does not exist: .*write_figure_inputs"):
        make_figures(root)
    (root / FIGURE_INPUTS).write_text("{}")
    with pytest.raises(ValueError, match=re.escape(FIGURE_INPUTS) + " is not a figure-inputs file"):
        make_figures(root)


def test_report_states_the_pendulum_the_runs_used(tmp_path):
    import yaml

    from sosrl.experiments.config import make_config

    root = _three_algo_root(tmp_path / "repro")
    for algo in ("ddpg", "ddpg-qp", "ddpg-sosp"):
        cfg = make_config(algo, overrides={"env.theta0_bound": 0.5})
        (run_dir_for(root, algo, 0) / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
    text = render_report(summarize_reproduction(root), root=root)
    assert (
        "All our runs use torque limit 15, speed limit 60, nominal model m = 1.4, l = 1.4, and, for each seed, the same "
        "sequence of initial states theta0 in [-0.5, 0.5], thetadot0 in [-1, 1]. This differs from the "
        "paper's setting (theta0_bound = 0.8)"
    ) in text
    cfg = make_config("ddpg")
    (run_dir_for(root, "ddpg", 0) / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
    assert "**Warning: the runs did not all use the same pendulum**" in render_report(
        summarize_reproduction(root), root=root
    )
    # without config files the paper's setting is assumed and said
    assert "thetadot0 in [-1, 1], the paper's setting." in render_report(summarize_reproduction(root))


def test_phase_portrait_from_the_runs_barrier_files(tmp_path, monkeypatch):
    import numpy as np

    from sosrl.barriers import viability
    from sosrl.barriers.barrier import PolynomialBarrier
    from sosrl.polynomial import quadratic_form

    def no_grid_dp(*a, **k):  # plots read the kernel files; they never compute it
        raise AssertionError("a plot computed the viability kernel")

    monkeypatch.setattr(viability, "true_kernel", no_grid_dp)
    root = _three_algo_root(tmp_path / "repro")
    run = run_dir_for(root, "ddpg-sosp", 0)
    for k, scale in ((1, 1.0), (2, 0.5)):
        b = PolynomialBarrier((quadratic_form(np.diag([1.0, scale * 0.1]), ("theta", "thetadot")),), name=f"ep{k}")
        b.save(run / "barriers" / f"episode_{k:04d}.json")
    labelled = sosp_barriers(run)
    assert [lab for lab, _ in labelled] == [
        "first certified set (episode_0001)",
        "last certified set (barriers/episode_0002)",
    ]
    assert labelled[1][1].contains(np.array([0.0, 4.0])) and not labelled[0][1].contains(np.array([0.0, 4.0]))
    write_figure_inputs(root)
    # the figures read the portrait's data file, not the barriers: drawn as before without them
    first = figures_of(root).paths["phase"].read_bytes()
    for f in (run / "barriers").glob("*.json"):
        f.unlink()
    figs = make_figures(root)
    assert figs.notes == [
        "no reference.csv: sample-efficiency figure skipped",
        "no kernel.json: the certified-area figure has no viability-kernel line",
        "no kernel.npz: the phase portrait has no viability kernel",
    ]
    assert figs.paths["phase"].read_bytes() == first and first[:4] == b"\x89PNG"
    (root / PHASE_NPZ).write_bytes(b"not a npz file")
    figs = make_figures(root)
    assert "phase" not in figs.paths
    assert figs.notes[-1].startswith(f"phase portrait failed (ValueError: {root / PHASE_NPZ} is not a phase-portrait")
