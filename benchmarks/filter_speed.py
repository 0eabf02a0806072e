"""Per-step filter time: the reference path, the fast path and the batch, side by side in one run.

    python benchmarks/filter_speed.py [--system pendulum] [--n 2000] [--repeats 5] [--json FILE]

The states and proposals are `sosrl bench filter`'s default set (a seeded rollout of the true plant under a
noisy linear law, the GP fitted on it, proposals with 0.2 x the action box's half-width of extra noise). For each
of the QP and SOS filters (their defaults) it times `certify()` per call with `filter.fast_path` false (today's
reference path) and true, interleaved state by state in a shuffled order, the model's interval cache cleared
before every call (each call pays for W(s), as one step of training does), and `filter_batch` over all states
(`--repeats` times; per state = the call's time / N). It checks that the three give the same actions, certified
flags and statuses, and prints p50 / p99 per call and the ratios.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sosrl.bench import PROPOSAL_NOISE_FRACTION, limit_threads
from sosrl.filters import make_filter
from sosrl.models.factories import reference_model
from sosrl.systems import make_system


def bench_set(system, n: int, seed: int, **rollout):
    """(model, states (n, dim), proposals (n, m)): `sosrl bench filter`'s default set (`rollout`: `gains` and
    `noise_std` of `reference_model` for a system without `rollout_gains`)."""
    rng = np.random.default_rng(seed)
    n_ep = int(np.ceil(n / system.episode_steps))
    model, data = reference_model(system, n_episodes=n_ep, seed=seed, **rollout)
    S, A = data["states"], data["actions"]
    idx = rng.permutation(len(S))[:n] if len(S) > n else np.arange(len(S))
    half = 0.5 * (np.asarray(system.action_high, float) - np.asarray(system.action_low, float))
    A = A[idx] + PROPOSAL_NOISE_FRACTION * half * rng.standard_normal(A[idx].shape)
    return model, S[idx], A


def time_calls(filters: dict, S, A, seed: int, warmup: int = 20) -> dict:
    """Per-call times (s) of every filter's `certify`, interleaved per state in a shuffled order, and answers."""
    rng = np.random.default_rng(seed)
    for f in filters.values():
        for s, a in zip(S[:warmup], A[:warmup]):
            f.certify(s, a)
    times = {k: [] for k in filters}
    answers: dict = {k: [] for k in filters}
    for s, a in zip(S, A):
        for k in rng.permutation(list(filters)):
            f = filters[k]
            f.model.clear_cache()
            t0 = time.perf_counter()
            r = f.certify(s, a)
            times[k].append(time.perf_counter() - t0)
            answers[k].append((r.action.tobytes(), r.certified, r.status))
    return {k: (np.array(times[k]), answers[k]) for k in filters}


def time_batch(flt, S, A, repeats: int):
    """(seconds per call of `filter_batch` over all states (repeats,), the last call's answers)."""
    flt.filter_batch(S[:20], A[:20])
    out, res = [], None
    for _ in range(repeats):
        flt.model.clear_cache()
        t0 = time.perf_counter()
        res = flt.filter_batch(S, A)
        out.append(time.perf_counter() - t0)
    assert res is not None
    answers = [(res.actions[i].tobytes(), bool(res.certified[i]), res.statuses[i]) for i in range(len(S))]
    return np.array(out), answers


#: the per-step path's parts reported by --profile: (label, function name, file suffix)
PARTS = (
    ("certify (all)", "certify", "filters/base.py"),
    ("model step (c, B, W)", "step_model", "models/learned.py"),
    ("GP interval W(s)", "interval", "models/learned.py"),
    ("GP prediction", "affine_predict_fast", "models/gp.py"),
    ("GP prediction (reference)", "affine_predict", "models/gp.py"),
    ("several GPs' arrays", "interval_arrays", "models/learned.py"),
    ("QP conditions", "_constraints", "filters/cbf_qp.py"),
    ("QP closed form", "solve_scalar_cbf_qp", "filters/cbf_qp.py"),
    ("SOS closed-form certificate fill", "_closed_step1", "filters/cbf_sos.py"),
    ("SOS closed-form certificate fill (several)", "_closed_certificate", "filters/cbf_sos_vector.py"),
    ("SOS certificate check", "check_candidate", "sos/template.py"),
    ("SOS exact proposal", "nearest_safe_point", "barriers/oracle.py"),
    ("SOS exact margin", "min_on_interval", "barriers/oracle.py"),
)


def profile(flt, S, A) -> dict:
    """cProfile over `certify` at every state (the interval cache cleared): cumulative ms per call of each part
    in `PARTS` (profiled time: every call costs more than unprofiled, the fractions are what it tells)."""
    import cProfile
    import pstats

    pr = cProfile.Profile()
    for s, a in zip(S, A):
        flt.model.clear_cache()
        pr.enable()
        flt.certify(s, a)
        pr.disable()
    stats = pstats.Stats(pr).stats  # type: ignore[attr-defined]
    out = {}
    for label, name, suffix in PARTS:
        cum = sum(v[3] for (file, _line, fn), v in stats.items() if fn == name and file.endswith(suffix))
        if cum:
            out[label] = 1e3 * cum / len(S)
    return out


def layer_overhead(system, model, kind: str, n: int, seed: int) -> dict:
    """The safety layer's step around the filter (`SafetyLayer.step` with the online model check, the plant's
    step included), on a rollout of random proposals: p50 / p99 ms of the whole step and of the step minus the
    filter's own time (`info["filter_time_ms"]`)."""
    import gymnasium as gym

    from sosrl.experiments.config import make_config, with_system
    from sosrl.layer import SafetyLayer

    cfg = make_config("ddpg-sosp", overrides=with_system({}, system.name))
    env = gym.make(cfg.env_id).unwrapped
    layer = SafetyLayer(env, make_filter(kind, env.system, model), None, model_check=True)
    rng = np.random.default_rng(seed)
    layer.reset(seed=seed)
    total, rest = [], []
    for _ in range(n):
        a = rng.uniform(system.action_low, system.action_high)
        t0 = time.perf_counter()
        _, _, term, trunc, info = layer.step(a)
        dt = time.perf_counter() - t0
        total.append(dt)
        rest.append(dt - 1e-3 * info["filter_time_ms"])
        if term or trunc:
            layer.reset()
    return {"step": _pcts(total), "step_minus_filter": _pcts(rest)}


def _pcts(t_s) -> tuple[float, float]:
    t = 1e3 * np.asarray(t_s)
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="pendulum")
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5, help="batched calls over all states (default 5)")
    ap.add_argument("--barrier", default="default", help="the SOS filter's barrier (default: the system's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--profile", action="store_true", help="also print where the fast path's time goes (cProfile)")
    args = ap.parse_args(argv)
    settings = limit_threads(1)
    system = make_system(args.system)
    model, S, A = bench_set(system, args.n, args.seed)
    table: dict = {"settings": {**settings, "system": system.name, "n": len(S)}}
    print(f"{system.name}: {len(S)} states; threads {settings}")
    print(f"{'filter':<6} {'path':<10} {'p50 ms':>9} {'p99 ms':>9} {'x p50':>7} {'x p99':>7}")
    for kind in ("qp", "sos"):
        opts = {} if kind == "qp" else {"barrier": args.barrier}
        filters = {p: make_filter(kind, system, model, fast_path=(p == "fast"), **opts) for p in ("reference", "fast")}
        calls = time_calls(filters, S, A, args.seed)
        tb, ans_b = time_batch(filters["fast"], S, A, args.repeats)
        same = calls["reference"][1] == calls["fast"][1] == ans_b
        ref = calls["reference"][0] * 1e3
        rows = {
            "reference": (np.percentile(ref, 50), np.percentile(ref, 99)),
            "fast": tuple(np.percentile(calls["fast"][0] * 1e3, q) for q in (50, 99)),
            # the batch: time per state of each batched call over all states (no per-state percentile exists)
            "batch": tuple(np.percentile(tb * 1e3 / len(S), q) for q in (50, 99)),
        }
        for path, (p50, p99) in rows.items():
            print(
                f"{kind:<6} {path:<10} {p50:>9.4f} {p99:>9.4f} {rows['reference'][0] / p50:>6.2f}x {rows['reference'][1] / p99:>6.2f}x"
            )
        print(f"{kind:<6} same actions, certified flags and statuses on all three paths: {same}")
        table[kind] = {
            path: {"p50_ms": float(p50), "p99_ms": float(p99), "speedup_p50": float(rows["reference"][0] / p50)}
            for path, (p50, p99) in rows.items()
        }
        table[kind]["same_decisions"] = bool(same)
        table[kind]["batch_ms_per_call"] = (tb * 1e3).tolist()
        if args.profile:
            for path, flt in filters.items():
                parts = profile(flt, S, A)
                table[kind][f"profile_{path}"] = parts
                total = parts["certify (all)"]
                print(f"  {kind} {path} path, profiled ms per call (share of certify):")
                for label, ms in parts.items():
                    print(f"    {label:<44} {ms:8.4f}  {ms / total:6.1%}")
        if args.profile:
            lay = layer_overhead(system, model, kind, min(len(S), 1000), args.seed)
            table[kind]["layer"] = lay
            print(
                f"  {kind} layer step (fast path, model check on): p50 / p99 {lay['step'][0]:.4f} / "
                f"{lay['step'][1]:.4f} ms, of which outside the filter {lay['step_minus_filter'][0]:.4f} / "
                f"{lay['step_minus_filter'][1]:.4f} ms"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
