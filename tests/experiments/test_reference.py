"""The reference controller and the reproduction's yardstick files: known answers, files, summary, report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml
from test_report import _three_algo_root, ep, figures_of, write_run

from sosrl.experiments.config import make_config
from sosrl.experiments.reference import (
    evaluate_reference,
    load_kernel,
    load_reference_summary,
    rollout,
    rollout_return,
    write_kernel,
)
from sosrl.experiments.report import per_run_table, render_report
from sosrl.experiments.summary import (
    episodes_within_factor,
    moving_mean,
    read_csv,
    run_dir_for,
    summarize_reproduction,
)
from sosrl.systems.pendulum import PendulumSystem

TOL = 1e-12
#: the LQR gain of the paper's pendulum ("gain about [19.69, 5.26]")
PAPER_GAIN = (19.69, 5.26)
GAIN_TOL = 0.01


def test_pendulum_reference_is_the_lqr_of_the_true_plant_with_the_rewards_weights():
    system = PendulumSystem()
    pi = system.reference_controller()
    np.testing.assert_allclose(pi.K[0], PAPER_GAIN, atol=GAIN_TOL)
    # the weights are the reward's: reward = -(x' Q x + u' R u) (theta inside (-pi, pi), u inside the box)
    Q, R = np.diag(system.reference_weights[0]), np.diag(system.reference_weights[1])
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u = rng.uniform([-3, -8], [3, 8]), rng.uniform(-15, 15, 1)
        assert system.reward(x, u) == pytest.approx(-(x @ Q @ x + u @ R @ u), rel=1e-12)
    # the linearisation is the Jacobian of the exact env step at the upright (central differences)
    A, B = system.linearization()
    h = 1e-6
    for j in range(2):
        d = np.zeros(2)
        d[j] = h
        col = (system.true_step(d, [0.0]) - system.true_step(-d, [0.0])) / (2 * h)
        np.testing.assert_allclose(A[:, j], col, atol=1e-8)
    np.testing.assert_allclose(
        B[:, 0], (system.true_step([0, 0], [h]) - system.true_step([0, 0], [-h])) / (2 * h), atol=1e-8
    )


def test_reference_return_from_a_small_start_is_the_riccati_cost():
    """Where nothing saturates and sin(theta) ~ theta, the episode's cost is x0' P x0 (infinite horizon)."""
    from sosrl.control import dlqr

    system = PendulumSystem()
    A, B = system.linearization()
    _, P = dlqr(A, B, np.diag(system.reference_weights[0]), np.diag(system.reference_weights[1]))
    x0 = np.array([0.01, -0.02])
    ret, unsafe = rollout_return(system, system.reference_controller(), x0, 200)
    assert ret == pytest.approx(-(x0 @ P @ x0), rel=1e-3)  # sin(0.01) = 0.01 (1 - 1.7e-5)
    assert unsafe == 0
    # from the start box's worst corner the law saturates at the torque limit
    assert system.reference_controller()(np.array([0.8, 1.0]))[0] == -15.0


def _run_with_starts(root, algo, seed, starts, episode_steps=20):
    cfg = make_config(algo, seed=seed, episodes=len(starts), overrides={"env.episode_steps": episode_steps})
    d = write_run(
        run_dir_for(root, algo, seed),
        algo,
        seed,
        [ep(-5.0 * (k + 1), 0.5, 1.0, start_theta=th, start_thetadot=w) for k, (th, w) in enumerate(starts)],
    )
    (d / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
    return d


STARTS = [(0.3, -0.5), (-0.7, 0.9), (0.05, 0.0)]


def test_reference_files_from_the_runs_starts(tmp_path):
    root = tmp_path / "repro"
    _run_with_starts(root, "ddpg", 0, STARTS)
    _run_with_starts(root, "ddpg-sosp", 0, STARTS)
    _run_with_starts(root, "ddpg-sosp", 1, STARTS[:2])
    summary = evaluate_reference(root)
    system = PendulumSystem()
    expected = {
        s: [rollout_return(system, system.reference_controller(), np.array(x), 20)[0] for x in starts]
        for s, starts in ((0, STARTS), (1, STARTS[:2]))
    }
    rows = read_csv(root / "reference.csv")
    assert [(int(r["seed"]), int(r["episode"])) for r in rows] == [(0, 1), (0, 2), (0, 3), (1, 1), (1, 2)]
    assert list(rows[0]) == [
        "seed",
        "episode",
        "start_theta",
        "start_thetadot",
        "return",
        "unsafe_steps",
        "max_abs_theta",
        "max_abs_thetadot",
    ]
    got = [float(r["return"]) for r in rows]
    np.testing.assert_allclose(got, expected[0] + expected[1], rtol=TOL)
    data = load_reference_summary(root)
    assert data["starts_agree"] and summary.starts_agree
    assert data["mean_return"] == pytest.approx(np.mean(expected[0] + expected[1]), abs=TOL)
    assert data["seeds"]["1"]["mean_return_last10"] == pytest.approx(np.mean(expected[1]), abs=TOL)
    assert data["mean_return_last10"] == pytest.approx((np.mean(expected[0]) + np.mean(expected[1])) / 2, abs=TOL)
    assert data["episode_steps"] == 20 and data["controller"] == "saturated LQR of the true plant"
    # the episode metrics of every rollout, reduced as over a run: the largest |theta| of the post-step states
    worst = max(abs(rollout(system, system.reference_controller(), np.array(x), 20)[2][:, 0]).max() for x in STARTS)
    assert data["metrics"]["max_abs_theta"] == pytest.approx(worst, abs=TOL)
    assert max(float(r["max_abs_theta"]) for r in rows) == pytest.approx(worst, abs=TOL)
    assert data["method"] == "saturated LQR of the true plant"
    # the summary's reference columns: the same starts, the gap, and the run's own last 10 episodes
    srows = {(r["algo"], r["seed"]): r for r in summarize_reproduction(root)}
    r = srows[("ddpg-sosp", 0)]
    assert r["reference_return_last10"] == pytest.approx(np.mean(expected[0]), abs=TOL)
    assert r["return_gap_last10"] == pytest.approx(-10.0 - np.mean(expected[0]), abs=TOL)  # returns -5, -10, -15
    assert math.isnan(r["episodes_to_2x_reference"])  # -15 is far from 2x the reference


def test_a_start_that_differs_between_algorithms_is_flagged(tmp_path):
    root = tmp_path / "repro"
    _run_with_starts(root, "ddpg", 0, STARTS)
    _run_with_starts(root, "ddpg-qp", 0, [STARTS[0], (0.1, 0.1), STARTS[2]])
    assert not evaluate_reference(root).starts_agree
    text = render_report(summarize_reproduction(root), root=root)
    assert "the algorithms of a seed did not all start from the same states" in text


def test_no_config_no_reference(tmp_path):
    root = _three_algo_root(tmp_path / "repro")
    assert evaluate_reference(root) is None and not (root / "reference.csv").exists()
    assert "No reference returns" in render_report(summarize_reproduction(root), root=root)


@pytest.mark.parametrize(
    "returns, reference, window, expected",
    [
        ([-10, -10, -10, -2, -2, -2], [-1.5] * 6, 1, 4.0),  # -2 >= 2 x -1.5 from episode 4 on
        ([-10, -10, -10, -6, -2, -2], [-1.5] * 6, 1, 5.0),
        ([-10, -10, -10, -2, -2, -2], [-1.5] * 6, 2, 5.0),  # moving means -10 -10 -10 -6 -2 -2
        ([-2, -2, -10], [-1.5] * 3, 1, math.nan),  # the last window is not within 2x
        ([-2, -10, -2], [-1.5] * 3, 1, 3.0),  # stays: only the episodes after the last miss
        ([-1.0, -1.0], [-1.5, -0.4], 1, math.nan),  # per-episode reference: -1 < 2 x -0.4 at the end
        ([-1.0, -1.0], [-0.4, -1.5], 1, 2.0),
    ],
)
def test_episodes_within_factor_known_answers(returns, reference, window, expected):
    got = episodes_within_factor(returns, reference, 2.0, window)
    assert (math.isnan(got) and math.isnan(expected)) or got == expected


def test_moving_mean_and_length_check():
    assert moving_mean([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]
    with pytest.raises(ValueError, match="2 returns but 3 reference"):
        episodes_within_factor([-1.0, -1.0], [-1.0] * 3)


def test_per_run_table_shows_no_filter_metrics_for_ddpg(tmp_path):
    root = _three_algo_root(tmp_path / "repro")
    rows = summarize_reproduction(root)
    table = per_run_table(rows)
    ddpg = next(line for line in table if line.startswith("| DDPG |"))
    qp = next(line for line in table if line.startswith("| DDPG-QP |"))
    assert ddpg.split(" | ")[-2] == "–"  # uncertified: no filter, not "100.0%"
    assert qp.split(" | ")[-2] == "25.0%"  # 2 uncertified of 8 steps


def test_report_states_the_reference_and_each_gap(tmp_path):
    root = tmp_path / "repro"
    for algo, rets in (("ddpg", [-500.0, -400.0]), ("ddpg-sosp", [-8.0, -3.0])):
        write_run(
            run_dir_for(root, algo, 0), algo, 0, [ep(r, 0.5, 1.0, start_theta=0.1, start_thetadot=0.0) for r in rets]
        )
    (root / "reference.csv").write_text(
        "seed,episode,start_theta,start_thetadot,return,unsafe_steps\n0,1,0.1,0.0,-2.0,0\n0,2,0.1,0.0,-1.0,0\n"
    )
    (root / "reference.json").write_text(
        json.dumps(
            {
                "controller": "saturated LQR of the true plant",
                "gain": [[19.69, 5.26]],
                "episode_steps": 200,
                "seeds": {"0": {}},
                "mean_return": -1.5,
                "mean_return_last10": -1.5,
                "unsafe_steps": 0,
                "starts_agree": True,
            }
        )
    )
    text = render_report(summarize_reproduction(root), root=root)
    assert "**saturated LQR of the true plant**, gain K = [19.69, 5.26]" in text
    assert "mean return **-1.500** per episode" in text
    lines = text.splitlines()
    assert "| gap (ours - reference) | -448.50 | -4.00 |" in lines
    assert "| cost ratio (ours / reference) | 300.00x | 3.67x |" in lines
    # SOSP: moving means -8, -5.5 against 2 x (-2, -1.5) = -4, -3: never within 2x
    assert (
        "| episodes until the return stays within 2x of the reference | never (0 / 1 seeds) | never (0 / 1 seeds) |"
        in lines
    )
    figs = figures_of(root)
    assert figs.paths["sample_efficiency"].read_bytes()[:4] == b"\x89PNG"


def test_kernel_files_are_written_once_and_read_by_plots_and_report(tmp_path, monkeypatch):
    from sosrl.barriers import viability

    root = tmp_path / "repro"
    _run_with_starts(root, "ddpg-sosp", 0, STARTS)
    calls = []

    def small_kernel(system, grid=None, cache=None):
        calls.append(system.name)
        g = viability.GridSpec((-1.0, -3.0), (1.0, 3.0), (5, 7), 3)
        mask = np.zeros((5, 7), bool)
        mask[1:4, 2:5] = True
        return viability.ViabilityKernel(g, mask, float(mask.sum() * g.cell_volume), 3)

    monkeypatch.setattr(viability, "true_kernel", small_kernel)
    info = write_kernel(root)
    cell = viability.GridSpec((-1.0, -3.0), (1.0, 3.0), (5, 7), 3).cell_volume
    assert calls == ["pendulum"] and info["area"] == pytest.approx(9 * cell, abs=TOL)
    k = load_kernel(root)
    assert k.mask.shape == (5, 7) and k.mask.sum() == 9 and k.area == info["area"]
    assert np.array_equal(k.axis(0), np.linspace(-1, 1, 5))
    text = render_report(summarize_reproduction(root), root=root)
    assert f"area {info['area']:.1f} on a 5 x 7 grid" in text
