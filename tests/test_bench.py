"""The filter benchmark command: runs, interleaves, and writes the documented JSON."""
import json

import numpy as np
import pytest

from sosrl.bench import KINDS, RebuiltTemplate, benchmark, make_filters
from sosrl.cli import main
from sosrl.models.learned import reference_model
from sosrl.systems.pendulum import PendulumSystem

#: the cvxpy-rebuilt program must reach the same optimum as the Drake template
OPT_TOL = 1e-5


def test_rebuilt_baseline_solves_the_same_programs():
    system = PendulumSystem()
    model, _data = reference_model(system, n_episodes=1, seed=2)
    filters = make_filters(system, model, "default", "clarabel")
    fast, slow = filters["sos"], filters["sos_rebuilt"]
    assert isinstance(slow._cert, RebuiltTemplate) and isinstance(slow._near, RebuiltTemplate)
    for s, a in [(np.array([0.2, 0.3]), 0.0), (np.array([0.2, 0.3]), 15.0), (np.array([-0.4, 1.0]), -15.0)]:
        r1, r2 = fast.certify(s, [a]), slow.certify(s, [a])
        assert r1.status == r2.status and r1.certified == r2.certified
        assert r1.action[0] == pytest.approx(r2.action[0], abs=1e-3)
        if "eps" in r1.extra:
            assert r1.extra["eps"] == pytest.approx(r2.extra["eps"], abs=OPT_TOL)


def test_benchmark_interleaves_all_filters():
    system = PendulumSystem()
    model, data = reference_model(system, n_episodes=1, seed=2)
    filters = make_filters(system, model, "default", "clarabel")
    res = benchmark(data["states"][:30], data["actions"][:30] * 3, filters, rebuilt_every=3, warmup=2)
    assert [len(res[k]["times_s"]) for k in KINDS] == [30, 30, 30, 10]
    assert all(t > 0 for k in KINDS for t in res[k]["times_s"])


def test_bench_command_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "filter", "--n", "40", "--json", str(out), "--rebuilt-every", "4"]) == 0
    data = json.loads(out.read_text())
    assert set(data) == {"passthrough", "qp", "sos", "sos_rebuilt"}
    for v in data.values():
        assert set(v) == {"n", "p50_ms", "p90_ms", "p99_ms"}
        assert 0 < v["p50_ms"] <= v["p90_ms"] <= v["p99_ms"]
    assert data["sos"]["n"] == 40 and data["sos_rebuilt"]["n"] == 10
    text = capsys.readouterr().out
    assert "OMP_NUM_THREADS=1" in text and "torch_threads=1" in text


def test_bench_command_rejects_bad_input(tmp_path):
    assert main(["bench", "filter", "--n", "0"]) == 2
    assert main(["bench", "filter", "--run", str(tmp_path / "missing")]) == 2


def test_bench_reads_a_run_folder(tmp_path):
    system = PendulumSystem()
    _, data = reference_model(system, n_episodes=1, seed=4)
    lines = ["episode,step,theta,thetadot,a_nom,action"]
    for k, (s, a) in enumerate(zip(data["states"], data["actions"])):
        lines.append(f"1,{k},{s[0]},{s[1]},{a[0]},{a[0]}")
    (tmp_path / "steps.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "b.json"
    assert main(["bench", "filter", "--run", str(tmp_path), "--n", "25", "--json", str(out),
                 "--rebuilt-every", "5"]) == 0
    assert json.loads(out.read_text())["sos"]["n"] == 25
