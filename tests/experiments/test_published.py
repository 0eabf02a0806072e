"""The published numbers are package data with their provenance, and the report prints exactly those numbers."""

from __future__ import annotations

import json
from importlib import resources

import pytest

from sosrl.experiments import paper
from sosrl.experiments.formatting import fmt_value
from sosrl.experiments.report import render_report
from sosrl.experiments.summary import IDENTIFIERS, SUMMARY_COLUMNS
from sosrl.systems import PendulumSystem

ALGOS = ("ddpg", "ddpg-qp", "ddpg-sosp")


def _file() -> dict:
    """The package data as installed, read without the loader."""
    return json.loads(resources.files("sosrl").joinpath("data/published.json").read_text(encoding="utf-8"))


def _rows() -> list[dict]:
    """One complete run per algorithm with round numbers (none of them equal to a published one)."""
    rows = []
    for k, algo in enumerate(ALGOS):
        row = {c: 0.0 for c in SUMMARY_COLUMNS if c not in IDENTIFIERS}
        row.update(algo=algo, seed=0, status="complete", episodes=150, steps=30_000, recipe="td3-proposal")
        row.update(mean_return=-10.0 - k, mean_return_last10=-5.0 - k, max_abs_theta=0.5, max_abs_thetadot=2.0)
        row.update(wall_time_s=100.0 * (k + 1), wall_time_per_step_s=(k + 1) / 300.0)
        rows.append(row)
    return rows


def test_package_data_names_its_source_and_how_it_was_read():
    entry = _file()["systems"]["pendulum"]
    assert entry["paper"]["year"] == 2022 and "Sum-of-Square Programming" in entry["paper"]["title"]
    assert entry["paper"]["authors"] == ["Hejun Huang", "Zhenglong Li", "Dongkun Han"]
    repos = [c["repository"] for c in entry["code"]]
    assert repos == ["github.com/Wogwan/CCTA2022_SafeRL", "github.com/rcheng805/RL-CBF"]
    assert any("first 150 episodes" in line for line in entry["how_read"])
    assert entry["episodes"] * 200 == entry["steps"] == 30_000
    assert set(entry["results"]) == set(ALGOS)
    assert paper.PUBLISHED_SOURCE == "sosrl/data/published.json"


def test_the_module_constants_are_the_package_data():
    entry = _file()["systems"]["pendulum"]
    assert paper.load_published() == _file()["systems"]
    assert entry["results"] == paper.PUBLISHED
    assert entry["episodes"] == paper.PUBLISHED_EPISODES and entry["steps"] == paper.PUBLISHED_STEPS
    assert entry["task"] == paper.PAPER_ENV
    assert {"pendulum": entry["results"]} == paper.PUBLISHED_BY_SYSTEM
    assert paper.has_published("pendulum") and not paper.has_published("cartpole")


def test_the_report_prints_every_published_number_of_the_file():
    entry = _file()["systems"]["pendulum"]
    text = render_report(_rows(), system=PendulumSystem())
    lines = text.splitlines()
    assert "Paper: sosrl/data/published.json, the first 150 episodes of each published run (one run each)." in text
    head = next(line for line in lines if line.startswith("| metric"))
    for algo in ALGOS:
        assert f"{entry['results'][algo]['label']} (paper)" in head
    checked = 0
    for metric, label, kind in paper.TABLE_ROWS:
        row = next(line for line in lines if line.startswith(f"| {label} |"))
        paper_cells = row.strip("| ").split(" | ")[2::2]  # metric, then (ours, paper) per algorithm
        for algo, cell in zip(ALGOS, paper_cells, strict=True):
            res = entry["results"][algo]
            if metric in entry["notes"].get(algo, {}):
                expected = entry["notes"][algo][metric]
            elif metric in res:
                expected = fmt_value(res[metric], kind)
                expected += {"count_of_episodes": " / 150", "count_of_steps": " / 30,000"}.get(kind, "")
            else:
                expected = "–"
            assert cell == expected, (metric, algo)
            checked += metric in res
    assert checked == 3 * 8  # every published metric of every algorithm has a cell
    law = entry["published_runs"]["ddpg-sosp"]["applied_law"]
    assert f"a = {law['theta']:g} theta - {-law['thetadot']:g} thetadot" == "a = -10.5326 theta - 2.1603 thetadot"
    assert "a = -10.5326 theta - 2.1603 thetadot" in text
    assert "Wall-time ratio DDPG-SOSP / DDPG per step: ours 3.00x, paper 16.3x." in text


def test_an_incomplete_file_is_refused_by_name(monkeypatch, tmp_path):
    data = _file()
    del data["systems"]["pendulum"]["results"]["ddpg-qp"]["unsafe_steps"]
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "published.json").write_text(json.dumps(data))
    monkeypatch.setattr(paper.resources, "files", lambda package: tmp_path)
    with pytest.raises(ValueError, match=r"sosrl/data/published.json: pendulum results of 'ddpg-qp' lack unsafe_steps"):
        paper.load_published()
    del data["systems"]["pendulum"]["how_read"]
    (tmp_path / "data" / "published.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"system 'pendulum' lacks how_read"):
        paper.load_published()
