"""The filter benchmark command: runs, interleaves, and writes the documented JSON."""

import json

import numpy as np
import pytest

from sosrl.barriers import PolynomialBarrier, load_preset
from sosrl.bench import (
    BOUNDARY_DEPTH,
    BOUNDARY_KINDS,
    KINDS,
    RebuiltTemplate,
    benchmark,
    boundary_states,
    default_rebuilt_every,
    make_filters,
    training_barrier,
)
from sosrl.cli import main
from sosrl.io import CACHE_ENV
from sosrl.models.factories import reference_model
from sosrl.polynomial import Polynomial
from sosrl.systems.pendulum import PendulumSystem

#: the keys of one JSON entry
ENTRY_KEYS = {"n", "p50_ms", "p90_ms", "p99_ms", "intervention_fraction", "certified_fraction", "statuses"}


@pytest.fixture(scope="module")
def bench_cache(tmp_path_factory):
    """A cache folder for this module: the training barrier is synthesized once and then read back."""
    path = tmp_path_factory.mktemp("bench-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(path))
        yield path


#: the cvxpy-rebuilt program must reach the same optimum as the Drake template
OPT_TOL = 1e-5


def test_rebuilt_baseline_solves_the_same_programs():
    system = PendulumSystem()
    model, _data = reference_model(system, n_episodes=1, seed=2)
    filters = make_filters(system, model, "default", "clarabel")
    closed, fast, slow = filters["sos"], filters["sos_sdp"], filters["sos_rebuilt"]
    assert isinstance(slow.core.certify_program, RebuiltTemplate) and isinstance(
        slow.core.nearest_program, RebuiltTemplate
    )
    for s, a in [(np.array([0.2, 0.3]), 0.0), (np.array([0.2, 0.3]), 15.0), (np.array([-0.4, 1.0]), -15.0)]:
        r0, r1, r2 = closed.certify(s, [a]), fast.certify(s, [a]), slow.certify(s, [a])
        assert r0.status == r1.status == r2.status and r0.certified == r1.certified == r2.certified
        assert r1.action[0] == pytest.approx(r2.action[0], abs=1e-3)
        assert r0.action[0] == pytest.approx(r1.action[0], abs=1e-3)
        if "eps" in r1.extra:
            assert r1.extra["eps"] == pytest.approx(r2.extra["eps"], abs=OPT_TOL)
            assert r0.extra["eps"] == pytest.approx(r1.extra["eps"], abs=OPT_TOL)  # closed form = SDP optimum


def test_benchmark_interleaves_all_filters():
    system = PendulumSystem()
    model, data = reference_model(system, n_episodes=1, seed=2)
    filters = make_filters(system, model, "default", "clarabel")
    res = benchmark(data["states"][:30], data["actions"][:30] * 3, filters, rebuilt_every=3, warmup=2)
    assert [len(res[k]["times_s"]) for k in KINDS] == [30, 30, 30, 30, 30, 10]
    assert all(t > 0 for k in KINDS for t in res[k]["times_s"])
    # the same decisions with either step-2 method
    assert res["sos"]["certified"] == res["sos_search"]["certified"] == res["sos_sdp"]["certified"] == 30
    assert res["sos"]["intervened"] == res["sos_search"]["intervened"] == res["sos_sdp"]["intervened"] > 0
    assert sum(res["sos"]["paths"].values()) == res["sos"]["statuses"]["nearest"]


def test_training_barrier_is_synthesized_once_and_cached(bench_cache):
    system = PendulumSystem()
    model, _ = reference_model(system, n_episodes=1, seed=0)  # what `bench filter --n 40` uses
    b1, note1 = training_barrier(system, model)
    assert "synthesized" in note1 and len(list((bench_cache / "bench").glob("training_barrier_*.json"))) == 1
    b2, note2 = training_barrier(system, model)
    assert "cached" in note2 and b2.to_json()["polynomials"] == b1.to_json()["polynomials"]
    # the ddpg-sosp preset's barrier: walls at rate 1 and a quadratic h, switched backup law
    assert len(b1.polynomials) == 2 and b1.degree == 2 and b1.gammas == (1.0, 0.1)
    assert b1.certified_for["backup_law"].startswith("switched")


def test_boundary_states_sit_inside_the_boundary_and_push_outward():
    system = PendulumSystem()
    model, _ = reference_model(system, n_episodes=1, seed=2)
    barrier = load_preset("pendulum-warm-switched", PendulumSystem())
    S, A = boundary_states(barrier, system, model, 60, np.random.default_rng(0))
    assert S.shape == (60, 2) and A.shape == (60, 1)
    assert np.all(barrier.value(S) >= 0)
    centre = np.zeros(2)
    beyond = centre + (S - centre) * (1.0 + 2.0 * BOUNDARY_DEPTH)  # a little further out along each ray
    assert np.mean(barrier.value(beyond) < 0) >= 0.9
    assert np.all(np.abs(A) >= 0.25 * 15.0 - 1e-9) and np.all(np.abs(A) <= 15.0)
    sos = make_filters(system, model, barrier, "clarabel", rebuilt=False)["sos"]
    assert np.mean([sos.certify(s, a).intervened for s, a in zip(S, A)]) > 0.5
    nowhere = PolynomialBarrier((Polynomial.from_terms({(0, 0): -1.0}, ("theta", "thetadot")),))
    with pytest.raises(ValueError, match="start box's centre"):
        boundary_states(nowhere, system, model, 5, np.random.default_rng(0))


def test_boundary_states_with_several_uncertainty_directions():
    from sosrl.systems import CartPoleSystem

    system = CartPoleSystem()
    model, _ = reference_model(system, n_episodes=1, seed=2)
    assert system.uncertainty_dim == 4
    barrier = load_preset("scg-ellipsoid", system)
    S, A = boundary_states(barrier, system, model, 20, np.random.default_rng(0))
    assert S.shape == (20, 4) and A.shape == (20, 1)
    assert np.all(barrier.value(S) >= 0)
    beyond = S * (1.0 + 2.0 * BOUNDARY_DEPTH)  # the start box is centred at the origin
    assert np.mean(barrier.value(beyond) < 0) >= 0.9
    assert np.all(np.abs(A) >= 0.25 * 10.0 - 1e-9) and np.all(np.abs(A) <= 10.0)


def test_bench_command_writes_json(tmp_path, capsys, bench_cache):
    out = tmp_path / "bench.json"
    assert main(["bench", "filter", "--n", "40", "--json", str(out), "--rebuilt-every", "4"]) == 0
    data = json.loads(out.read_text())
    boundary = {f"{k}_boundary" for k in BOUNDARY_KINDS}
    assert set(data) == {"passthrough", "qp", "sos", "sos_search", "sos_sdp", "sos_rebuilt", "settings"} | boundary
    for k, v in data.items():
        if k == "settings":
            continue
        assert set(v) >= ENTRY_KEYS
        assert 0 < v["p50_ms"] <= v["p90_ms"] <= v["p99_ms"]
        assert sum(v["statuses"].values()) == v["n"]
    assert data["sos"]["n"] == 40 and data["sos_rebuilt"]["n"] == 10 and data["sos_boundary"]["n"] == 40
    # the boundary set with the training barrier is intervention-heavy, and every SOS action there is certified
    assert data["sos_boundary"]["intervention_fraction"] > 0.5
    assert data["sos_boundary"]["certified_fraction"] == 1.0
    assert data["passthrough_boundary"]["intervention_fraction"] == 0.0
    assert "ddpg-sosp training barrier" in data["settings"]["boundary_barrier"]
    assert data["settings"]["OMP_NUM_THREADS"] == "1"
    text = capsys.readouterr().out
    assert "OMP_NUM_THREADS=1" in text and "torch_threads=1" in text and "sos_boundary / qp_boundary" in text


def test_bench_command_default_set_only(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "filter", "--n", "20", "--boundary-n", "0", "--rebuilt-every", "10", "--json", str(out)]) == 0
    assert set(json.loads(out.read_text())) == {
        "passthrough",
        "qp",
        "sos",
        "sos_search",
        "sos_sdp",
        "sos_rebuilt",
        "settings",
    }


def test_bench_command_rejects_bad_input(tmp_path):
    assert main(["bench", "filter", "--n", "0"]) == 2
    assert main(["bench", "filter", "--run", str(tmp_path / "missing")]) == 2
    assert main(["bench", "filter", "--boundary-n", "-1"]) == 2
    assert main(["bench", "filter", "--boundary-barrier", "no-such-barrier"]) == 2


# the car-following variant reads a run folder as the pendulum's does, with a longer run: the slow tier
@pytest.mark.parametrize("name", ["pendulum", pytest.param("car-following", marks=pytest.mark.slow)])
def test_bench_reads_a_run_folder(tmp_path, name):
    # car-following states no parameter-box prior: the bench's model takes the default prior bound there
    from sosrl.systems import make_system

    system = make_system(name)
    _, data = reference_model(system, n_episodes=1, seed=4)
    lines = [",".join(["episode", "step", *system.state_names, "a_nom", "action"])]
    for k, (s, a) in enumerate(zip(data["states"], data["actions"])):
        lines.append(",".join(map(str, [1, k, *s, a[0], a[0]])))
    (tmp_path / "steps.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "b.json"
    assert (
        main(
            [
                "bench",
                "filter",
                "--system",
                name,
                "--run",
                str(tmp_path),
                "--n",
                "10",
                "--json",
                str(out),
                "--rebuilt-every",
                "5",
                "--boundary-n",
                "0",
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["sos"]["n"] == 10 and data["sos_rebuilt"]["n"] == 2
    assert data["settings"]["default_set"].startswith(f"10 states from steps.csv of {tmp_path}")


def test_bench_command_times_at_most_the_default_number_of_rebuilt_solves(tmp_path):
    # 450 states: the default stride ceil(450 / 200) = 3 times 150 of them, every third in order
    assert default_rebuilt_every(450) == 3 and default_rebuilt_every(200) == 1
    out = tmp_path / "b.json"
    assert main(["bench", "filter", "--n", "450", "--boundary-n", "0", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["sos"]["n"] == 450 and data["sos_rebuilt"]["n"] == 150 and data["settings"]["rebuilt_every"] == 3


def test_training_barrier_of_a_system_without_resynthesis_is_its_configured_barrier(tmp_path):
    # the cart-pole's ddpg-sosp trains with its default barrier (no synthesis): the bench uses that, at once
    from sosrl.systems import make_system

    system = make_system("cartpole")
    model, _ = reference_model(system, n_episodes=1, seed=0)
    barrier, note = training_barrier(system, model, cache=tmp_path)
    assert barrier.name == "admissible-planes" and len(barrier.polynomials) == 168
    assert "does not re-synthesize" in note
    assert not list(tmp_path.rglob("training_barrier_*.json"))  # nothing synthesized, nothing cached
