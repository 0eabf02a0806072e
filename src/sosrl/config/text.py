"""Configuration text: YAML files and `--set key=value` overrides, numbers read as YAML 1.2 reads them."""

from __future__ import annotations

import re
from pathlib import Path

import yaml


class _Loader(yaml.SafeLoader):
    """YAML's safe loader reading numbers as YAML 1.2 does: `1e6` and `2.36e13` are floats (YAML 1.1 needs a dot and
    a signed exponent, and would hand them over as strings)."""


_FLOAT_12 = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)?\.[0-9_]*(?:[eE][-+]?[0-9]+)?|[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+"""
    r"""|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"""
)
_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
for _first in "-+0123456789.":
    _Loader.yaml_implicit_resolvers.setdefault(_first, [])
    _Loader.yaml_implicit_resolvers[_first] = [
        r for r in _Loader.yaml_implicit_resolvers[_first] if r[0] != "tag:yaml.org,2002:float"
    ]
    _Loader.yaml_implicit_resolvers[_first].insert(0, ("tag:yaml.org,2002:float", _FLOAT_12))


def load_yaml(text: str):
    """A YAML document as plain data: safe (no objects), numbers as in YAML 1.2 (`1e6` is a float)."""
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no objects are built


def parse_overrides(items: list[str]) -> dict:
    """`key=value` strings -> {key: value}; values are YAML scalars or lists (never evaluated as code)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k:
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            out[k] = load_yaml(v)
        except yaml.YAMLError:
            out[k] = v
    return out


def read_yaml_file(path: str | Path, what: str):
    """The YAML document of the file at `path` (`load_yaml`); ValueError "`what` PATH does not exist" (or is not a
    file), or "... is not valid YAML" with the parser's message."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{what} {p} " + ("is not a file" if p.exists() else "does not exist"))
    try:
        return load_yaml(p.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{what} {p} is not valid YAML: {err}") from None


def load_config_file(path: str | Path) -> dict:
    """The mapping of keys of a YAML config file; ValueError naming the file when it is missing, not YAML or not
    a mapping."""
    p = Path(path)
    data = read_yaml_file(p, "config file") or {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {p} must hold a mapping of keys")
    return data
