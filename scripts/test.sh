#!/usr/bin/env bash
# Quick start, part 2: set up and run the test suite (the default tier; add -m slow for the slow one).
# SOSRL_TEST_WORKERS sets the number of parallel workers (default: one per core).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# two workers per two cores (pytest-xdist); the tests that start process pools or Ray size them themselves
python -m pytest -q -n "${SOSRL_TEST_WORKERS:-auto}" -m "not slow" "$@"
