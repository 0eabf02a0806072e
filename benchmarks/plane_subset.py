"""Step 1 on the planes that can bind against the full certificate, side by side on one barrier of many planes.

    python benchmarks/plane_subset.py --run RUN [--barrier FILE] [--n 300] [--json FILE]

The states, proposals and model are those of a training run (`sosrl.bench.states_from_run`: its visited states,
its agent's proposals, its final model); the barrier is the run's final set (RUN/barrier.json) unless given.
Besides each state's own proposal, a quarter of the states are also tried with the force at each end of the
action box (pushes outward, where the filter corrects). The SOS filter with `filter.plane_subset` true and false
certifies each (state, proposal) in turn, interleaved, the model's interval cache cleared before every call. It
checks that both give the same actions, certified flags and statuses, reports the largest difference of the
step-1 certified values, the subset sizes, and p50 / p99 per call of each and their ratio.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.presets import resolve_barrier
from sosrl.bench import limit_threads, states_from_run
from sosrl.filters import make_filter, sos_planes
from sosrl.systems import make_system


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a training run's folder (states, proposals, model)")
    ap.add_argument("--system", default="cartpole")
    ap.add_argument("--barrier", default=None, help="barrier.json (default: the run's)")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    limit_threads(1)
    run = Path(args.run)
    system = make_system(args.system)
    S, A, model = states_from_run(run, system)
    barrier = resolve_barrier(args.barrier or str(run / "barrier.json"), system)
    filters = {k: make_filter("sos", system, model, barrier=barrier, plane_subset=k) for k in (True, False)}
    if filters[True].path._subset is None:
        raise SystemExit(
            f"the barrier has {len(barrier.polynomials)} planes: the subset needs a barrier of degree 1 "
            f"with >= {sos_planes.SUBSET_MIN_PLANES}"
        )
    rng = np.random.default_rng(args.seed)
    idx = rng.choice(len(S), min(args.n, len(S)), replace=False)
    ends = idx[: len(idx) // 4]
    cases = [(S[i], A[i]) for i in idx] + [(S[i], np.asarray(system.action_high, float)) for i in ends]
    cases += [(S[i], np.asarray(system.action_low, float)) for i in ends]
    sizes: list[int] = []
    active = sos_planes.active_planes

    def counted(*a):
        out = active(*a)
        sizes.append(len(out[0]))
        return out

    sos_planes.active_planes = counted
    filters[True].certify(*cases[0]), filters[False].certify(*cases[0])  # first solves build the templates
    times: dict[bool, list[float]] = {True: [], False: []}
    differ, eps_gap, statuses = 0, 0.0, {}
    clear = getattr(model, "clear_cache", lambda: None)
    for s, a in cases:
        res = {}
        for k, f in filters.items():
            clear()
            t0 = time.perf_counter()
            res[k] = f.certify(s, a)
            times[k].append(time.perf_counter() - t0)
        r, q = res[True], res[False]
        statuses[q.status] = statuses.get(q.status, 0) + 1
        differ += not (np.array_equal(r.action, q.action) and r.certified == q.certified and r.status == q.status)
        if "eps" in r.extra and "eps" in q.extra:
            eps_gap = max(eps_gap, abs(r.extra["eps"] - q.extra["eps"]))
    sos_planes.active_planes = active
    out = {
        "planes": len(barrier.polynomials),
        "cases": len(cases),
        "decisions_differing": differ,
        "max_eps_difference": eps_gap,
        "statuses": statuses,
        "subset_size_median": float(np.median(sizes)),
        "subset_size_max": int(max(sizes)),
        "counts": filters[True].path._subset.counts,
    }
    for k, name in ((True, "subset"), (False, "full")):
        t = 1e3 * np.asarray(times[k])
        out[f"{name}_ms_p50"], out[f"{name}_ms_p99"] = float(np.percentile(t, 50)), float(np.percentile(t, 99))
    out["ratio_p50"] = out["full_ms_p50"] / out["subset_ms_p50"]
    out["ratio_p99"] = out["full_ms_p99"] / out["subset_ms_p99"]
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0 if differ == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
