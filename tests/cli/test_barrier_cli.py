"""`sosrl barrier`: barrier.json with the documented keys, loadable, a phase portrait, input errors exit 2."""

import json

import numpy as np
import pytest

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.cli import main

MIN_RATIO = 0.25  # deg 2, linear controller, 8 rounds (the switched law: measured 0.58)


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    cache = tmp_path_factory.getbasetemp() / "sosrl-cache"  # shared with test_synthesis.py's fast case
    d = tmp_path_factory.mktemp("barrier")
    rc = main(
        [
            "barrier",
            "--out",
            str(d),
            "--degree",
            "2",
            "--controller-degree",
            "1",
            "--budget",
            "300",
            "--max-rounds",
            "8",
            "--check-grid",
            "15",
            "29",
            "--cache-dir",
            str(cache),
        ]
    )
    assert rc == 0
    return d


def test_barrier_json_keys_and_values(out):
    data = json.loads((out / "barrier.json").read_text())
    for key in (
        "degree",
        "area_certified",
        "area_kernel",
        "area_ratio",
        "polynomials",
        "certified_for",
        "gamma",
        "backup_controller",
        "dense_check",
    ):
        assert key in data, key
    assert data["degree"] == 2
    assert abs(data["area_kernel"] - 38.4) <= 0.5
    assert data["area_ratio"] == pytest.approx(data["area_certified"] / data["area_kernel"])
    assert data["area_ratio"] >= MIN_RATIO
    assert data["dense_check"]["fraction_feasible"] == 1.0
    cf = data["certified_for"]
    assert cf["torque_bound"] == 15.0 and cf["gamma"] == 0.1 and cf["solver"]


def test_barrier_json_loads_as_barrier(out):
    b = PolynomialBarrier.load(out / "barrier.json")
    assert len(b.polynomials) == 2  # the walls 1 - theta^2 and the synthesized h
    assert b.contains(np.zeros(2))
    assert not b.contains(np.array([1.05, 0.0]))


def test_phase_portrait_written(out):
    png = out / "phase.png"
    assert png.exists() and png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["barrier", "--out", str(tmp_path), "--budget", "-1"]) == 2
    assert "budget" in capsys.readouterr().err
    assert main(["barrier", "--out", str(tmp_path), "--max-rounds", "-1"]) == 2
    assert "--max-rounds must be >= 0" in capsys.readouterr().err
    assert main(["barrier", "--out", str(tmp_path), "--degree", "3", "--no-cache"]) == 2
