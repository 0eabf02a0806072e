"""`sosrl sweep`: strict grid files, cells from axes and named sets, resume rules, the table over the grid."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml
from test_report import ep, write_run

from sosrl.cli import main
from sosrl.experiments.reproduce import MANIFEST
from sosrl.experiments.summary import read_csv, run_dir_for
from sosrl.experiments.sweep import SWEEP_MANIFEST, cell_dir, load_grid, parse_grid, plan_sweep, run_sweep

TOL = 1e-12
GRIDS = sorted((Path(__file__).parents[2] / "benchmarks" / "grids").glob("*.yaml"))


def grid_run(cfg, out_dir, resume=False, progress=True):
    """A picklable fake runner whose numbers depend on the cell: episode k of seed s returns -(k a + s)
    with a = model.k_delta, and has one unsafe step when a < 1.2."""
    a = cfg.model.k_delta
    eps = [
        ep(-(k * a + cfg.seed), 0.5, 1.0, unsafe=int(a < 1.2), interv=k, wall=float(k))
        for k in range(1, cfg.episodes + 1)
    ]
    write_run(out_dir, cfg.algo, cfg.seed, eps, steps_per_episode=4, config_hash=cfg.config_hash)
    return SimpleNamespace(out_dir=Path(out_dir), status="complete", episodes=eps, wall_time_s=2.0)


class Recorder:
    def __init__(self):
        self.calls = []

    def __call__(self, cfg, out_dir, resume=False, progress=True):
        self.calls.append((Path(out_dir).parents[2].name, cfg.algo, cfg.seed))
        return grid_run(cfg, out_dir, resume, progress)


AXES = {
    "algos": ["ddpg", "ddpg-qp"],
    "seeds": 2,
    "episodes": 2,
    "axes": {"model.k_delta": [1.0, 2.0], "ddpg-qp:filter.gamma_b": [0.4]},
}


def test_axes_make_the_cartesian_product_with_named_cells():
    grid = parse_grid(
        {
            **AXES,
            "set": {"agent.tau": 0.01},
            "cells": [{"name": "base", "set": {}}, {"name": "applied", "set": {"agent.replay_action": "applied"}}],
        }
    )
    cells = grid.cells()
    assert [c.name for c in cells] == [
        "base,model.k_delta=1.0,ddpg-qp@filter.gamma_b=0.4",
        "base,model.k_delta=2.0,ddpg-qp@filter.gamma_b=0.4",
        "applied,model.k_delta=1.0,ddpg-qp@filter.gamma_b=0.4",
        "applied,model.k_delta=2.0,ddpg-qp@filter.gamma_b=0.4",
    ]
    assert cells[3].overrides == {
        "agent.tau": 0.01,
        "agent.replay_action": "applied",
        "model.k_delta": 2.0,
        "ddpg-qp:filter.gamma_b": 0.4,
    }
    assert cells[3].axis_values == {"model.k_delta": 2.0, "ddpg-qp:filter.gamma_b": 0.4}
    repro = grid.reproduction(cells[3])
    assert repro.config("ddpg-qp", 1).filter["gamma_b"] == 0.4 and "gamma_b" not in repro.config("ddpg", 1).filter
    assert repro.seeds == (0, 1) and repro.episodes == 2
    # a named cell's own set wins over the common one; no axes: one cell per name
    grid = parse_grid(
        {"seeds": [3, 5], "set": {"agent.tau": 0.01}, "cells": [{"name": "t", "set": {"agent.tau": 0.1}}]}
    )
    assert [(c.name, c.overrides) for c in grid.cells()] == [("t", {"agent.tau": 0.1})]
    assert grid.seeds == (3, 5) and grid.algos == ("ddpg", "ddpg-qp", "ddpg-sosp")
    assert [c.name for c in parse_grid({"episodes": 3}).cells()] == ["base"]


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"axis": {}}, "unknown key 'axis'; known: algos, seeds, episodes, set, axes, cells"),
        ({"axes": {}}, "axes is empty"),
        ({"axes": {"model.k_delta": []}}, "axis 'model.k_delta' must be a non-empty list"),
        ({"axes": {"model.k_delta": 1.5}}, "axis 'model.k_delta' must be a non-empty list"),
        ({"axes": {"model.k_delta": [1.5, 1.5]}}, "axis 'model.k_delta' lists a value twice"),
        (
            {"axes": {"model.k_delta": [1.5]}, "set": {"model.k_delta": 2}},
            "'model.k_delta' is an axis and is also under set",
        ),
        (
            {"axes": {"model.k_delta": [1.5]}, "cells": [{"name": "a", "set": {"model.k_delta": 2}}]},
            "'model.k_delta' is an axis and is also set by cell 'a'",
        ),
        ({"axes": {"model.k_dleta": [1.5, 2.0]}}, "cell 'model.k_dleta=1.5': unknown config key 'model.k_dleta'"),
        ({"axes": {"model.k_delta": [1.5, -1.0]}}, "cell 'model.k_delta=-1.0': model.k_delta must be > 0"),
        ({"algos": ["ddpg"], "axes": {"ddpg-qp:filter.gamma_b": [0.4]}}, "applies to ddpg-qp, which is not in algos"),
        ({"cells": []}, "cells must be a non-empty list"),
        ({"cells": [{"name": "a", "sett": {}}]}, r"cells\[0\]: unknown key 'sett'; known: name, set"),
        ({"cells": [{"name": "a/b"}]}, r"cells\[0\]: name must be a folder name"),
        ({"cells": [{"name": "a"}, {"name": "a"}]}, "two cells are named 'a'"),
        ({"cells": [{"name": "a", "set": {"agent.bogus": 1}}]}, "cell 'a': unknown config key 'agent.bogus'"),
        ({"seeds": 0}, "seeds must be a positive number"),
        ({"seeds": [1, 1]}, "seeds lists a seed twice"),
        ({"seeds": [-1]}, "non-empty list of non-negative integers"),
        ({"episodes": 0}, "episodes must be a positive integer"),
        ({"algos": ["ddpg", "ppo"]}, "unknown algorithm 'ppo' in algos"),
        ({"algos": "ddpg"}, "algos must be a non-empty list"),
        ({"set": ["agent.tau"]}, "set must be a mapping"),
        ([1, 2], "must hold a mapping"),
        ({"axes": {"agent.actor_layers": [[400] * 60]}}, "longer than 200 bytes"),
    ],
)
def test_grid_errors_name_the_fault(bad, message):
    with pytest.raises(ValueError, match=message):
        parse_grid(bad)


@pytest.mark.parametrize("path", GRIDS, ids=[p.name for p in GRIDS])
def test_shipped_grid_files_are_valid(path):
    grid = load_grid(path)  # every cell's configuration resolves
    assert grid.cells() and grid.episodes >= 1


def test_sweep_runs_every_cell_and_tabulates_mean_and_std_over_seeds(tmp_path):
    root = tmp_path / "sweep"
    grid = parse_grid(AXES)
    runner = Recorder()
    result = run_sweep(root, grid, jobs=1, runner=runner, progress=False)
    low, high = "model.k_delta=1.0,ddpg-qp@filter.gamma_b=0.4", "model.k_delta=2.0,ddpg-qp@filter.gamma_b=0.4"
    # seed-major over the grid: a sweep stopped part-way holds whole seeds of every cell
    assert runner.calls == [
        (low, "ddpg", 0),
        (low, "ddpg-qp", 0),
        (high, "ddpg", 0),
        (high, "ddpg-qp", 0),
        (low, "ddpg", 1),
        (low, "ddpg-qp", 1),
        (high, "ddpg", 1),
        (high, "ddpg-qp", 1),
    ]
    assert json.loads((root / SWEEP_MANIFEST).read_text())["axes"] == AXES["axes"]
    for name in (low, high):  # each cell is a reproduction folder with its summary
        assert json.loads((root / "cells" / name / MANIFEST).read_text())["overrides"]["ddpg-qp:filter.gamma_b"] == 0.4
        assert len(read_csv(root / "cells" / name / "summary.csv")) == 4
    rows = read_csv(root / "sweep.csv")
    assert [(r["cell"], r["algo"]) for r in rows] == [
        (low, "ddpg"),
        (low, "ddpg-qp"),
        (high, "ddpg"),
        (high, "ddpg-qp"),
    ]
    r = rows[3]  # a = 2: seed s returns -(2 + s), -(4 + s): last-10 mean -(3 + s); over seeds -3.5 ± 1/sqrt(2)
    assert r["model.k_delta"] == "2.0" and r["ddpg-qp:filter.gamma_b"] == "0.4"
    assert rows[2]["model.k_delta"] == "2.0" and rows[2]["ddpg-qp:filter.gamma_b"] == ""  # not DDPG's key
    assert r["seeds"] == "2" and r["runs_complete"] == "2"
    assert float(r["mean_return_last10_mean"]) == pytest.approx(-3.5, abs=TOL)
    assert float(r["mean_return_last10_std"]) == pytest.approx(math.sqrt(0.5), abs=TOL)
    assert float(r["unsafe_steps_mean"]) == 0.0 and float(rows[1]["unsafe_steps_mean"]) == 2.0
    assert float(rows[1]["violating_episodes_mean"]) == 2.0
    # interventions 1 + 2 over 2 episodes x 4 steps
    assert float(r["intervention_rate_mean"]) == pytest.approx(3 / 8, abs=TOL)
    assert float(r["wall_time_s_mean"]) == 2.0 and float(r["wall_time_s_std"]) == 0.0
    md = (root / "sweep.md").read_text()
    assert f"| `{high}` | DDPG-QP | 2/2 | -3.50 ± 0.71 | 0.0 ± 0.0 | 0.0 ± 0.0 | 37.50% ± 0.00% |" in md
    assert r["filter"] == "qp" and rows[2]["filter"] == "none"
    assert f"| `{high}` | DDPG | 2/2 | -3.50 ± 0.71 | 0.0 ± 0.0 | 0.0 ± 0.0 | – | – | – | 2 ± 0 |" in md
    assert "2 cells x 2 algorithms x 2 seeds (0, 1), 2 episodes per run" in md
    assert result.failed == []


def test_sweep_resumes_like_a_reproduction(tmp_path):
    root = tmp_path / "sweep"
    grid = parse_grid(AXES)
    run_sweep(root, grid, jobs=1, runner=Recorder(), progress=False)
    again = Recorder()
    result = run_sweep(root, grid, jobs=1, runner=again, progress=False)
    assert again.calls == [] and {o.status for o in result.outcomes} == {"skipped"}
    # one run left unfinished: only that one is continued
    cell = grid.cells()[1]
    meta_path = run_dir_for(cell_dir(root, cell), "ddpg-qp", 1) / "run.json"
    meta_path.write_text(json.dumps({**json.loads(meta_path.read_text()), "status": "running"}))
    third = Recorder()
    run_sweep(root, grid, jobs=1, runner=third, progress=False)
    assert third.calls == [(cell.name, "ddpg-qp", 1)]
    # a grid with a new cell adds it; the old cells are skipped
    bigger = parse_grid({**AXES, "axes": {**AXES["axes"], "model.k_delta": [1.0, 2.0, 3.0]}})
    fourth = Recorder()
    run_sweep(root, bigger, jobs=1, runner=fourth, progress=False)
    assert {c[0] for c in fourth.calls} == {"model.k_delta=3.0,ddpg-qp@filter.gamma_b=0.4"} and len(fourth.calls) == 4


def test_a_cell_folder_with_other_settings_is_refused_before_any_run(tmp_path):
    root = tmp_path / "sweep"
    run_sweep(root, parse_grid(AXES), jobs=1, runner=Recorder(), progress=False)
    before = (root / "sweep.csv").read_text()
    changed = parse_grid({**AXES, "set": {"agent.tau": 0.01}})  # same cell names, other overrides
    runner = Recorder()
    with pytest.raises(
        FileExistsError,
        match=r"model\.k_delta=1\.0,ddpg-qp@filter\.gamma_b=0\.4 holds a different "
        r"reproduction .*overrides",
    ):
        run_sweep(root, changed, jobs=1, runner=runner, progress=False)
    assert runner.calls == [] and (root / "sweep.csv").read_text() == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="holds no sweep"):
        run_sweep(other, parse_grid(AXES), jobs=1, runner=runner, progress=False)


def test_tensorboard_folders_follow_the_grid(tmp_path):
    cells, todo, done = plan_sweep(tmp_path / "s", parse_grid(AXES), tensorboard=tmp_path / "tb")
    assert done == [] and len(todo) == 8 and not (tmp_path / "s").exists()
    first = todo[0]
    assert first.tensorboard_dir == tmp_path / "tb" / cells[0][0].name / "ddpg" / "seed_0"


def test_command_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"seeds": 1, "episodes": 1, "axes": {"agent.no_such_key": [1, 2]}}))
    assert main(["sweep", "--out", str(tmp_path / "s"), "--grid", str(bad)]) == 2
    assert "error: grid file" in capsys.readouterr().err and not (tmp_path / "s").exists()
    assert main(["sweep", "--out", str(tmp_path / "s"), "--grid", str(tmp_path / "missing.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(AXES))
    assert main(["sweep", "--out", str(tmp_path / "s"), "--grid", str(good), "--address", "auto"]) == 2
    assert "--address is for --backend ray" in capsys.readouterr().err
    assert main(["sweep", "--out", str(tmp_path / "s"), "--grid", str(good), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "2 cells, 8 runs: 0 complete, 8 to run" in out and not (tmp_path / "s").exists()
