"""A system from a file outside the package, named `MODULE:NAME`: every entry point finds it (the CLI in a fresh
process, the process pool, `--resume`, `make_safe_env`, an entry point of an installed package)."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import sosrl
from sosrl.experiments.config import make_config
from sosrl.io import read_csv
from sosrl.systems import registry
from sosrl.systems.registry import system_spec

OUTSIDE = Path(__file__).parents[1] / "outside"
EXAMPLES = Path(__file__).parents[2] / "examples"
REF = "acc_classic:acc/AccClassic-v0"
#: small runs: 20 steps, the prior bound stated (the file declares no parameter box)
SMALL = ["--set", "env.episode_steps=20", "--set", "model.prior_bound=1.0", "--set", "agent.learning_starts=10"]


@pytest.fixture
def outside(monkeypatch):
    """The folder of the outside file as the working folder, as a user runs `sosrl` next to their file."""
    monkeypatch.chdir(OUTSIDE)
    monkeypatch.setattr(sys, "path", list(sys.path))  # the import may add the folder: undone after the test
    return OUTSIDE


def _sosrl(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sosrl.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def test_an_import_string_finds_the_system_and_records_its_module(outside):
    spec = system_spec("acc_classic:acc-classic")
    assert (spec.name, spec.env_id, spec.ref, spec.module) == ("acc-classic", "acc/AccClassic-v0", REF, "acc_classic")
    # the same system by its id, its class name and its recorded reference
    assert system_spec("acc_classic:acc/AccClassic-v0") is spec is system_spec("acc_classic:AccClassic")
    assert system_spec(REF) is spec and system_spec("acc-classic") is spec
    cfg = make_config("ddpg-qp", overrides={"env_id": "acc_classic:acc-classic"})
    assert cfg.env_id == REF and type(cfg.env).__name__ == "AccParams"
    # the package's own systems keep their plain ids
    assert system_spec("pendulum").ref == "sosrl/SafePendulum-v0" and system_spec("pendulum").module is None


def test_bad_import_strings_are_named_errors(outside):
    with pytest.raises(ValueError, match=r"system module 'no_such_module' cannot be imported"):
        system_spec("no_such_module:acc")
    with pytest.raises(ValueError, match=r"module 'acc_classic' registers no system 'nope'; it registers acc-classic"):
        system_spec("acc_classic:nope")
    with pytest.raises(ValueError, match=r"the import form is MODULE:NAME"):
        system_spec(":acc")
    with pytest.raises(ValueError, match=r"unknown system 'nope'; registered: .*pendulum .*MODULE:NAME"):
        system_spec("nope")


def test_the_cli_trains_and_resumes_an_outside_system_in_a_fresh_process(tmp_path):
    out = tmp_path / "run"
    args = ["train", "--system", "acc_classic:acc-classic", "--algo", "ddpg-qp", "--out", str(out), *SMALL]
    done = _sosrl([*args, "--episodes", "2"], OUTSIDE)
    assert done.returncode == 0, done.stderr
    assert yaml.safe_load((out / "config.yaml").read_text())["env_id"] == REF
    rows = read_csv(out / "episodes.csv")
    assert [r["episode"] for r in rows] == ["1", "2"] and "min_headway" in rows[0]
    # --resume re-imports the system from the recorded config and finds the run complete
    done = _sosrl([*args, "--episodes", "2", "--resume"], OUTSIDE)
    assert done.returncode == 0, done.stderr
    assert "2 episodes, complete" in done.stdout + done.stderr and read_csv(out / "episodes.csv") == rows
    # from another folder the module is not found: a named error, exit code 2, nothing written
    done = _sosrl([*args, "--episodes", "2", "--out", str(tmp_path / "other")], tmp_path)
    assert done.returncode == 2 and "system module 'acc_classic' cannot be imported" in done.stderr
    assert not (tmp_path / "other").exists()


def test_a_reproduction_of_the_tutorial_system_runs_in_pool_workers(tmp_path):
    """examples/acc.py in the narrow contract, from its own folder, two pool workers, all three algorithms."""
    root = tmp_path / "repro"
    args = ["reproduce", "--system", "acc:acc", "--out", str(root), "--jobs", "2", "--seeds", "1", "--episodes", "1"]
    done = _sosrl([*args, "--set", "env.episode_steps=20", "--set", "agent.learning_starts=10"], EXAMPLES)
    assert done.returncode == 0, done.stderr
    for algo in ("ddpg", "ddpg-qp", "ddpg-sosp"):
        run = root / "runs" / algo / "seed_0"
        assert yaml.safe_load((run / "config.yaml").read_text())["env_id"] == "acc:acc/Acc-v0"
        assert len(read_csv(run / "steps.csv")) == 20
    rows = {r["algo"]: r for r in read_csv(root / "summary.csv")}
    assert set(rows) == {"ddpg", "ddpg-qp", "ddpg-sosp"} and rows["ddpg-sosp"]["unsafe_steps"] == "0"


@pytest.mark.parametrize(
    ("system", "options"),
    [("acc_classic:acc-classic", {"model.prior_bound": 1.0}), ("acc:acc", {})],
    ids=["today's contract", "narrow contract"],
)
@pytest.mark.parametrize("flt", ["qp", "sos"])
def test_make_safe_env_takes_the_import_string(outside, system, options, flt):
    env = sosrl.make_safe_env(system, filter=flt, **{"env.episode_steps": 5, **options})
    obs, _info = env.reset(seed=0)
    assert obs.shape == (2,) and env.system.name == system.split(":")[1]
    for _ in range(5):
        obs, _r, _term, truncated, _info = env.step(np.array([0.0], np.float32))
    assert truncated and env.end_episode().steps == 5


def test_an_installed_packages_entry_point_registers_its_system(outside, monkeypatch, tmp_path):
    """An entry point `acc-entry = "plugin_module:AccEntry"` of group sosrl.systems: found by its name."""
    (tmp_path / "acc_entry_plugin.py").write_text(
        "from acc_classic import AccClassic\n\n\nclass AccEntry(AccClassic):\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = importlib.metadata.EntryPoint(name="acc-entry", value="acc_entry_plugin:AccEntry", group="sosrl.systems")
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group=None: [ep] if group == "sosrl.systems" else [])
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    try:
        spec = system_spec("acc-entry")
        assert spec.cls.__name__ == "AccEntry" and spec.env_id == "acc-entry-v0"
        assert spec.ref == "acc_entry_plugin:acc-entry-v0" and system_spec(spec.ref) is spec
    finally:
        registry.SYSTEMS.pop("acc-entry", None)
