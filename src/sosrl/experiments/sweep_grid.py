"""The grid file of a sweep (the format: `sosrl.experiments.sweep`): its cells and their validation.

`parse_grid` checks a parsed grid before any run starts: unknown keys, empty axes or cells, duplicate values or
names, an axis key set elsewhere too, folder names that clash or are too long, and every cell's configuration
(bad config keys or values) are errors that name what is wrong.
"""

from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from sosrl.config.text import read_yaml_file
from sosrl.experiments.config import ALGOS
from sosrl.experiments.reproduce import DEFAULTS, Reproduction

GRID_KEYS = ("algos", "seeds", "episodes", "set", "axes", "cells")
CELL_KEYS = ("name", "set")
MAX_NAME_BYTES = 200  # file systems allow 255 bytes per folder name
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=,@+-]*$")


@dataclass(frozen=True)
class SweepCell:
    """One cell of the grid: its folder name, its overrides, and its point on the axes (key -> value)."""

    name: str
    overrides: dict
    axis_values: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Grid:
    """A validated grid file (see the module docstring)."""

    algos: tuple[str, ...]
    seeds: tuple[int, ...]
    episodes: int
    common: dict
    axes: dict
    named: tuple[tuple[str, dict], ...]

    def cells(self) -> list[SweepCell]:
        """Every cell: each named cell (or one unnamed) at each point of the axes, in file order."""
        named = list(self.named) or [("", {})]
        keys = list(self.axes)
        points = list(itertools.product(*(self.axes[k] for k in keys))) if keys else [()]
        out = []
        for (cell_name, cell_set), point in itertools.product(named, points):
            values = dict(zip(keys, point))
            parts = ([cell_name] if cell_name else []) + [f"{_slug(k)}={_slug(v)}" for k, v in values.items()]
            out.append(SweepCell(",".join(parts) or "base", {**self.common, **cell_set, **values}, values))
        return out

    def reproduction(self, cell: SweepCell) -> Reproduction:
        return Reproduction(self.algos, self.seeds, self.episodes, dict(cell.overrides))

    def to_json(self) -> dict:
        return {
            "algos": list(self.algos),
            "seeds": list(self.seeds),
            "episodes": self.episodes,
            "set": self.common,
            "axes": self.axes,
            "cells": [{"name": n, "set": s} for n, s in self.named],
        }


def _slug(value) -> str:
    """A value as part of a folder name: 1.5, true, 16x16, ddpg-qp@filter.gamma_b."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "null"
    elif isinstance(value, (list, tuple)):
        text = "x".join(_slug(v) for v in value)
    elif isinstance(value, dict):
        text = json.dumps(value, sort_keys=True)
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9._=@+-]", "-", text.replace(":", "@"))


def _mapping(where: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a mapping of config keys to values, got {value!r}")
    for k in value:
        if not isinstance(k, str) or not k.strip():
            raise ValueError(f"{where}: config keys must be non-empty strings, got {k!r}")
    return dict(value)


def _parse_algos(data: dict, source: str) -> list[str]:
    algos = data.get("algos", list(ALGOS))
    if isinstance(algos, str) or not isinstance(algos, list) or not algos:
        raise ValueError(f"{source}: algos must be a non-empty list of {', '.join(ALGOS)}; got {algos!r}")
    for a in algos:
        if a not in ALGOS:
            raise ValueError(f"{source}: unknown algorithm {a!r} in algos; choose from {', '.join(ALGOS)}")
    if len(set(algos)) != len(algos):
        raise ValueError(f"{source}: algos lists an algorithm twice: {algos!r}")
    return algos


def _parse_seeds(data: dict, source: str) -> list[int]:
    seeds = data.get("seeds", DEFAULTS["seeds"])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"{source}: seeds must be a positive number of seeds or a list of seeds, got {seeds}")
        seeds = list(range(seeds))
    if (
        not isinstance(seeds, list)
        or not seeds
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
    ):
        raise ValueError(
            f"{source}: seeds must be a positive integer or a non-empty list of non-negative integers, got {seeds!r}"
        )
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{source}: seeds lists a seed twice: {seeds!r}")
    return seeds


def _parse_axes(data: dict, source: str, common: dict, algos: list[str]) -> dict:
    axes: dict[str, list] = {}
    if "axes" not in data:
        return axes
    raw = _mapping(f"{source}: axes", data["axes"])
    if not raw:
        raise ValueError(f"{source}: axes is empty; give each config key a list of values, or drop axes")
    for key, values in raw.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{source}: axis {key!r} must be a non-empty list of values, got {values!r}")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ValueError(f"{source}: axis {key!r} lists a value twice: {values!r}")
        if key in common:
            raise ValueError(f"{source}: {key!r} is an axis and is also under set; keep it in one place")
        scope = key.split(":", 1)[0] if ":" in key else None
        if scope is not None and scope in ALGOS and scope not in algos:
            raise ValueError(f"{source}: axis {key!r} applies to {scope}, which is not in algos {algos}")
        axes[key] = list(values)
    return axes


def _parse_cells(data: dict, source: str, axes: dict) -> list[tuple[str, dict]]:
    named: list[tuple[str, dict]] = []
    if "cells" not in data:
        return named
    cells = data["cells"]
    if not isinstance(cells, list) or not cells:
        raise ValueError(f"{source}: cells must be a non-empty list of {{name: ..., set: {{...}}}}, got {cells!r}")
    for i, cell in enumerate(cells):
        if not isinstance(cell, dict):
            raise ValueError(f"{source}: cells[{i}] must be a mapping with name and set, got {cell!r}")
        bad = [k for k in cell if k not in CELL_KEYS]
        if bad:
            raise ValueError(f"{source}: cells[{i}]: unknown key {bad[0]!r}; known: {', '.join(CELL_KEYS)}")
        name = cell.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(
                f"{source}: cells[{i}]: name must be a folder name of letters, digits and "
                f"._=,@+- (not starting with a symbol), got {name!r}"
            )
        if any(name == n for n, _ in named):
            raise ValueError(f"{source}: two cells are named {name!r}")
        cell_set = _mapping(f"{source}: cell {name!r}: set", cell.get("set"))
        for key in cell_set:
            if key in axes:
                raise ValueError(f"{source}: {key!r} is an axis and is also set by cell {name!r}; keep it in one place")
        named.append((name, cell_set))
    return named


def _check_cells(grid: Grid, source: str) -> None:
    """Every cell's folder name is unique and short enough, and its configuration resolves."""
    names: dict[str, SweepCell] = {}
    for cell in grid.cells():
        if cell.name in names:
            raise ValueError(f"{source}: two cells get the folder name {cell.name!r}; rename a named cell")
        if len(cell.name.encode()) > MAX_NAME_BYTES:
            raise ValueError(
                f"{source}: the cell folder name {cell.name[:60]!r}... is longer than "
                f"{MAX_NAME_BYTES} bytes; use fewer axes or named cells"
            )
        names[cell.name] = cell
        try:
            repro = grid.reproduction(cell)
            for algo in repro.algos:
                repro.config(algo, repro.seeds[0])
        except ValueError as err:
            raise ValueError(f"{source}: cell {cell.name!r}: {err}") from None


def parse_grid(data, source: str = "grid") -> Grid:
    """Validate a grid (the parsed YAML) and resolve every cell's configuration; ValueError names the fault."""
    if not isinstance(data, dict):
        raise ValueError(f"{source} must hold a mapping with the keys {', '.join(GRID_KEYS)}")
    unknown = [k for k in data if k not in GRID_KEYS]
    if unknown:
        raise ValueError(f"{source}: unknown key {unknown[0]!r}; known: {', '.join(GRID_KEYS)}")
    algos = _parse_algos(data, source)
    seeds = _parse_seeds(data, source)
    episodes = data.get("episodes", DEFAULTS["episodes"])
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"{source}: episodes must be a positive integer, got {episodes!r}")
    common = _mapping(f"{source}: set", data.get("set"))
    axes = _parse_axes(data, source, common, algos)
    named = _parse_cells(data, source, axes)
    grid = Grid(tuple(algos), tuple(seeds), episodes, common, axes, tuple(named))
    _check_cells(grid, source)
    return grid


def load_grid(path: str | Path) -> Grid:
    """Read and validate a grid file (YAML); ValueError names the file and the fault."""
    p = Path(path)
    return parse_grid(read_yaml_file(p, "grid file"), f"grid file {p}")
