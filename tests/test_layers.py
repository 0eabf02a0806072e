"""Dependencies point one way (docs/architecture.md): no module imports a higher layer, not even inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "sosrl"

#: bottom to top; a module may import its own layer and the layers below it
LAYERS = [
    {"polynomial", "grids", "io", "lock", "chebyshev", "univariate", "control", "extras", "formats"},  # utilities
    {"systems", "envs"},
    {"models"},
    {"sos"},
    {"barriers"},
    {"filters"},
    {"layer", "agents", "compensator", "excitation"},
    {"config"},
    {"pipeline"},
    {"safe_env", "safe_vec_env"},
    {"experiments", "bench"},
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


#: The plots read result files only: a plot module may import the file helpers (`io`), the file formats (`formats`:
#: the result folders' readers and the figures' inputs) and other plot modules, and nothing that these import may
#: reach further (no system, model, barrier or experiment code, not even through a format). What a figure needs
#: from a system, a barrier or a rollout is written as a file by the experiment layer (`figure_inputs.json`,
#: `phase.npz`, `step_metrics.npz`).
PLOT_IMPORTS = {"plots", "formats", "io"}


def _module_path(name: str) -> Path | None:
    """The file of a module `sosrl.a.b` (a module or a package), None when it is not one of the package's."""
    parts = name.split(".")[1:]
    for path in (PACKAGE.joinpath(*parts).with_suffix(".py"), PACKAGE.joinpath(*parts) / "__init__.py"):
        if parts and path.exists():
            return path
    return None


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every `sosrl.*` module a file imports, at any depth (`from sosrl.a import b`: `sosrl.a`,
    and `sosrl.a.b` when b is a module)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("sosrl.")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.startswith("sosrl."):
            out.append((node.lineno, node.module))
            out += [
                (node.lineno, f"{node.module}.{a.name}") for a in node.names if _module_path(f"{node.module}.{a.name}")
            ]
    return out


def _reach(start: list[Path]) -> tuple[set[Path], list[str]]:
    """The package's files reachable by imports from `start`, and the imports outside PLOT_IMPORTS on the way."""
    todo, seen, bad = list(start), set(start), []
    while todo:
        path = todo.pop()
        for line, name in _imported_modules(path):
            if name.split(".")[1] not in PLOT_IMPORTS:
                bad.append(f"sosrl/{path.relative_to(PACKAGE)}:{line} imports {name}")
            target = _module_path(name)
            if target is not None and target not in seen:
                seen.add(target)
                todo.append(target)
    return seen, sorted(bad)


def test_plots_read_files_only():
    seen, bad = _reach(sorted((PACKAGE / "plots").rglob("*.py")))
    assert not bad, "the plots (and what they import) reach beyond io and the file formats: " + "; ".join(bad)
    assert {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in seen} == PLOT_IMPORTS


def test_the_plot_rule_names_what_a_writer_of_figure_inputs_imports():
    """The walk follows imports through other files and names the file and line of each forbidden one."""
    _, bad = _reach([PACKAGE / "experiments" / "figure_data.py"])
    assert any(b.startswith("sosrl/experiments/figure_data.py:") and "sosrl.systems" in b for b in bad)
    assert any(b.startswith("sosrl/experiments/phase_data.py:") and "sosrl.barriers.check" in b for b in bad)


def test_the_package_root_and_make_safe_env_load_no_experiment_code():
    """`import sosrl; sosrl.make_safe_env` is a plain import (no lazy attribute), and neither it nor the pipeline
    loads anything of `sosrl.experiments` (a fresh interpreter, so no other test's imports count)."""
    import subprocess
    import sys

    code = (
        "import sys, sosrl, sosrl.pipeline; from sosrl import make_safe_env; "
        "print(sorted(m for m in sys.modules if m.startswith('sosrl.experiments')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert "__getattr__" not in (PACKAGE / "__init__.py").read_text()
