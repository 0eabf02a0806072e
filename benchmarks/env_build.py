"""How long `make_safe_env` takes to build, per system and filter, against the pass-through env side by side.

Each (system, filter) is measured in a fresh process (the package imported before the clock starts, the disk
caches as an earlier run left them): the first build in that process (`first_s`: the env, its model, its filter
and, for the SOS filter, its program templates), then the median of `--repeats` further builds (`warm_s`: what
a second env of the same system costs, as in a vectorised or Ray run). Both include one `reset`. The baseline is
the pass-through env (`filter="none"`) of the same system measured the same way, so `ratio_first` and
`ratio_warm` say what the safety layer adds to building the env itself.

    python benchmarks/env_build.py [--systems pendulum,cartpole,car-following,acc:Acc] [--filters qp,sos]
        [--repeats 5] [--json FILE]

`acc:Acc` is the adaptive cruise control system of examples/acc.py, a system file outside the package.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from json_lines import line_writer

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: the measurement run in the fresh process: prints {"first_s": ..., "warm_s": ...}
PROBE = """
import json, statistics, sys, time
sys.path.insert(0, {examples!r})
import sosrl

def build():
    t0 = time.perf_counter()
    env = sosrl.make_safe_env({system!r}, filter={kind!r})
    env.reset(seed=0)
    return time.perf_counter() - t0

first = build()
warm = statistics.median(build() for _ in range({repeats}))
print(json.dumps({{"first_s": first, "warm_s": warm}}))
"""


def measure(system: str, kind: str, repeats: int) -> dict:
    """The first and warm build times of one (system, filter) in a fresh process (module docstring)."""
    code = PROBE.format(examples=str(EXAMPLES), system=system, kind=kind, repeats=repeats)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"building {system!r} with filter {kind!r} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="pendulum,cartpole,car-following,acc:Acc")
    ap.add_argument("--filters", default="qp,sos")
    ap.add_argument("--repeats", type=int, default=5, help="warm builds per process (their median is reported)")
    ap.add_argument("--json", default=None, help="also append every line to this file")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    emit = line_writer(args.json)
    for system in args.systems.split(","):
        base = measure(system, "none", args.repeats)
        for kind in args.filters.split(","):
            t = measure(system, kind, args.repeats)
            emit(
                {
                    "system": system,
                    "filter": kind,
                    "first_s": round(t["first_s"], 4),
                    "warm_s": round(t["warm_s"], 4),
                    "none_first_s": round(base["first_s"], 4),
                    "none_warm_s": round(base["warm_s"], 4),
                    "ratio_first": round(t["first_s"] / base["first_s"], 2),
                    "ratio_warm": round(t["warm_s"] / base["warm_s"], 2),
                }
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
