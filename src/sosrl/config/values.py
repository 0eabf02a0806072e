"""Values of configuration keys: the checks every section uses and the coercion of a mapping into its dataclass."""

from __future__ import annotations

import dataclasses
import types
import typing


def choice(key, value, allowed):
    if value not in allowed:
        raise ValueError(f"{key} must be one of {', '.join(map(str, allowed))}; got {value!r}")


def positive(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v != v:
        raise ValueError(f"{key} must be > 0, got {v!r}")


def nonneg(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
        raise ValueError(f"{key} must be >= 0, got {v!r}")


def plain(x):
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    return x


def build_section(cls, data: dict, prefix: str, field_types: dict | None = None):
    """The dataclass `cls` from a mapping of its fields, each coerced to its annotated type (`field_types`
    overrides a field's type); ValueError naming the key for an unknown key or a value of the wrong type."""
    if not isinstance(data, dict):
        raise ValueError(f"config section {prefix.rstrip('.') or 'top level'} must be a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown config key {prefix}{sorted(unknown)[0]!r}; known: {', '.join(sorted(names))}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        tp = (field_types or {}).get(f.name, hints[f.name])
        kwargs[f.name] = coerce(tp, data[f.name], prefix + f.name)
    try:
        return cls(**kwargs)
    except ValueError:
        raise
    except TypeError as err:
        raise ValueError(f"bad config section {prefix.rstrip('.')}: {err}") from None


def coerce(tp, v, key):
    """`v` as the annotated type `tp` (bool, int, float, str, tuples, dicts, dataclasses, `X | None` and other
    unions tried in order); other annotations pass `v` through. ValueError naming `key` otherwise."""
    if dataclasses.is_dataclass(tp):
        return build_section(tp, v, key + ".")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if v is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return coerce(arg, v, key)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if len(errors) == 1 else f"{key} has the wrong type: {'; '.join(errors)}")
    if tp is typing.Any or tp is object:
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise ValueError(f"{key} must be true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                return int(v)
            raise ValueError(f"{key} must be an integer, got {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{key} must be a number, got {v!r}")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise ValueError(f"{key} must be a string, got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"{key} must be a list, got {v!r}")
        item = typing.get_args(tp)[0]
        return tuple(coerce(item, x, key) for x in v)
    if tp is dict or origin is dict:
        if not isinstance(v, dict):
            raise ValueError(f"{key} must be a mapping, got {v!r}")
        return dict(v)
    return v
