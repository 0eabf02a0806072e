#!/usr/bin/env bash
# Build the documentation site into site/ (MkDocs Material; the API reference from the docstrings).
# --strict: a broken link, a missing reference or a docstring that does not render fails the build.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
exec mkdocs build --strict --site-dir site "$@"
