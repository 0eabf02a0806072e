"""Safety filters, one per file, each registering itself in FILTERS."""

from sosrl.filters import cbf_qp as _cbf_qp  # noqa: F401  (registers "qp")
from sosrl.filters import cbf_sos as _cbf_sos  # noqa: F401  (registers "sos"; pydrake is a dependency)
from sosrl.filters import passthrough as _passthrough  # noqa: F401  (registers "none")
from sosrl.filters.base import FILTERS, BatchResult, FilterResult, SafetyFilter, register_filter


def make_filter(kind: str, system, model, **kwargs) -> SafetyFilter:
    if kind not in FILTERS:
        raise ValueError(f"unknown filter {kind!r}; choose one of {sorted(FILTERS)}")
    return FILTERS[kind](system, model, **kwargs)


__all__ = ["FILTERS", "BatchResult", "FilterResult", "SafetyFilter", "make_filter", "register_filter"]
