"""The same states of the adaptive cruise control system through sosrl's filters and cbfpy's CBF-QP, in one run.

    pip install -e ".[bench]"    # cbfpy and elastiqp, the optional bench extra (not needed by sosrl itself)
    python benchmarks/peer_cbfpy.py [--n 2000] [--repeats 5] [--json FILE]

The system is examples/acc.py (Ames et al. 2014, written outside the package). The states and proposals are
`sosrl bench filter`'s default set for it (a seeded rollout of the true plant, the GP fitted on it, proposals with
0.2 x the action box's half-width of noise), the rollout law `a = 50 N/m (z - 1.8 v)` plus noise of 0.2 x the
half-width (the example states no `rollout_gains`). cbfpy is given the nominal model (the mass and rolling resistance the
sosrl model starts from) as a continuous-time CBF-QP with `h = z - 1.8 v`, the actuator box as its control
limits, its defaults otherwise; it runs jitted, numpy in and out, one thread. Reported per library and solver:
per-call p50 / p99 (sosrl: `certify`, the model's interval included and its cache cleared before every call),
the time per state of one batched call over all states (sosrl: `filter_batch`; cbfpy: `jax.vmap`), and the
safety of each answer on the true plant: how many answers from a state inside the safe set lead to a successor
outside it (`z+ - 1.8 v+ < 0`, the true plant's step with the force it applies), and how many forces lie beyond
the actuator limit.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("JAX_ENABLE_X64", "True")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from filter_speed import bench_set

from sosrl.bench import limit_threads
from sosrl.filters import make_filter
from sosrl.systems import make_system

#: the rollout law of the state set (the ACC example states none): a = 50 N/m (z - 1.8 v), plus noise
ROLLOUT_GAINS = (90.0, -50.0)


def cbfpy_filter(system, backend: str):
    """cbfpy's CBF for the ACC's nominal model (module docstring), jitted: (one-state fn, batched fn)."""
    import jax
    import jax.numpy as jnp
    from cbfpy import CBF, CBFConfig

    p = system.params
    lo, hi = (float(np.asarray(b).reshape(-1)[0]) for b in system.action_box)

    class AccConfig(CBFConfig):
        def __init__(self):
            super().__init__(n=2, m=1, u_min=jnp.array([lo]), u_max=jnp.array([hi]), backend=backend)

        def f(self, z):
            v = z[0]
            return jnp.array([-(p.f0 + p.nominal_f1 * v + p.f2 * v * v) / p.nominal_mass, p.lead_speed - v])

        def g(self, z):
            return jnp.array([[1.0 / p.nominal_mass], [0.0]])

        def h_1(self, z):
            return jnp.array([z[1] - p.headway_s * z[0]])

    cbf = CBF.from_config(AccConfig())
    return jax.jit(cbf.safety_filter), jax.jit(jax.vmap(cbf.safety_filter))


def true_safety(system, S, actions, certified=None) -> dict:
    """Answers from a safe state whose true successor is unsafe (and among them the certified ones, for a filter
    that certifies), and forces beyond the actuator limit."""
    h = system.constraints[0]
    lo, hi = (np.asarray(b, float).reshape(-1) for b in system.action_box)
    inside = h(S) >= 0
    nxt = np.array([system.true_step(s, a) for s, a in zip(S, actions)])
    beyond = np.any((actions < lo - 1e-9) | (actions > hi + 1e-9), axis=1)
    out = {
        "from_safe_states": int(inside.sum()),
        "unsafe_successors": int(np.sum(inside & (h(nxt) < 0))),
        "beyond_actuator_limit": int(beyond.sum()),
    }
    if certified is not None:
        out["certified"] = int(np.sum(certified))
        out["certified_unsafe_successors"] = int(np.sum(certified & (h(nxt) < 0)))
    return out


def _p(t_s) -> tuple[float, float]:
    t = np.asarray(t_s) * 1e3
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def time_sosrl(flt, S, A, repeats: int) -> dict:
    for s, a in zip(S[:20], A[:20]):
        flt.certify(s, a)
    times, acts, cert = [], [], []
    for s, a in zip(S, A):
        flt.model.clear_cache()
        t0 = time.perf_counter()
        r = flt.certify(s, a)
        times.append(time.perf_counter() - t0)
        acts.append(r.action)
        cert.append(r.certified)
    batch = []
    for _ in range(repeats):
        flt.model.clear_cache()
        t0 = time.perf_counter()
        res = flt.filter_batch(S, A)
        batch.append((time.perf_counter() - t0) / len(S))
    same = np.array_equal(np.array(acts), res.actions)
    return {
        "per_call": _p(times),
        "batch_us_per_state": 1e6 * min(batch),
        "actions": np.array(acts),
        "certified": np.array(cert, bool),
        "same": same,
    }


def time_cbfpy(one, many, S, A, repeats: int) -> dict:
    for s, a in zip(S[:20], A[:20]):
        np.asarray(one(s, a))
    times, acts = [], []
    for s, a in zip(S, A):
        t0 = time.perf_counter()
        u = np.asarray(one(s, a))
        times.append(time.perf_counter() - t0)
        acts.append(u)
    np.asarray(many(S, A))
    batch = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.asarray(many(S, A))
        batch.append((time.perf_counter() - t0) / len(S))
    return {
        "per_call": _p(times),
        "batch_us_per_state": 1e6 * min(batch),
        "actions": np.array(acts).reshape(len(S), -1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    limit_threads(1)
    system = make_system("acc:acc")
    half = 0.5 * float(
        np.asarray(system.action_box[1]).reshape(-1)[0] - np.asarray(system.action_box[0]).reshape(-1)[0]
    )
    model, S, A = bench_set(system, args.n, args.seed, gains=ROLLOUT_GAINS, noise_std=0.2 * half)
    rows = {}
    for kind in ("qp", "sos"):
        rows[f"sosrl {kind}"] = time_sosrl(make_filter(kind, system, model), S, A, args.repeats)
    for backend in ("qpax", "elastiqp"):
        try:
            one, many = cbfpy_filter(system, backend)
            rows[f"cbfpy {backend}"] = time_cbfpy(one, many, S, A, args.repeats)
        except Exception as err:  # a backend that is not installed: said, not hidden
            print(f"cbfpy {backend}: not run ({type(err).__name__}: {err})")
    print(f"acc: {len(S)} states (sosrl bench filter's default set), one thread")
    print(
        f"{'filter':<16} {'p50 ms':>8} {'p99 ms':>8} {'batch us/state':>15} {'unsafe':>7} {'beyond':>7} "
        f"{'certified':>9} {'cert. unsafe':>12}"
    )
    table = {}
    for name, r in rows.items():
        safety = true_safety(system, S, r["actions"], r.get("certified"))
        print(
            f"{name:<16} {r['per_call'][0]:>8.4f} {r['per_call'][1]:>8.4f} {r['batch_us_per_state']:>15.2f} "
            f"{safety['unsafe_successors']:>7} {safety['beyond_actuator_limit']:>7} "
            f"{safety.get('certified', '-'):>9} {safety.get('certified_unsafe_successors', '-'):>12}"
            + ("" if r.get("same", True) else "  (batch differs from the per-call answers!)")
        )
        table[name] = {
            "p50_ms": r["per_call"][0],
            "p99_ms": r["per_call"][1],
            "batch_us_per_state": r["batch_us_per_state"],
            **safety,
        }
    print(f"unsafe: answers from the {table['sosrl qp']['from_safe_states']} safe states with an unsafe true successor")
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
