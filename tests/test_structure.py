"""Files with one job: no module of the package over 500 lines and no function over 80 (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "sosrl"
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 80


def _modules() -> list[str]:
    return [p.relative_to(PACKAGE).as_posix() for p in sorted(PACKAGE.rglob("*.py"))]


def _too_long(rel: str) -> list[str]:
    text = (PACKAGE / rel).read_text()
    out = []
    if len(text.splitlines()) > MAX_FILE_LINES:
        out.append(f"{rel}: {len(text.splitlines())} lines")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION_LINES:
                out.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    return out


@pytest.mark.parametrize("rel", _modules())
def test_module_and_functions_within_their_size(rel):
    assert not _too_long(rel), _too_long(rel)
