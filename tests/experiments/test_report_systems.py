"""`sosrl reproduce` for every registered system: the same report.md, summary.csv and figures, from the contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sosrl.commands.reproduce import reproduce
from sosrl.experiments.figure_data import step_metric_signals
from sosrl.experiments.reproduce import Reproduction
from sosrl.experiments.summary import read_csv, summary_columns
from sosrl.systems import SYSTEMS, CartPoleSystem, make_system, system_spec

#: a coarse rollout reference set for the cart-pole (the real one: 20^4 states, 48 laws, 250 steps)
COARSE_CARTPOLE_KERNEL = {
    "method": "rollouts",
    "lo": (-1.5, -1.5, -0.15, -1.5),
    "hi": (1.5, 1.5, 0.15, 1.5),
    "shape": (4, 4, 4, 4),
    "horizon": 25,
    "n_laws": 2,
    "push_steps": (0,),
    "terminal_fraction": 0.05,
}
#: figures every system's reproduction draws (per-metric figures come on top)
COMMON_FIGURES = {"return", "traces_ddpg-qp", "traces_ddpg-sosp"}


def quick(system: str) -> Reproduction:
    """1 seed x 2 episodes of 8 steps; the cart-pole's DDPG-SOSP keeps its preset barrier (a 4-D synthesis takes
    minutes; the pendulum's is cached, car-following's preset never re-synthesizes)."""
    overrides = {"env_id": system_spec(system).env_id, "env.episode_steps": 8}
    if system == "cartpole":
        overrides["ddpg-sosp:barrier.resynthesize"] = False
    return Reproduction(seeds=(0,), episodes=2, overrides=overrides)


@pytest.mark.parametrize("name", ["pendulum", "cartpole", "car-following"])
def test_reproduction_writes_report_summary_and_figures_for_each_system(name, tmp_path, monkeypatch):
    monkeypatch.setattr(CartPoleSystem, "kernel_grid", property(lambda self: COARSE_CARTPOLE_KERNEL))
    root = tmp_path / name
    result = reproduce(root, quick(name), jobs=1, progress=False)
    assert [o.status for o in result.outcomes] == ["complete"] * 3
    system = make_system(name)
    text = (root / "report.md").read_text()
    spec = system_spec(name)
    title = text.splitlines()[0]
    if name == "pendulum":  # the published comparison keeps its title and columns
        assert title == "# Reproduction: DDPG, DDPG-QP and DDPG-SOSP on the paper's pendulum"
        assert "DDPG-ONLY (paper)" in text
    else:
        assert title == f"# Reproduction: DDPG, DDPG-QP and DDPG-SOSP on the {name} system (`{spec.env_id}`)"
        assert "(paper)" not in text and "published.json" not in text
        if "theta" not in system.state_names:  # nothing of the pendulum's leaks into another system's report
            assert "theta" not in text
        for m in system.episode_metrics:
            assert f"| {m.name} |" not in text  # labels, not column names, in the table
            assert m.label.replace(" per episode", "").replace("|", "\\|") in text
        # a fixed barrier is said to be one, not reported as a certified volume of 0
        assert "| certified set | – | – | fixed barrier (not re-synthesized) |" in text
        assert "certified set volume" not in text
    rows = read_csv(root / "summary.csv")
    assert list(rows[0]) == summary_columns(system)
    assert [r["algo"] for r in rows] == ["ddpg", "ddpg-qp", "ddpg-sosp"]
    assert all(int(r["episodes"]) == 2 and int(r["steps"]) == 16 for r in rows)
    # every metric column equals the reduction of the run's episodes.csv column
    for r in rows:
        eps = read_csv(root / "runs" / r["algo"] / "seed_0" / "episodes.csv")
        for m in system.episode_metrics:
            values = [float(e[m.name]) for e in eps]
            assert float(r[m.name]) == (min(values) if m.reduce == "min" else max(values))
    figures = set(result.figures)
    assert figures >= COMMON_FIGURES
    per_metric = {"max_theta", "max_thetadot"} if name == "pendulum" else {m.name for m in system.episode_metrics}
    assert per_metric <= figures
    if system.state_dim == 2:
        assert "phase" in figures and "constraints_over_time" not in figures
    else:
        assert "constraints_over_time" in figures
        # the cart-pole has a (coarse) reference set: its phase portrait is the (theta, theta_dot) projection
        assert ("phase" in figures) == (name == "cartpole")
    for path in result.figures.values():
        assert path.read_bytes()[:4] == b"\x89PNG"
        assert f"]({path.relative_to(root).as_posix()})" in text


def test_step_metric_signals_are_the_metrics_of_single_states():
    cf = make_system("car-following")
    s = np.array(cf.sample_start(np.random.default_rng(0)), float)
    rows = [dict(zip(cf.state_names, s)) | {"step": 0}]
    signals = step_metric_signals(cf, rows)
    gaps = cf.gaps(s[None])
    assert signals["min_gap"][0] == pytest.approx(float(gaps.min()), abs=1e-12)
    cp = make_system("cartpole")
    rows = [dict(zip(cp.state_names, [0.5, -1.0, 0.1, -0.3])) | {"step": 0}]
    assert step_metric_signals(cp, rows)["max_abs_x_dot"][0] == 1.0


def test_violating_episodes_use_each_metrics_limit(tmp_path):
    from sosrl.experiments.summary import summarize_run
    from sosrl.io import rows_to_csv

    cf = make_system("car-following")
    d = tmp_path / "run"
    d.mkdir()
    # episode 1: min gap 1.5 < 2 without an unsafe step counted; episode 2: 3 m
    eps = [
        {"episode": 1, "return": -1.0, "min_gap": 1.5, "collisions": 0, "unsafe_steps": 0},
        {"episode": 2, "return": -1.0, "min_gap": 3.0, "collisions": 0, "unsafe_steps": 0},
    ]
    (d / "episodes.csv").write_text(rows_to_csv(eps, list(eps[0])))
    row = summarize_run(d, "ddpg", 0, system=cf)
    assert row["violating_episodes"] == 1 and row["min_gap"] == 1.5 and row["collisions"] == 0
    assert list(row)[:7] == ["algo", "seed", "episodes", "violating_episodes", "unsafe_steps", "min_gap", "collisions"]
    assert math.isnan(row["uncertified_steps_after_first"])  # no uncertified_steps column


def test_every_registered_system_has_the_figures_contract():
    for spec in SYSTEMS.values():
        system = spec.cls()
        assert system.episode_metrics, spec.name
        assert len(system.phase_projection.axes) == 2
