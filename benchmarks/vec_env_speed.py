"""The vectorised safe env against n separate safe envs, side by side: wall time per environment step.

For each n: `make_safe_vec_env(system, n, filter=...)` steps n plants with one `filter_batch` call per step; the
baseline steps n `make_safe_env` envs one after the other with the same proposals. Both run the same number of
steps (no between-episode work: episodes longer than the run); the decisions are compared (certified counts).
Prints one JSON line per (filter, n) with the time per env step of both and their ratio.

    python benchmarks/vec_env_speed.py --system pendulum --filters qp,sos --n 1,4,16 --steps 100
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import sosrl
from sosrl.safe_vec_env import make_safe_vec_env


def _proposals(steps: int, n: int, half: np.ndarray, seed: int = 0) -> np.ndarray:
    """(steps, n, m) proposals uniform over 1.5 x the action box (some the filter must correct)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (steps, n, len(half))) * half


def measure(system: str, kind: str, n: int, steps: int) -> dict:
    opts = {"env.episode_steps": steps + 1}
    venv = make_safe_vec_env(system, n, filter=kind, auto_update=False, **opts)
    singles = [sosrl.make_safe_env(system, filter=kind, **opts) for _ in range(n)]
    half = 0.5 * (venv.system.action_high - venv.system.action_low)
    A = _proposals(steps, n, half)
    venv.reset()
    for i, env in enumerate(singles):
        env.reset(seed=i)
    t0 = time.perf_counter()
    cert_v = 0
    for k in range(steps):
        _, _, _, infos = venv.step(A[k])
        cert_v += sum(bool(info["certified"]) for info in infos)
    t_vec = time.perf_counter() - t0
    t0 = time.perf_counter()
    cert_s = 0
    for k in range(steps):
        for i, env in enumerate(singles):
            cert_s += bool(env.step(A[k, i].astype(np.float32))[4]["certified"])
    t_single = time.perf_counter() - t0
    per = steps * n
    return {
        "system": system,
        "filter": kind,
        "n_envs": n,
        "steps": steps,
        "vec_ms_per_env_step": 1e3 * t_vec / per,
        "single_ms_per_env_step": 1e3 * t_single / per,
        "ratio_vec_over_single": t_vec / t_single,
        "certified_vec": cert_v,
        "certified_single": cert_s,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", default="pendulum")
    ap.add_argument("--filters", default="qp,sos")
    ap.add_argument("--n", default="1,4,16", help="comma-separated numbers of envs")
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args(argv)
    for kind in args.filters.split(","):
        for n in (int(x) for x in args.n.split(",")):
            print(json.dumps(measure(args.system, kind, n, args.steps)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
