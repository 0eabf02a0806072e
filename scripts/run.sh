#!/usr/bin/env bash
# Quick start, part 1: set up and run the main job on its embedded defaults.
# Extra arguments go to `sosrl reproduce` (e.g. --out DIR, --seeds 10, --episodes 150).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
if [ "$#" -eq 0 ]; then
  set -- --quick --out results/quick
fi
exec sosrl reproduce "$@"
