"""`sosrl bench filter`: per-step cost of the pass-through, QP and SOS filters, and of a rebuilt SOS program.

Times `certify()` (the GP interval included) over a few thousand states from training: a run folder's
`steps.csv` (`--run`), or a seeded rollout of the true plant under a noisy linear controller with the
GP fitted on that rollout. The filters are interleaved state by state (the order shuffled per state),
so machine load affects them alike. The naive baseline `sos_rebuilt` is the same SOS filter whose two
programs are rebuilt from scratch with cvxpy (Clarabel) at every solve instead of updating a
Drake template. BLAS, OpenMP and torch threads are limited to `--threads` and reported.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

HELP = "time the safety filters per step (sosrl bench filter [--json FILE] [--n N])"
KINDS = ("passthrough", "qp", "sos", "sos_rebuilt")

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["filter"], help="what to benchmark")
    parser.add_argument("--system", default="pendulum", help="registered system (default pendulum)")
    parser.add_argument("--n", type=int, default=2000, help="number of states (default 2000)")
    parser.add_argument("--json", type=Path, default=None, help="write the percentiles to this JSON file")
    parser.add_argument("--run", type=Path, default=None, help="a run folder whose steps.csv gives the states")
    parser.add_argument("--barrier", default="default", help="SOS barrier: preset name or barrier.json")
    parser.add_argument("--solver", default="clarabel", help="SOS solver (clarabel, csdp, scs, mosek)")
    parser.add_argument("--threads", type=int, default=1, help="BLAS / OpenMP / torch threads (default 1)")
    parser.add_argument("--proposal-noise", type=float, default=3.0,
                        help="std of extra noise on the recorded proposals, to exercise corrections (default 3)")
    parser.add_argument("--rebuilt-every", type=int, default=1,
                        help="time the rebuilt baseline on every k-th state only (default 1: all)")
    parser.add_argument("--seed", type=int, default=0)


def _percentiles(times_s) -> dict:
    t = np.asarray(times_s, float) * 1e3
    return {"n": len(t), "p50_ms": float(np.percentile(t, 50)), "p90_ms": float(np.percentile(t, 90)),
            "p99_ms": float(np.percentile(t, 99))}


def limit_threads(n: int) -> dict:
    """Limit BLAS / OpenMP / torch threads to n; returns the settings in effect (for the report)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    settings = {"OMP_NUM_THREADS": os.environ["OMP_NUM_THREADS"], "drake_max_threads": 1}
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
        threadpool_limits(n)
        settings["blas_threads"] = sorted({int(p["num_threads"]) for p in threadpool_info()})
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        settings["blas_threads"] = "unknown"
    try:
        import torch
        torch.set_num_threads(n)
        settings["torch_threads"] = torch.get_num_threads()
    except ImportError:  # pragma: no cover
        settings["torch_threads"] = "n/a"
    return settings


def states_from_run(run: Path, system):
    """(states (N, n), proposals (N, 1), model) from a run folder's steps.csv (GP fitted on its transitions)."""
    import csv

    from sosrl.models.learned import LearnedModel

    path = Path(run) / "steps.csv" if Path(run).is_dir() else Path(run)
    if not path.exists():
        raise FileNotFoundError(f"no steps.csv at {path}")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    need = {"episode", *system.state_names, "a_nom", "action"}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path} lacks the columns {sorted(need)}")
    ep = np.array([int(r["episode"]) for r in rows])
    S = np.array([[float(r[name]) for name in system.state_names] for r in rows])
    a_nom = np.array([[float(r["a_nom"])] for r in rows])
    act = np.array([[float(r["action"])] for r in rows])
    same = ep[1:] == ep[:-1]  # transitions within one episode
    model = LearnedModel(system)
    model.add_episode(S[:-1][same], act[:-1][same], S[1:][same])
    model.refit()
    return S, a_nom, model


class RebuiltTemplate:
    """The same SOS program as a `SosTemplate`, rebuilt from scratch with cvxpy at every solve (baseline)."""

    def __init__(self, template, solver: str = "CLARABEL"):
        self.t = template
        self.solver = solver

    def solve(self, targets, multipliers=None, injector=None):
        import cvxpy as cp

        from sosrl.sos.solvers import SolveOutcome
        from sosrl.sos.template import TemplateSolution

        t0 = time.perf_counter()
        A, b = self.t.data(targets, multipliers)
        free = self.t.free_columns
        y = cp.Variable(len(free))
        cons, expr = [], A[:, list(free.values())] @ y if free else 0
        qs = []
        for idx in self.t.gram_columns.values():
            n = idx.shape[0]
            Q = cp.Variable((n, n), symmetric=True)
            qs.append(Q)
            cons.append(Q >> 0 if n > 1 else Q >= 0)
            # coefficient of the upper-triangle column on the (row-major) full vec of Q
            Af = np.zeros((A.shape[0], n * n))
            for a in range(n):
                for c in range(a, n):
                    Af[:, a * n + c] = A[:, idx[a, c]]
            expr = expr + Af @ cp.reshape(Q, (n * n,), order="C")
        cons.append(expr == b)
        for name, (lo, hi) in self.t.free_bounds.items():
            if np.isfinite(hi):
                cons.append(y[free[name]] <= hi)
            if np.isfinite(lo):
                cons.append(y[free[name]] >= lo)
        obj = sum(w * y[free[name]] for name, w in self.t.objective.items())
        prob = cp.Problem(cp.Maximize(obj), cons)
        try:
            prob.solve(solver=self.solver)
        except cp.SolverError as err:
            return TemplateSolution(SolveOutcome(False, f"exception:{err}", "cvxpy", time.perf_counter() - t0, None,
                                                 "raise"), {}, {}, None)
        dt = time.perf_counter() - t0
        if prob.status not in ("optimal",):
            return TemplateSolution(SolveOutcome(False, prob.status, "cvxpy", dt, None, "status"), {}, {}, None)
        x = np.zeros(A.shape[1])
        for k in free.values():
            x[k] = y.value[k]
        for (_key, idx), Q in zip(self.t.gram_columns.items(), qs):  # Gram values back into x's columns
            n = idx.shape[0]
            Qv = np.atleast_2d(Q.value)
            for a in range(n):
                for c in range(a, n):
                    x[idx[a, c]] = Qv[a, c]
        values, grams_out, check = self.t.check_solution(x, A, b, multipliers)
        return TemplateSolution(SolveOutcome(True, prob.status, "cvxpy", dt, x), values, grams_out, check)


def make_filters(system, model, barrier: str, solver: str) -> dict:
    from sosrl.filters import make_filter

    filters = {"passthrough": make_filter("none", system, model), "qp": make_filter("qp", system, model),
               "sos": make_filter("sos", system, model, barrier=barrier, solver=solver)}
    rebuilt = make_filter("sos", system, model, barrier=barrier, solver=solver, time_limit_s=10.0)
    rebuilt._cert = RebuiltTemplate(rebuilt._cert)
    rebuilt._near = RebuiltTemplate(rebuilt._near)
    filters["sos_rebuilt"] = rebuilt
    return filters


def benchmark(states, proposals, filters: dict, rebuilt_every: int = 1, seed: int = 0, warmup: int = 20) -> dict:
    """Interleaved timing: {kind: {"times_s": [...], "statuses": {...}, "intervened": k}}."""
    rng = np.random.default_rng(seed)
    out = {k: {"times_s": [], "statuses": {}, "intervened": 0, "certified": 0} for k in filters}
    for s, a in zip(states[:warmup], proposals[:warmup]):
        for f in filters.values():
            f.certify(s, a)
    for i, (s, a) in enumerate(zip(states, proposals)):
        kinds = [k for k in filters if k != "sos_rebuilt" or i % rebuilt_every == 0]
        for k in rng.permutation(kinds):
            t0 = time.perf_counter()
            r = filters[k].certify(s, a)
            dt = time.perf_counter() - t0
            rec = out[k]
            rec["times_s"].append(dt)
            rec["statuses"][r.status] = rec["statuses"].get(r.status, 0) + 1
            rec["intervened"] += bool(r.intervened)
            rec["certified"] += bool(r.certified)
    return out


def run(args) -> int:
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.threads < 1 or args.rebuilt_every < 1:
        raise ValueError("--threads and --rebuilt-every must be >= 1")
    settings = limit_threads(args.threads)
    from sosrl.models.learned import reference_model
    from sosrl.systems import make_system

    system = make_system(args.system)
    rng = np.random.default_rng(args.seed)
    if args.run is not None:
        S, A, model = states_from_run(args.run, system)
        source = f"steps.csv of {args.run}"
    else:
        n_ep = int(np.ceil(args.n / system.episode_steps))
        model, data = reference_model(system, n_episodes=n_ep, seed=args.seed)
        S, A = data["states"], data["actions"]
        source = f"rollout of the true plant, {n_ep} episodes, noisy linear controller, GP on {len(model.data)} points"
    idx = rng.permutation(len(S))[:args.n] if len(S) > args.n else np.arange(len(S))
    S = S[idx]
    A = A[idx] + args.proposal_noise * rng.standard_normal(A[idx].shape)
    filters = make_filters(system, model, args.barrier, args.solver)
    res = benchmark(S, A, filters, args.rebuilt_every, args.seed)
    table = {k: _percentiles(res[k]["times_s"]) for k in KINDS}
    print(f"states: {len(S)} from {source}")
    print("threads: " + ", ".join(f"{k}={v}" for k, v in settings.items()))
    print(f"{'filter':<12} {'n':>6} {'p50 ms':>9} {'p90 ms':>9} {'p99 ms':>9} {'interv.':>8} {'certif.':>8}")
    for k in KINDS:
        t, r = table[k], res[k]
        print(f"{k:<12} {t['n']:>6} {t['p50_ms']:>9.3f} {t['p90_ms']:>9.3f} {t['p99_ms']:>9.3f} "
              f"{r['intervened'] / t['n']:>8.3f} {r['certified'] / t['n']:>8.3f}")
    print("sos statuses: " + ", ".join(f"{k}={v}" for k, v in sorted(res["sos"]["statuses"].items())))
    speed = table["sos_rebuilt"]["p50_ms"] / table["sos"]["p50_ms"]
    print(f"sos speed-up over the rebuilt baseline (p50): {speed:.1f}x")
    if args.json is not None:
        from sosrl.io import atomic_write_text
        atomic_write_text(args.json, json.dumps(table, indent=2))
    return 0
