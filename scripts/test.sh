#!/usr/bin/env bash
# Quick start, part 2: set up and run the test suite (the default tier; add -m slow for the slow one).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
python -m pytest -q -m "not slow" "$@"
