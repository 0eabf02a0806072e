"""A griffe extension for the API reference: doctest examples in docstrings are shown as code blocks.

The package's docstrings carry runnable doctests (`>>>` lines, run by pytest) without a section title; as
plain Markdown their brackets would read as links. Each run of doctest lines (up to the next blank line) is
wrapped in a fenced `pycon` block when the docstring is loaded; the source is unchanged.
"""

from __future__ import annotations

import griffe


def fence_doctests(text: str) -> str:
    """`text` with every doctest block (a `>>>` line up to the next blank line) inside a ```pycon fence."""
    out: list[str] = []
    in_block = False
    indent = ""
    for line in text.splitlines():
        stripped = line.lstrip()
        if not in_block and stripped.startswith(">>>"):
            indent = line[: len(line) - len(stripped)]
            out.append(f"{indent}```pycon")
            in_block = True
        elif in_block and not stripped:
            out.append(f"{indent}```")
            in_block = False
        out.append(line)
    if in_block:
        out.append(f"{indent}```")
    return "\n".join(out)


class DoctestFences(griffe.Extension):
    """Fence the doctests of every object's docstring (`fence_doctests`)."""

    def on_instance(self, *, node, obj, agent, **kwargs) -> None:
        if obj.docstring is not None and ">>>" in obj.docstring.value:
            obj.docstring.value = fence_doctests(obj.docstring.value)
