"""The checks a system's params dataclass makes of its fields (the `env.*` keys), one error message each.

Each check raises a ValueError that names the first bad field by its config key (`env.NAME`) and its value, so a
bad `--set env.dt=-1` is reported as that key; a value that is not a number at all (a string, None) is refused the
same way rather than failing inside numpy.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class P:
...     dt: float = -0.1
>>> require_positive(P(), ("dt",))
Traceback (most recent call last):
...
ValueError: env.dt must be a positive finite number, got -0.1
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable


def _finite_number(v) -> bool:
    return isinstance(v, numbers.Real) and math.isfinite(v)


def require_positive(params, names: Iterable[str]) -> None:
    """Every field of `names` is a positive finite number."""
    for name in names:
        v = getattr(params, name)
        if not (_finite_number(v) and v > 0):
            raise ValueError(f"env.{name} must be a positive finite number, got {v!r}")


def require_nonnegative(params, names: Iterable[str]) -> None:
    """Every field of `names` is a finite number >= 0."""
    for name in names:
        v = getattr(params, name)
        if not (_finite_number(v) and v >= 0):
            raise ValueError(f"env.{name} must be a finite number >= 0, got {v!r}")


def require_positive_integer(params, names: Iterable[str]) -> None:
    """Every field of `names` is a whole number >= 1 (an int or an integral float; not a bool)."""
    for name in names:
        v = getattr(params, name)
        if isinstance(v, bool) or not _finite_number(v) or int(v) != v or v < 1:
            raise ValueError(f"env.{name} must be a positive integer, got {v!r}")
