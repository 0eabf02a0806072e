"""Every script in examples/ runs on short episodes and reports what the filtered env recorded."""

from __future__ import annotations

import os
import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
STEPS = 40
SUMMARY = re.compile(r"summary: (\d+) episodes, filter (\w+), unsafe steps (\d+), interventions (\d+)")


def run_example(name: str, argv: list[str], capsys):
    """Call the example's main(argv); returns (its SafeEnv, the printed summary's numbers)."""
    main = runpy.run_path(str(EXAMPLES / name), run_name="example")["main"]
    env = main(argv)
    found = SUMMARY.findall(capsys.readouterr().out)
    assert len(found) == 1, found
    episodes, flt, unsafe, interventions = found[0]
    return env, (int(episodes), flt, int(unsafe), int(interventions))


def test_every_example_has_a_test():
    # acc.py is the tutorial's system file: tests/systems/test_contract.py, test_outside_system.py and test_units.py run it
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == ["acc.py", "custom_loop.py", "sb3_td3.py"]


@pytest.mark.parametrize("name", ["custom_loop.py", "sb3_td3.py"])
def test_example_keeps_the_sos_filtered_pendulum_safe_and_reports_its_records(name, capsys):
    env, (episodes, flt, unsafe, interventions) = run_example(
        name, ["--episodes", "2", "--set", f"env.episode_steps={STEPS}"], capsys
    )
    rows = env.episode_rows
    assert (episodes, flt, len(rows)) == (2, "sos", 2)
    assert [u.steps for u in env.updates] == [STEPS, STEPS]  # every episode got its between-episode update
    assert env.updates[-1].gp_points == len(env.model.data) == 2 * STEPS
    assert env.model.source == "gp"
    assert unsafe == sum(r["unsafe_steps"] for r in rows) == 0
    assert interventions == sum(r["intervention_steps"] for r in rows)


def test_the_custom_loops_policy_is_unsafe_without_a_filter_and_the_filter_intervenes(capsys):
    _, (_, _, unsafe, interventions) = run_example(
        "custom_loop.py", ["--episodes", "1", "--filter", "none", "--set", f"env.episode_steps={STEPS}"], capsys
    )
    assert unsafe > 0 and interventions == 0  # the destabilising law leaves |theta| <= 1 within 40 steps
    _, (_, _, unsafe, interventions) = run_example(
        "custom_loop.py", ["--episodes", "1", "--filter", "qp", "--set", f"env.episode_steps={STEPS}"], capsys
    )
    assert unsafe == 0 and interventions > 0


def test_example_runs_as_a_script():
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES.parent / "src"), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "custom_loop.py"),
            "--episodes",
            "1",
            "--filter",
            "none",
            "--set",
            "env.episode_steps=10",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    found = SUMMARY.findall(out.stdout)
    assert [f[:2] for f in found] == [("1", "none")]
    assert "episode 1: 10 steps" in out.stdout
