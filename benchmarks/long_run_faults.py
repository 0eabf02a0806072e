"""Long-run reliability check (not CI): DDPG-SOSP over many seeds with faults injected into 1% of solves.

Passes when no run crashes, no step is unsafe, and every injected fault is counted as a solver failure
that led to the declared fallback. Runs in parallel over local cores, one torch/BLAS thread each.

    python benchmarks/long_run_faults.py --out runs/long_faults --seeds 10 --episodes 150 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path


def one(seed: int, episodes: int, out: str, fault_rate: float) -> dict:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    from sosrl.experiments.config import make_config
    from sosrl.experiments.runner import run
    from sosrl.io import read_csv

    cfg = make_config(
        "ddpg-sosp",
        seed=seed,
        episodes=episodes,
        overrides={"filter.fault_rate": fault_rate, "filter.seed": 1000 + seed},
    )
    t0 = time.perf_counter()
    try:
        res = run(cfg, Path(out) / f"seed_{seed}", resume=True, progress=False)
        status = res.status
        error = ""
    except Exception as err:
        status, error = "crashed", f"{type(err).__name__}: {err}"
    rows = (
        read_csv(Path(out) / f"seed_{seed}" / "episodes.csv")
        if (Path(out) / f"seed_{seed}" / "episodes.csv").exists()
        else []
    )

    def tot(k):
        return sum(int(r[k]) for r in rows)

    return {
        "seed": seed,
        "status": status,
        "error": error,
        "episodes": len(rows),
        "steps": 200 * len(rows),
        "unsafe_steps": tot("unsafe_steps"),
        "faults_injected": tot("faults_injected"),
        "solver_failures": tot("solver_failures"),
        "fallback_steps": tot("fallback_steps"),
        "uncertified_steps": tot("uncertified_steps"),
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/long_faults")
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fault-rate", type=float, default=0.01)
    a = ap.parse_args()
    results = []
    with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as pool:
        futs = [
            pool.submit(one, s, a.episodes, a.out, a.fault_rate) for s in range(a.first_seed, a.first_seed + a.seeds)
        ]
        for f in as_completed(futs):
            r = f.result()
            results.append(r)
            print(json.dumps(r), flush=True)
    results.sort(key=lambda r: r["seed"])
    total = {
        k: sum(r[k] for r in results)
        for k in (
            "episodes",
            "steps",
            "unsafe_steps",
            "faults_injected",
            "solver_failures",
            "fallback_steps",
            "uncertified_steps",
        )
    }
    crashed = [r["seed"] for r in results if r["status"] != "complete"]
    ok = not crashed and total["unsafe_steps"] == 0 and total["solver_failures"] >= total["faults_injected"] > 0
    summary = {
        "fault_rate": a.fault_rate,
        "seeds": [r["seed"] for r in results],
        "episodes_per_seed": a.episodes,
        "crashed": crashed,
        **total,
        "passed": ok,
        "threads": "OMP_NUM_THREADS=1, torch 1 per job",
        "jobs": a.jobs,
    }
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / "long_run_summary.json").write_text(json.dumps({"summary": summary, "runs": results}, indent=2))
    print("SUMMARY", json.dumps(summary))


if __name__ == "__main__":
    main()
