"""`sosrl bench filter`: per-step cost of the pass-through, QP and SOS filters, and of a rebuilt SOS program.

Times `certify()` (the GP interval included) on two state sets, each with its filters interleaved state
by state (the order shuffled per state), so machine load affects them alike:

- the *default set*: a few thousand states from training, a run folder's `steps.csv` (`--run`) or a
  seeded rollout of the true plant under a noisy linear controller with the GP fitted on that rollout,
  proposals with extra noise; SOS filters with `--barrier` (default: the LQR ellipse). JSON keys
  `passthrough`, `qp`, `sos` (the default step 2, `nearest="exact"`), `sos_search` (`nearest="search"`)
  `sos_sdp` (the `sos` filter with `closed_form=False`: every step-1 certificate from the SDP solver, as
  before the closed form) and `sos_rebuilt`: the `sos_sdp` filter whose programs are rebuilt from scratch
  with cvxpy (Clarabel) at every solve instead of updating a Drake template (the naive baseline).
- the *boundary set* (`--boundary-n`, 0 skips it): states just inside the boundary of the certified set
  of `--boundary-barrier` (rays from the centre of the start box, bisected to the boundary, then moved
  inwards by up to `BOUNDARY_DEPTH` of the ray), each with a proposal pushing outward (towards the end of
  the torque box that lowers the barrier at the model's mean next state, by a uniform fraction in
  `PUSH_RANGE` of the way). The default barrier `training` is the one ddpg-sosp trains with after its
  first GP refit: `BarrierManager` with the ddpg-sosp preset's options, warm-started from its
  `warm_start` preset and re-synthesized for the benchmark's learned model (cached by the model's hash).
  JSON keys `passthrough_boundary`, `qp_boundary`, `sos_boundary`, `sos_search_boundary`,
  `sos_sdp_boundary`.

Each JSON entry holds `n`, `p50_ms`, `p90_ms`, `p99_ms`, `intervention_fraction`, `certified_fraction` and
`statuses` (counts), SOS entries also `paths`: which step-2 method gave the action ("exact", or "search"
with the reason the exact proposal was not used); `settings` records the thread limits (`--threads`,
applied to BLAS, OpenMP and torch), the state sets and the barriers.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.barrier import PolynomialBarrier
from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.presets import resolve_barrier
from sosrl.barriers.synthesis import model_hash
from sosrl.experiments.config import BARRIER_RUNNER_KEYS, make_config, with_system
from sosrl.io import atomic_write_text, cache_dir
from sosrl.models.factories import default_model, reference_model
from sosrl.sos.solvers import SolveOutcome
from sosrl.sos.template import TemplateSolution
from sosrl.systems import make_system

HELP = "time the safety filters per step (sosrl bench filter [--json FILE] [--n N] [--boundary-n N])"
#: filters of the default set (JSON keys as they are)
KINDS = ("passthrough", "qp", "sos", "sos_search", "sos_sdp", "sos_rebuilt")
#: filters of the boundary set (JSON keys with the suffix "_boundary")
BOUNDARY_KINDS = ("passthrough", "qp", "sos", "sos_search", "sos_sdp")
#: barriers with more polynomials are timed with the pass-through, QP and SOS filters only (`make_filters`)
SOLVER_VARIANT_POLYNOMIALS = 1000
#: boundary states lie up to this fraction of their ray inside the certified set's boundary
BOUNDARY_DEPTH = 0.05
#: an outward proposal goes this fraction (uniform in the range) from the middle of the torque box to its end
PUSH_RANGE = (0.25, 1.0)
#: the rebuilt baseline's default: at most this many timed solves (`--rebuilt-every` unset)
MAX_REBUILT = 200
#: the default std of the extra noise on the recorded proposals, as a fraction of the action box's half-width
PROPOSAL_NOISE_FRACTION = 0.2

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["filter"], help="what to benchmark")
    parser.add_argument(
        "--system",
        default="pendulum",
        help="system: a registered name or Gymnasium id, or MODULE:NAME (default pendulum)",
    )
    parser.add_argument("--n", type=int, default=2000, help="number of states (default 2000)")
    parser.add_argument("--json", type=Path, default=None, help="write the percentiles to this JSON file")
    parser.add_argument("--run", type=Path, default=None, help="a run folder whose steps.csv gives the states")
    parser.add_argument(
        "--barrier",
        default="default",
        help="SOS barrier of the default set: preset name or barrier.json (default: the LQR ellipse)",
    )
    parser.add_argument(
        "--boundary-n",
        type=int,
        default=None,
        help="number of boundary states with outward proposals (default: --n; 0 skips the set)",
    )
    parser.add_argument(
        "--boundary-barrier",
        default="training",
        help="barrier of the boundary set: 'training' (what ddpg-sosp synthesizes for this model, "
        "cached), a preset name or barrier.json",
    )
    parser.add_argument("--solver", default="clarabel", help="SOS solver (clarabel, csdp, scs, mosek)")
    parser.add_argument("--threads", type=int, default=1, help="BLAS / OpenMP / torch threads (default 1)")
    parser.add_argument(
        "--proposal-noise",
        type=float,
        default=None,
        help="std of extra noise on the recorded proposals, to exercise corrections, in action units "
        "(default 0.2 x the action box's half-width: 3 N m on the pendulum)",
    )
    parser.add_argument(
        "--rebuilt-every",
        type=int,
        default=None,
        help="time the rebuilt baseline on every k-th state only (default: every state up to "
        f"{MAX_REBUILT} states, beyond that at most {MAX_REBUILT} of them, evenly spread)",
    )
    parser.add_argument("--seed", type=int, default=0)


def default_rebuilt_every(n: int) -> int:
    """The default stride of the rebuilt baseline over n states: at most `MAX_REBUILT` rebuilt solves (they take
    about a second each for a barrier of many planes).

    >>> default_rebuilt_every(150), default_rebuilt_every(3000), default_rebuilt_every(2001)
    (1, 15, 11)
    """
    return max(1, -(-int(n) // MAX_REBUILT))


def _percentiles(times_s) -> dict:
    t = np.asarray(times_s, float) * 1e3
    return {
        "n": len(t),
        "p50_ms": float(np.percentile(t, 50)),
        "p90_ms": float(np.percentile(t, 90)),
        "p99_ms": float(np.percentile(t, 99)),
    }


def summarize(rec: dict) -> dict:
    """One JSON entry from a `benchmark` record: percentiles, intervention and certified fractions, statuses."""
    out = _percentiles(rec["times_s"])
    n = max(out["n"], 1)
    out.update(
        intervention_fraction=rec["intervened"] / n,
        certified_fraction=rec["certified"] / n,
        statuses=dict(sorted(rec["statuses"].items())),
    )
    if rec.get("paths"):
        out["paths"] = dict(sorted(rec["paths"].items()))
    return out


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
    model = default_model(system)  # the bench's default model, as for rollout states (`reference_model`)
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
            return TemplateSolution(
                SolveOutcome(False, f"exception:{err}", "cvxpy", time.perf_counter() - t0, None, "raise"), {}, {}, None
            )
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


def make_filters(system, model, barrier, solver: str, rebuilt: bool = True) -> dict:
    """The filters of one state set: pass-through, QP, SOS (exact proposal), SOS (search), SOS rebuilt.

    A barrier of more than `SOLVER_VARIANT_POLYNOMIALS` polynomials (a polytope of thousands of planes) gets the
    pass-through, QP and SOS filters only: the variants that solve a program at every step would solve one of
    thousands of identities per state."""
    from sosrl.filters import make_filter

    filters = {
        "passthrough": make_filter("none", system, model),
        "qp": make_filter("qp", system, model),
        "sos": make_filter("sos", system, model, barrier=barrier, solver=solver),
    }
    if len(filters["sos"].barrier.polynomials) > SOLVER_VARIANT_POLYNOMIALS:
        return filters
    filters["sos_search"] = make_filter("sos", system, model, barrier=barrier, solver=solver, nearest="search")
    filters["sos_sdp"] = make_filter("sos", system, model, barrier=barrier, solver=solver, closed_form=False)
    if rebuilt:
        slow = make_filter("sos", system, model, barrier=barrier, solver=solver, time_limit_s=10.0, closed_form=False)
        slow.wrap_programs(RebuiltTemplate)  # both programs rebuilt per solve, step 3's from the start
        filters["sos_rebuilt"] = slow
    return filters


def training_barrier(system, model, cache=None):
    """The barrier ddpg-sosp trains with after its first GP refit, for this learned model: (barrier, note).

    `BarrierManager` with the ddpg-sosp preset's `barrier` options and the system's own on top of them
    (`preset_overrides`, e.g. the cart-pole's 4-D bound grid), warm-started from the preset's `warm_start`
    barrier and updated for `model` (what the runner does at the first re-synthesis).
    For a system whose ddpg-sosp does not re-synthesize (`barrier.resynthesize` false, e.g. the cart-pole), it
    is the configured barrier (`filter.barrier`, else the system's default).
    Cached in `<cache dir>/bench/` by the hash of the polynomial model and the options. When the
    synthesis certifies nothing, the warm-start barrier (else the system's default barrier) is returned and
    the note says so.
    """
    cfg = make_config("ddpg-sosp", overrides=with_system({}, system.name))
    opts = dict(cfg.barrier)
    if not opts.get("resynthesize", False):  # this system's ddpg-sosp trains with its configured barrier
        barrier = resolve_barrier(cfg.filter.get("barrier", "default"), system)
        return barrier, f"the configured barrier {barrier.name!r} (ddpg-sosp does not re-synthesize here)"
    warm = opts.get("warm_start") or system.warm_start_barrier
    opts = {k: tuple(v) if isinstance(v, list) else v for k, v in opts.items() if k not in BARRIER_RUNNER_KEYS}
    manager = BarrierManager(**opts)
    warm_barrier = resolve_barrier(warm, system) if warm else None
    key = hashlib.sha256(
        (
            model_hash(manager.polynomial_model(model))
            + json.dumps(opts, sort_keys=True, default=str)
            + json.dumps(warm_barrier.to_json() if warm_barrier else None, sort_keys=True)
            + "bench-v1"
        ).encode()
    ).hexdigest()[:20]
    path = cache_dir(cache) / "bench" / f"training_barrier_{key}.json"
    if path.exists():
        return PolynomialBarrier.load(path), f"ddpg-sosp training barrier (cached {path})"
    manager.barrier = warm_barrier
    barrier = manager.update(model)
    if barrier is None:
        if warm_barrier is None:  # no warm start either: the system's default barrier
            log.warning(
                "training barrier: synthesis failed (%s); using the system's default barrier %r",
                manager.last_reason,
                system.default_barrier,
            )
            return (
                resolve_barrier("default", system),
                f"default barrier {system.default_barrier!r} (synthesis failed: {manager.last_reason})",
            )
        log.warning("training barrier: synthesis failed (%s); using the warm start %r", manager.last_reason, warm)
        return warm_barrier, f"warm start {warm!r} (synthesis failed: {manager.last_reason})"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(barrier.to_json()))
    return barrier, f"ddpg-sosp training barrier (synthesized, area {manager.certified_area:.2f}, cached {path})"


def boundary_states(
    barrier, system, model, n: int, rng: np.random.Generator, depth: float = BOUNDARY_DEPTH, push=PUSH_RANGE
):
    """(states (n, dim), proposals (n, m)): just inside the boundary of C = {barrier >= 0}, pushing outward.

    Rays from the centre of the system's start box in directions scaled by its `state_scale` are bisected to
    C's boundary; each state sits a uniform fraction in [0, depth] of its ray inside it. The proposal goes
    a uniform fraction in `push` from the middle of the torque box to the end that gives the lower barrier
    value at the model's mean next state (`c + B a + E (w_lo + w_hi) / 2`, any number of directions).
    """
    lo_s, hi_s = (np.asarray(v, float) for v in system.start_box)
    centre = 0.5 * (lo_s + hi_s)
    if not barrier.value(centre) > 0:
        raise ValueError(f"the boundary set needs the start box's centre {centre.tolist()} inside the barrier's set")
    scale = np.asarray(system.state_scale, float) if len(system.state_scale) else np.ones(len(centre))
    d = rng.standard_normal((n, len(centre))) * scale
    d /= np.linalg.norm(d / scale, axis=1, keepdims=True)
    r_lo, r_hi = np.zeros(n), np.ones(n)
    for _ in range(60):  # grow until every ray has left C
        out = barrier.value(centre + r_hi[:, None] * d) < 0
        if out.all():
            break
        r_hi[~out] *= 2.0
    else:
        raise ValueError("the barrier's set looks unbounded along some direction: no boundary to sample")
    for _ in range(60):  # bisection to the boundary
        mid = 0.5 * (r_lo + r_hi)
        inside = barrier.value(centre + mid[:, None] * d) >= 0
        r_lo, r_hi = np.where(inside, mid, r_lo), np.where(inside, r_hi, mid)
    S = centre + (r_lo * (1.0 - depth * rng.uniform(size=n)))[:, None] * d
    a_lo, a_hi = np.asarray(system.action_low, float), np.asarray(system.action_high, float)
    a_mid = 0.5 * (a_lo + a_hi)
    A = np.zeros((n, len(a_lo)))
    for k, s in enumerate(S):
        st = model.step_model(s)
        w = 0.5 * (st.w_lo + st.w_hi)
        v_lo = barrier.value(st.next_state(a_lo, w))
        v_hi = barrier.value(st.next_state(a_hi, w))
        end = a_lo if v_lo < v_hi else a_hi
        A[k] = a_mid + (end - a_mid) * rng.uniform(*push)
    return S, A


def benchmark(states, proposals, filters: dict, rebuilt_every: int = 1, seed: int = 0, warmup: int = 20) -> dict:
    """Interleaved timing: {kind: {"times_s": [...], "statuses": {...}, "intervened": k}}.

    Every timed call starts with the model's interval cache cleared, so each filter pays for the model's
    interval W(s) at the state as it does once per step in training (otherwise the first filter of a state
    would pay for the others)."""
    rng = np.random.default_rng(seed)
    out = {k: {"times_s": [], "statuses": {}, "paths": {}, "intervened": 0, "certified": 0} for k in filters}
    for s, a in zip(states[:warmup], proposals[:warmup]):
        for f in filters.values():
            f.certify(s, a)
    for i, (s, a) in enumerate(zip(states, proposals)):
        kinds = [k for k in filters if k != "sos_rebuilt" or i % rebuilt_every == 0]
        for k in rng.permutation(kinds):
            clear = getattr(getattr(filters[k], "model", None), "clear_cache", None)
            if clear is not None:
                clear()
            t0 = time.perf_counter()
            r = filters[k].certify(s, a)
            dt = time.perf_counter() - t0
            rec = out[k]
            rec["times_s"].append(dt)
            rec["statuses"][r.status] = rec["statuses"].get(r.status, 0) + 1
            if "path" in r.extra:  # SOS step 2: which method produced the action
                path = r.extra["path"] + ("" if "exact_rejected" not in r.extra else f" ({r.extra['exact_rejected']})")
                rec["paths"][path] = rec["paths"].get(path, 0) + 1
            rec["intervened"] += bool(r.intervened)
            rec["certified"] += bool(r.certified)
    return out


def _print_table(title: str, table: dict) -> None:
    print(title)
    print(f"{'filter':<22} {'n':>6} {'p50 ms':>9} {'p90 ms':>9} {'p99 ms':>9} {'interv.':>8} {'certif.':>8}")
    for k, t in table.items():
        print(
            f"{k:<22} {t['n']:>6} {t['p50_ms']:>9.3f} {t['p90_ms']:>9.3f} {t['p99_ms']:>9.3f} "
            f"{t['intervention_fraction']:>8.3f} {t['certified_fraction']:>8.3f}"
        )
    for k, t in table.items():
        if k.startswith("sos"):
            print(
                f"  {k} statuses: "
                + ", ".join(f"{s}={c}" for s, c in t["statuses"].items())
                + ("; step 2 by: " + ", ".join(f"{s}={c}" for s, c in t["paths"].items()) if "paths" in t else "")
            )


def run(args) -> int:
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.threads < 1 or (args.rebuilt_every is not None and args.rebuilt_every < 1):
        raise ValueError("--threads and --rebuilt-every must be >= 1")
    n_boundary = args.n if args.boundary_n is None else args.boundary_n
    if n_boundary < 0:
        raise ValueError(f"--boundary-n must be >= 0, got {n_boundary}")
    system = make_system(args.system)
    boundary_spec = None
    if n_boundary and args.boundary_barrier != "training":
        boundary_spec = resolve_barrier(args.boundary_barrier, system)  # a bad name fails before any work
    settings = limit_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    if args.run is not None:
        S, A, model = states_from_run(args.run, system)
        source = f"steps.csv of {args.run}"
    else:
        n_ep = int(np.ceil(args.n / system.episode_steps))
        model, data = reference_model(system, n_episodes=n_ep, seed=args.seed)
        S, A = data["states"], data["actions"]
        source = f"rollout of the true plant, {n_ep} episodes, noisy linear controller, GP on {len(model.data)} points"
    idx = rng.permutation(len(S))[: args.n] if len(S) > args.n else np.arange(len(S))
    S = S[idx]
    #: the proposals' extra noise (default PROPOSAL_NOISE_FRACTION of the action box's half-width, per component)
    half = 0.5 * (np.asarray(system.action_high, float) - np.asarray(system.action_low, float))
    noise = PROPOSAL_NOISE_FRACTION * half if args.proposal_noise is None else np.full_like(half, args.proposal_noise)
    A = A[idx] + noise * rng.standard_normal(A[idx].shape)
    filters = make_filters(system, model, resolve_barrier(args.barrier, system), args.solver)
    rebuilt_every = default_rebuilt_every(len(S)) if args.rebuilt_every is None else args.rebuilt_every
    res = benchmark(S, A, filters, rebuilt_every, args.seed)
    table = {k: summarize(res[k]) for k in KINDS if k in res}
    print("threads: " + ", ".join(f"{k}={v}" for k, v in settings.items()))
    default_note = f"{len(S)} states from {source}, proposal noise {np.round(noise, 6).tolist()}"
    settings.update(default_set=default_note, barrier=filters["sos"].barrier.name, rebuilt_every=rebuilt_every)
    _print_table(f"default set: {default_note}; SOS barrier {filters['sos'].barrier.name!r}", table)
    if "sos_rebuilt" in table:
        print(
            f"sos speed-up over the rebuilt baseline (p50): "
            f"{table['sos_rebuilt']['p50_ms'] / table['sos']['p50_ms']:.1f}x"
        )
    else:
        print(
            f"{len(filters['sos'].barrier.polynomials)} barrier polynomials: the solver-per-step variants are not timed"
        )
    if n_boundary:
        if boundary_spec is None:
            barrier, note = training_barrier(system, model)
        else:
            barrier, note = resolve_barrier(boundary_spec, system), f"{args.boundary_barrier} (given)"
        Sb, Ab = boundary_states(barrier, system, model, n_boundary, np.random.default_rng(args.seed + 1))
        fb = make_filters(system, model, barrier, args.solver, rebuilt=False)
        resb = benchmark(Sb, Ab, fb, seed=args.seed + 1)
        tb = {f"{k}_boundary": summarize(resb[k]) for k in BOUNDARY_KINDS if k in resb}
        boundary_note = (
            f"{len(Sb)} states within {BOUNDARY_DEPTH:g} of the boundary of C, outward proposals "
            f"(push {PUSH_RANGE[0]:g}-{PUSH_RANGE[1]:g})"
        )
        settings.update(boundary_set=boundary_note, boundary_barrier=note)
        _print_table(f"boundary set: {boundary_note}; barrier: {note}", tb)
        table.update(tb)
    for k, ref in (("sos", "qp"), ("sos_boundary", "qp_boundary")):
        if k in table:
            print(
                f"{k} / {ref}: p50 {table[k]['p50_ms'] / table[ref]['p50_ms']:.2f}x, "
                f"p99 {table[k]['p99_ms'] / table[ref]['p99_ms']:.2f}x"
            )
    if args.json is not None:
        atomic_write_text(args.json, json.dumps({**table, "settings": settings}, indent=2))
    return 0
