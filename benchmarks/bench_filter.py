"""Per-step filter timing (not run in CI): `python benchmarks/bench_filter.py [--json FILE] [--n N]`.

The same as `sosrl bench filter`; see `sosrl.bench` for what is timed and how.
"""

import sys

from sosrl.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "filter", *sys.argv[1:]]))
