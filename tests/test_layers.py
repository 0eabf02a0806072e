"""Dependencies point one way (docs/architecture.md): no module imports a higher layer, not even inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "sosrl"

#: bottom to top; a module may import its own layer and the layers below it
LAYERS = [
    {"polynomial", "grids", "io", "lock", "chebyshev", "univariate", "control", "extras"},  # shared utilities
    {"systems", "envs"},
    {"models"},
    {"sos"},
    {"barriers"},
    {"filters"},
    {"layer", "agents", "compensator"},
    {"config"},
    {"experiments", "bench", "safe_env"},
    {"plots"},
    {"commands", "cli", "__init__", "__main__"},
]


def _layer(top: str) -> int:
    for k, names in enumerate(LAYERS):
        if top in names:
            return k
    raise KeyError(top)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        yield rel, rel.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level sosrl subpackage) of every `sosrl.*` import in the file, at any depth of the code."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "sosrl" and len(parts) > 1:
                out.append((node.lineno, parts[1]))
    return out


def test_every_module_belongs_to_a_layer():
    unknown = sorted({top for _, top in _modules() if top not in set().union(*LAYERS) and top != "presets"})
    assert not unknown, f"modules outside the layer table: {unknown}"


@pytest.mark.parametrize("rel,top", [(r, t) for r, t in _modules() if t != "presets"], ids=lambda v: str(v))
def test_no_module_imports_a_higher_layer(rel, top):
    own = _layer(top)
    bad = [
        (line, name) for line, name in _imports(PACKAGE / rel) if name in set().union(*LAYERS) and _layer(name) > own
    ]
    assert not bad, f"sosrl/{rel} (layer {own}) imports higher layers: {bad}"
