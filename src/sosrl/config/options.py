"""The `filter` and `barrier` sections: typed options of a registered filter and of the barrier re-synthesis.

Each section is a read-only mapping of the options it was given (`cfg.filter["kind"]`, `cfg.barrier.get(...)`),
with every value checked and coerced against the annotation of the constructor argument it feeds: the filter's
`__init__` (`filter.kind` names the filter of `sosrl.filters.FILTERS`) and the barrier manager's
(`sosrl.barriers.manager.BarrierManager`) plus the runner's own keys (`BARRIER_RUNNER_KEYS`). An unknown key or a
value of the wrong type is a ValueError naming it (`--set filter.slack_penalty=abc`: "filter.slack_penalty must be
a number"). The section keeps only the given options, so `config.yaml` and the configuration's hash hold what was
set; the constructors' defaults are the rest (docs/configuration.md lists them).
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Iterator, Mapping

from sosrl.barriers.manager import BarrierManager
from sosrl.barriers.planes_manager import PlanesManager
from sosrl.config.values import coerce, plain, positive
from sosrl.filters import FILTERS

#: the runner's keys of the barrier section (the schedule of re-synthesis) and their types
BARRIER_RUNNER_KEYS = {
    "resynthesize": bool,
    "resynthesize_at": tuple[int, ...],
    "warm_start": str | None,
    "method": str,
    "excite_every": int,
    "excite_until": int | None,
}
#: the barrier section's keys the barrier manager takes (its constructor's arguments)
BARRIER_MANAGER_KEYS = {
    "degree",
    "controller_degree",
    "gamma",
    "initial_budget_s",
    "update_budget_s",
    "box_lo",
    "box_hi",
    "cheb_degree",
    "solver",
    "cache",
    "initial_max_rounds",
    "update_max_rounds",
    "regions",
    "wall_gamma",
    "bound_grid",
    "fixed_point_iters",
    "recertify_first",
    "bound_headroom",
    "lqr_r",
    "box_scales",
    "tube_at",
    "tube_directions",
    "tube_headroom",
    "tube_regrow",
    "tube_keep",
}
BARRIER_KEYS: set[str] = set(BARRIER_RUNNER_KEYS) | BARRIER_MANAGER_KEYS


@functools.cache
def _constructor_types(cls: type) -> dict[str, object]:
    """The keyword arguments of `cls.__init__` (all but self, system, model) -> their annotation (Any when none)."""
    init = typing.cast(typing.Any, cls).__init__
    params = inspect.signature(init).parameters
    try:
        hints = typing.get_type_hints(init)
    except (NameError, TypeError):  # an annotation that does not resolve: the arguments are taken as they come
        hints = {}
    skip = {"self", "system", "model"}
    return {
        name: hints.get(name, typing.Any)
        for name, p in params.items()
        if name not in skip and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }


class _Section(Mapping):
    """A read-only mapping of checked options (the common part of FilterSection and BarrierSection)."""

    _options: dict

    def __getitem__(self, key: str):
        return self._options[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._options)

    def __len__(self) -> int:
        return len(self._options)

    def __eq__(self, other) -> bool:
        return isinstance(other, Mapping) and dict(self._options) == dict(other)

    def __hash__(self) -> int:
        return hash(tuple(sorted((k, repr(v)) for k, v in self._options.items())))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._options!r})"

    def to_dict(self) -> dict:
        """The options as a plain dict (what config.yaml holds)."""
        return dict(self._options)

    def __reduce__(self):
        return (type(self), (dict(self._options),))


class FilterSection(_Section):
    """`filter`: `kind` (a registered filter: "none", "qp", "sos", ...) and its constructor's keyword arguments.

    `kind` and `options` (the arguments without `kind`) are its typed reads; as a mapping it is what it was given.
    """

    def __init__(self, options: Mapping | None = None):
        opts = dict(options or {})
        kind = opts.get("kind")
        if kind not in FILTERS:
            raise ValueError(f"filter.kind must be one of {', '.join(sorted(FILTERS))}; got {kind!r}")
        types = _constructor_types(FILTERS[kind])
        checked = {"kind": kind}
        for key, value in opts.items():
            if key == "kind":
                continue
            if key not in types:
                raise ValueError(f"unknown config key 'filter.{key}' for filter {kind!r}; known: {', '.join(types)}")
            checked[key] = coerce(types[key], value, f"filter.{key}")
        self._options = checked

    @property
    def kind(self) -> str:
        return self._options["kind"]

    @property
    def options(self) -> dict:
        """The filter constructor's keyword arguments (the section without `kind`)."""
        return {k: v for k, v in self._options.items() if k != "kind"}


class BarrierSection(_Section):
    """`barrier`: the re-synthesis schedule (`resynthesize`, `resynthesize_at`, `warm_start`) and the barrier
    manager's options; `manager_options` are the latter, ready for `BarrierManager(**...)`."""

    def __init__(self, options: Mapping | None = None):
        opts = dict(options or {})
        hints = {**typing.get_type_hints(PlanesManager), **typing.get_type_hints(BarrierManager)}
        manager = {k: hints.get(k, typing.Any) for k in BARRIER_MANAGER_KEYS}
        checked = {}
        for key, value in opts.items():
            if key in BARRIER_RUNNER_KEYS:
                checked[key] = coerce(BARRIER_RUNNER_KEYS[key], value, f"barrier.{key}")
            elif key in manager:
                checked[key] = coerce(manager[key], value, f"barrier.{key}")
            else:
                raise ValueError(f"unknown config key 'barrier.{key}'; known: {', '.join(sorted(BARRIER_KEYS))}")
        _check_barrier(checked)
        self._options = {k: plain(v) for k, v in checked.items()}  # as config.yaml holds them (lists, not tuples)

    @property
    def resynthesize(self) -> bool:
        return bool(self._options.get("resynthesize", False))

    @property
    def manager_options(self) -> dict:
        """The options the barrier manager takes (the section without the runner's keys)."""
        return {k: v for k, v in self._options.items() if k not in BARRIER_RUNNER_KEYS}


def _check_barrier(opts: dict) -> None:
    """The barrier section's ranges (its types are checked by `coerce`)."""
    at = opts.get("resynthesize_at", ())
    if any(e < 1 for e in at):
        raise ValueError(f"barrier.resynthesize_at must be a list of episode numbers >= 1, got {list(at)!r}")
    if "degree" in opts and (not 2 <= opts["degree"] <= 8 or opts["degree"] % 2):
        raise ValueError(f"barrier.degree must be an even integer in 2..8, got {opts['degree']!r}")
    for k in ("initial_budget_s", "update_budget_s"):
        if k in opts:
            positive(f"barrier.{k}", opts[k])
    if "regions" in opts and opts["regions"] not in (1, 3):
        raise ValueError(f"barrier.regions must be 1 or 3, got {opts['regions']!r}")
    if "bound_grid" in opts and (not opts["bound_grid"] or any(k < 3 for k in opts["bound_grid"])):
        raise ValueError(
            f"barrier.bound_grid must be a list of node counts >= 3 (one per state), got {opts['bound_grid']!r}"
        )
    if opts.get("method", "sos") not in ("sos", "planes"):
        raise ValueError(f"barrier.method must be 'sos' or 'planes', got {opts['method']!r}")
    if "lqr_r" in opts and (not opts["lqr_r"] or any(not r > 0 for r in opts["lqr_r"])):
        raise ValueError(f"barrier.lqr_r must be a list of positive LQR weights, got {opts['lqr_r']!r}")
    bs = opts.get("box_scales")
    if bs is not None and (not bs or any(not 0 < v <= 1 for v in bs) or list(bs) != sorted(bs, reverse=True)):
        raise ValueError(f"barrier.box_scales must be a list of fractions in (0, 1], largest first, got {list(bs)!r}")
    if any(e < 1 for e in opts.get("tube_at", ())):
        raise ValueError(f"barrier.tube_at must be a list of episodes >= 1, got {list(opts['tube_at'])!r}")
    if opts.get("tube_directions", 10) < 10:
        raise ValueError(f"barrier.tube_directions must be an integer >= 10, got {opts['tube_directions']!r}")
    if not 0 <= opts.get("tube_headroom", 0.0) <= 10:
        raise ValueError(f"barrier.tube_headroom must be a number in [0, 10], got {opts['tube_headroom']!r}")
    if "tube_regrow" in opts and not isinstance(opts["tube_regrow"], bool):
        raise ValueError(f"barrier.tube_regrow must be true or false, got {opts['tube_regrow']!r}")
    tk = opts.get("tube_keep", 0)
    if isinstance(tk, bool) or not isinstance(tk, int) or tk < 0:
        raise ValueError(f"barrier.tube_keep must be an integer >= 0, got {tk!r}")
    for k in ("excite_every", "excite_until"):
        if opts.get(k) is not None and opts[k] < 0:
            raise ValueError(f"barrier.{k} must be an integer >= 0, got {opts[k]!r}")
    if opts.get("fixed_point_iters", 1) < 1:
        raise ValueError(f"barrier.fixed_point_iters must be an integer >= 1, got {opts['fixed_point_iters']!r}")
    bh = opts.get("bound_headroom", 0.0)
    if not 0 <= bh <= 10:
        raise ValueError(f"barrier.bound_headroom must be a number in [0, 10], got {bh!r}")
    wg = opts.get("wall_gamma")
    if wg is not None and not 0 < wg <= 1:
        raise ValueError(f"barrier.wall_gamma must be a number in (0, 1] or null, got {wg!r}")
