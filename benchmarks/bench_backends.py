"""Wall time of the same reproduction on the local process pool and on a local Ray instance (not CI).

Runs `sosrl reproduce` as a fresh process per measurement, alternating the backends (local, ray, local,
ray, ...) so both see the same machine load, each into a new folder under --out, with the same number
of workers; then Ray's own start-up (ray.init + shutdown of a local instance) on its own. Prints a table
and writes --json. Thread settings: OMP/MKL/OPENBLAS_NUM_THREADS=1 and one torch thread per run, as set
by the backends.

    python benchmarks/bench_backends.py --out runs/bench_backends --repeats 2 \
        --algos ddpg,ddpg-qp,ddpg-sosp --episodes 20 --jobs 2
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

TIMING = {"filter_time_ms_mean", "filter_time_ms_p99", "wall_time_s", "episode_time_s"}
RAY_STARTUP = """
import json, logging, time
t0 = time.perf_counter()
import ray
t1 = time.perf_counter()
ray.init(num_cpus={jobs}, include_dashboard=False, logging_level=logging.WARNING)
t2 = time.perf_counter()
ray.get(ray.remote(num_cpus=1)(lambda: 1).remote())
t3 = time.perf_counter()
ray.shutdown()
t4 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "init_s": t2 - t1, "first_task_s": t3 - t2, "shutdown_s": t4 - t3}}))
"""


def values(run_dir: Path) -> list[dict]:
    with open(run_dir / "episodes.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


def one(backend: str, out: Path, args) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "sosrl.cli",
        "reproduce",
        "--out",
        str(out),
        "--algos",
        args.algos,
        "--seeds",
        str(args.seeds),
        "--episodes",
        str(args.episodes),
        "--jobs",
        str(args.jobs),
        "--backend",
        backend,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CI": "1"}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    m = re.search(r"Ray: .* ready in ([0-9.]+) s", proc.stderr)
    runs = {
        p.parent.name + "/" + p.name: json.loads((p / "run.json").read_text())["wall_time_s"]
        for p in sorted((out / "runs").glob("*/seed_*"))
    }
    return {
        "backend": backend,
        "wall_s": wall,
        "ray_init_s": float(m.group(1)) if m else 0.0,
        "runs_s": runs,
        "folder": str(out),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="a new folder for the measurement runs")
    ap.add_argument("--algos", default="ddpg,ddpg-qp,ddpg-sosp")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2, help="pairs of (local, ray) measurements")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    if a.out.exists() and any(a.out.iterdir()):
        raise SystemExit(f"{a.out} is not empty: choose a new --out")
    results = []
    for rep in range(a.repeats):
        for backend in ("local", "ray"):
            r = one(backend, a.out / f"{backend}_{rep}", a)
            r["repeat"] = rep
            results.append(r)
            print(
                f"repeat {rep} {backend:5s}: {r['wall_s']:7.1f} s (Ray start {r['ray_init_s']:.1f} s) "
                f"runs {r['runs_s']}",
                flush=True,
            )
    same = all(
        values(Path(r["folder"]) / "runs" / run) == values(Path(results[0]["folder"]) / "runs" / run)
        for r in results
        for run in r["runs_s"]
    )
    startup = subprocess.run(
        [sys.executable, "-c", RAY_STARTUP.format(jobs=a.jobs)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    ray_startup = json.loads(startup.stdout.strip().splitlines()[-1])
    print("\n| repeat | local pool (s) | Ray (s) | Ray / local | Ray start-up in it (s) |")
    print("|---|---|---|---|---|")
    for rep in range(a.repeats):
        loc, ray = (next(r for r in results if r["repeat"] == rep and r["backend"] == b) for b in ("local", "ray"))
        print(
            f"| {rep + 1} | {loc['wall_s']:.1f} | {ray['wall_s']:.1f} | {ray['wall_s'] / loc['wall_s']:.3f} | "
            f"{ray['ray_init_s']:.1f} |"
        )
    print(f"\nepisodes.csv values identical across all {len(results)} reproductions (timing columns aside): {same}")
    print(
        "Ray start-up alone (local instance, {} CPUs): {}".format(
            a.jobs, ", ".join(f"{k} {v:.2f}" for k, v in ray_startup.items())
        )
    )
    if a.json:
        a.json.write_text(
            json.dumps(
                {
                    "settings": vars(a) | {"out": str(a.out), "json": str(a.json)},
                    "results": results,
                    "identical": same,
                    "ray_startup": ray_startup,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
