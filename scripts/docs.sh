#!/usr/bin/env bash
# Build the documentation site into site/ (MkDocs Material; the API reference from the docstrings).
# --strict: a broken link, a missing reference or a docstring that does not render fails the build.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
# MkDocs Material announces its successor on every build; the site is built with MkDocs 1 (pyproject.toml)
export NO_MKDOCS_2_WARNING=1
exec mkdocs build --strict --site-dir site "$@"
