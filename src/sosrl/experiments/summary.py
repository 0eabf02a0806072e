"""Per-run and over-seed summaries of result folders: the numbers of `summary.csv` and `report.md`.

A result folder is what `sosrl.experiments.runner.run` writes (`episodes.csv`, `steps.csv`, `run.json`,
`config.yaml`); a reproduction folder holds them as `runs/{algo}/seed_{k}/`. Everything here reads
files only, so it works on finished, interrupted and synthetic folders alike.

Definitions (one per metric, the same as the published table, sosrl/data/published.json, for the pendulum):

- violating episode: an episode with `unsafe_steps > 0` or an episode metric of the system beyond its limit
  (`EpisodeMetric.limit`: above it for a "max" metric, below it for a "min" one; the pendulum:
  `max_abs_theta > theta_limit` = 1);
- `unsafe_steps`: the sum over episodes; the system's episode metrics (`system.episode_metrics`, the
  pendulum's `max_abs_theta`, `max_abs_thetadot`): reduced over episodes as each declares (max or min);
  their columns follow `unsafe_steps`, as in `summary_columns(system)`;
- `mean_return`: the mean episode return; `mean_return_last10`: over the last min(10, n) episodes;
- `intervention_rate`, `uncertified_rate`: intervention / uncertified steps over all steps of the run;
  `uncertified_steps_after_first`: the uncertified steps of episodes 2..n;
- `filter_time_ms_mean`: the per-step filter time, averaged over all steps (episode means weighted by
  their number of steps);
- `wall_time_s`: the run's training wall time (run.json, else the last episode's cumulative time);
- `wall_time_per_step_s`: `wall_time_s` over all steps;
- `model_violations`, `void_certified_steps`, `starts_outside_certified`: sums over episodes of the online
  model check's columns (empty for a run without a filter); `recovering_steps`: the sum of the steps that
  started outside the filter's certified set (counted among the uncertified ones; empty without a filter).
- `reference_mean_return`, `reference_return_last10`: the reference controller's return
  (`reference.csv`, see `sosrl.experiments.reference`) from the same initial states, over all episodes
  and over the same last min(10, n) episodes; `return_gap_last10` = `mean_return_last10` -
  `reference_return_last10` (0: as good as the reference, negative: worse);
- `iqm_return_last10`, `iqm_gap_last10` and their `_ci_low` / `_ci_high`: the interquartile mean over the
  algorithm's runs with at least one episode of `mean_return_last10` and `return_gap_last10`, and its 95%
  stratified-bootstrap confidence interval (`sosrl.experiments.stats`); one value per algorithm, repeated on each
  of its rows;
- `episodes_to_2x_reference` (sample efficiency): the first episode k such that from k to the run's
  last episode the moving mean of the return over the last min(10, j) episodes stays within 2x of the
  reference's moving mean over the same episodes (return_j >= 2 reference_j, returns being negative
  costs); empty (NaN) when the run never stays there (in particular when its last window is not).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from sosrl.experiments.config import ALGOS
from sosrl.experiments.results import run_system
from sosrl.experiments.stats import bootstrap_ci, iqm
from sosrl.formats.folders import (  # noqa: F401 - part of this module's interface
    REFERENCE_CSV,
    REFERENCE_JSON,
    WITHIN_FACTOR,
    WITHIN_WINDOW,
    episode_rows,
    load_reference_returns,
    moving_mean,
    read_run_json,
    run_dir_for,
)
from sosrl.formats.folders import csv_float as _float
from sosrl.io import atomic_write_text, read_csv, rows_to_csv

log = logging.getLogger(__name__)

ALGO_LABELS = {"ddpg": "DDPG", "ddpg-qp": "DDPG-QP", "ddpg-sosp": "DDPG-SOSP"}
DEFAULT_EPISODE_STEPS = 200

_HEAD = ["algo", "seed", "episodes", "violating_episodes", "unsafe_steps"]
_TAIL = [
    "mean_return",
    "mean_return_last10",
    "intervention_rate",
    "uncertified_rate",
    "filter_time_ms_mean",
    "wall_time_s",
    # extensions
    "status",
    "filter",
    "steps",
    "wall_time_per_step_s",
    "final_certified_area",
    "model_violations",
    "void_certified_steps",
    "starts_outside_certified",
    "recipe",
    "reference_mean_return",
    "reference_return_last10",
    "return_gap_last10",
    "episodes_to_2x_reference",
    "uncertified_steps_after_first",
    "recovering_steps",
    # interval estimates over the algorithm's runs (the same on each of its rows; `add_interval_estimates`)
    "iqm_return_last10",
    "iqm_return_last10_ci_low",
    "iqm_return_last10_ci_high",
    "iqm_gap_last10",
    "iqm_gap_last10_ci_low",
    "iqm_gap_last10_ci_high",
]
IDENTIFIERS = ("algo", "seed", "status", "filter", "recipe")


def summary_columns(system) -> list[str]:
    """summary.csv's header for runs of `system`: the system's episode metrics after `unsafe_steps`."""
    return [*_HEAD, *(m.name for m in system.episode_metrics), *_TAIL]


#: the pendulum's summary.csv header (the published table's columns first)
SUMMARY_COLUMNS = [*_HEAD, "max_abs_theta", "max_abs_thetadot", *_TAIL]
# Metrics aggregated over seeds (everything numeric except the identifiers); the pendulum's.
METRICS = [c for c in SUMMARY_COLUMNS if c not in IDENTIFIERS]


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


def _nanmax(values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return max(vals) if vals else math.nan


def _nanmin(values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return min(vals) if vals else math.nan


def _nansum(values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return float(sum(vals)) if vals else math.nan


def _nanmean(values: list[float], weights: list[float] | None = None) -> float:
    weights = weights or [1.0] * len(values)
    pairs = [(v, w) for v, w in zip(values, weights) if not math.isnan(v)]
    total = sum(w for _, w in pairs)
    return sum(v * w for v, w in pairs) / total if total > 0 else math.nan


def steps_per_episode(run_dir: Path, episodes: list[float]) -> list[float]:
    """Number of steps of each episode, counted in `steps.csv`; 200 per episode when it is absent."""
    path = Path(run_dir) / "steps.csv"
    if path.exists():
        counts = Counter(_float(r.get("episode")) for r in read_csv(path))
        if counts:
            return [float(counts.get(e, 0)) for e in episodes]
    if episodes:
        log.warning("%s has no steps.csv: assuming %d steps per episode", run_dir, DEFAULT_EPISODE_STEPS)
    return [float(DEFAULT_EPISODE_STEPS)] * len(episodes)


def episodes_within_factor(
    returns: list[float], reference: list[float], factor: float = WITHIN_FACTOR, window: int = WITHIN_WINDOW
) -> float:
    """The first episode (1-based) from which the moving mean of `returns` stays >= factor x the reference's.

    Both lists are per episode, in episode order, of equal length (returns are negative costs, so
    "within 2x" is `mean >= 2 * reference mean`). NaN when the last window is not within the factor.
    """
    if len(returns) != len(reference):
        raise ValueError(f"{len(returns)} returns but {len(reference)} reference returns")
    ok = [m >= factor * r for m, r in zip(moving_mean(returns, window), moving_mean(reference, window))]
    if not ok or not ok[-1]:
        return math.nan
    k = len(ok)
    while k > 0 and ok[k - 1]:
        k -= 1
    return float(k + 1)


def _beyond(value: float, metric) -> bool:
    """True when an episode's metric value breaks the metric's limit (NaN and no limit: False)."""
    if metric.limit is None or math.isnan(value):
        return False
    return value < metric.limit if metric.reduce == "min" else value > metric.limit


#: episodes.csv columns a summary row is computed from (besides the system's episode metrics)
_SUMMARIZED = (
    "episode",
    "return",
    "unsafe_steps",
    "intervention_steps",
    "uncertified_steps",
    "filter_time_ms_mean",
    "wall_time_s",
    "certified_area",
    "model_violations",
    "void_certified_steps",
    "start_outside_certified",
    "recovering_steps",
)


def _reference_columns(col: dict[str, list[float]], reference: dict[int, float] | None, mean_last10: float) -> dict:
    """The summary's reference columns of a run (NaN without a reference for each of its episodes)."""
    n = len(col["episode"])
    ref = [math.nan] * n
    if reference:
        ref = [reference.get(int(e), math.nan) if not math.isnan(e) else math.nan for e in col["episode"]]
    if not (n > 0 and not any(math.isnan(v) for v in ref)):
        return dict.fromkeys(
            ("reference_mean_return", "reference_return_last10", "return_gap_last10", "episodes_to_2x_reference"),
            math.nan,
        )
    ref_last10 = _nanmean(ref[-10:])
    return {
        "reference_mean_return": _nanmean(ref),
        "reference_return_last10": ref_last10,
        "return_gap_last10": mean_last10 - ref_last10,
        "episodes_to_2x_reference": episodes_within_factor(col["return"], ref),
    }


def summarize_run(
    run_dir: Path,
    algo: str | None = None,
    seed: int | None = None,
    reference: dict[int, float] | None = None,
    system=None,
) -> dict:
    """One summary row (`summary_columns(system)`, in that order) from a result folder.

    `algo` and `seed` default to run.json's; `system` to the run's (config.yaml; the pendulum without
    one). A folder without episodes gives counts of 0 and NaN metrics, with its status ("missing" when
    there is no run.json). `reference`: episode -> the reference controller's return from that episode's
    start (the reference columns stay NaN without it, or when it misses one of the run's episodes).
    """
    run_dir = Path(run_dir)
    system = system if system is not None else run_system(run_dir)
    metrics = system.episode_metrics
    meta = read_run_json(run_dir)
    rows = episode_rows(run_dir)
    n = len(rows)
    col = {c: [r.get(c, math.nan) for r in rows] for c in (*_SUMMARIZED, *(m.name for m in metrics))}
    steps = steps_per_episode(run_dir, col["episode"])
    total_steps = sum(steps)
    unsafe = [0.0 if math.isnan(u) else u for u in col["unsafe_steps"]]
    violating = sum(1 for i, u in enumerate(unsafe) if u > 0 or any(_beyond(col[m.name][i], m) for m in metrics))

    def rate(name: str) -> float:
        vals = [v for v in col[name] if not math.isnan(v)]
        return sum(vals) / total_steps if total_steps > 0 and vals else math.nan

    wall = _float(meta.get("wall_time_s"))
    if math.isnan(wall) and n:
        wall = _nanmax(col["wall_time_s"])
    areas = [a for a in col["certified_area"] if not math.isnan(a)]
    mean_last10 = _nanmean(col["return"][-10:])
    uncertified_later = [u for e, u in zip(col["episode"], col["uncertified_steps"]) if e > 1]
    return {
        "algo": algo if algo is not None else meta.get("algo", ""),
        "seed": int(seed if seed is not None else meta.get("seed", -1)),
        "episodes": n,
        "violating_episodes": violating,
        "unsafe_steps": int(sum(unsafe)),
        **{m.name: (_nanmin if m.reduce == "min" else _nanmax)(col[m.name]) for m in metrics},
        "mean_return": _nanmean(col["return"]),
        "mean_return_last10": mean_last10,
        "intervention_rate": rate("intervention_steps"),
        "uncertified_rate": rate("uncertified_steps"),
        "filter_time_ms_mean": _nanmean(col["filter_time_ms_mean"], steps),
        "wall_time_s": wall,
        "status": meta.get("status", "missing"),
        "filter": meta.get("filter", ""),
        "steps": int(total_steps),
        "wall_time_per_step_s": wall / total_steps if total_steps > 0 else math.nan,
        "final_certified_area": areas[-1] if areas else math.nan,
        "model_violations": _nansum(col["model_violations"]),
        "void_certified_steps": _nansum(col["void_certified_steps"]),
        "starts_outside_certified": _nansum(col["start_outside_certified"]),
        "recipe": meta.get("recipe", ""),
        **_reference_columns(col, reference, mean_last10),
        "uncertified_steps_after_first": _nansum(uncertified_later) if n > 1 else math.nan,
        "recovering_steps": _nansum(col["recovering_steps"]),
    }


def discover_runs(root: Path) -> list[tuple[str, int, Path]]:
    """(algo, seed, folder) for every `runs/{algo}/seed_{k}` folder under a reproduction, sorted."""
    found: list[tuple[str, int, Path]] = []
    runs = Path(root) / "runs"
    if not runs.is_dir():
        return found
    for algo_dir in runs.iterdir():
        if not algo_dir.is_dir():
            continue
        for seed_dir in algo_dir.glob("seed_*"):
            try:
                seed = int(seed_dir.name.removeprefix("seed_"))
            except ValueError:
                continue
            found.append((algo_dir.name, seed, seed_dir))
    order = {a: i for i, a in enumerate(ALGOS)}
    return sorted(found, key=lambda t: (order.get(t[0], len(order)), t[0], t[1]))


def summarize_reproduction(
    root: Path,
    algos: list[str] | None = None,
    seeds: list[int] | None = None,
) -> list[dict]:
    """Summary rows for the runs of a reproduction folder (all found, or the given algos x seeds).

    The reference columns come from the folder's reference.csv when it exists.
    """
    reference = load_reference_returns(root)
    system = None
    if algos is None or seeds is None:
        found = discover_runs(root)
        pairs = [(a, s) for a, s, _ in found if (algos is None or a in algos) and (seeds is None or s in seeds)]
    else:
        pairs = [(a, s) for a in algos for s in seeds]
    for a, s in pairs:  # one system per reproduction: the first run's with a config.yaml
        if (run_dir_for(root, a, s) / "config.yaml").exists():
            system = run_system(run_dir_for(root, a, s))
            break
    rows = [summarize_run(run_dir_for(root, a, s), a, s, reference.get(s), system) for a, s in pairs]
    add_interval_estimates(rows)
    return rows


#: summary columns with interval estimates over an algorithm's runs -> the per-run column they estimate
INTERVAL_ESTIMATES = {"iqm_return_last10": "mean_return_last10", "iqm_gap_last10": "return_gap_last10"}


def add_interval_estimates(rows: list[dict]) -> None:
    """Set the `iqm_*` columns of every row: the interquartile mean over its algorithm's runs (those with an episode)
    and the 95% stratified-bootstrap interval (`sosrl.experiments.stats`), in place."""
    by_algo: dict[str, list[dict]] = {}
    for r in rows:
        by_algo.setdefault(r["algo"], []).append(r)
    for rs in by_algo.values():
        done = [r for r in rs if r.get("episodes", 0) > 0]
        for name, source in INTERVAL_ESTIMATES.items():
            values = [_float(r.get(source)) for r in done]
            centre = iqm(values)
            low, high = bootstrap_ci(values) if not math.isnan(centre) else (math.nan, math.nan)
            for r in rs:
                r[name], r[f"{name}_ci_low"], r[f"{name}_ci_high"] = centre, low, high


def row_columns(rows: list[dict]) -> list[str]:
    """The columns of summary rows in their order (the union over rows); SUMMARY_COLUMNS for no rows."""
    if not rows:
        return list(SUMMARY_COLUMNS)
    return list(dict.fromkeys(k for r in rows for k in r))


def write_summary_csv(rows: list[dict], path: Path) -> None:
    """summary.csv with the rows' columns (`summary_columns` of their system)."""
    atomic_write_text(Path(path), rows_to_csv(rows, row_columns(rows)))


@dataclass(frozen=True)
class Spread:
    """A metric over seeds: mean, sample standard deviation (0 for one seed), min, max, count."""

    mean: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, values: list[float]) -> Spread:
        vals = [float(v) for v in values if not math.isnan(float(v))]
        if not vals:
            return cls(math.nan, math.nan, math.nan, math.nan, 0)
        mean = sum(vals) / len(vals)
        var = sum((v - mean) ** 2 for v in vals) / (len(vals) - 1) if len(vals) > 1 else 0.0
        return cls(mean, math.sqrt(var), min(vals), max(vals), len(vals))


def aggregate(rows: list[dict]) -> dict[str, dict[str, Spread]]:
    """Per algorithm (in ALGOS order), the Spread over seeds of every numeric column of the rows (METRICS for
    the pendulum).

    Runs with no completed episode are left out (they carry no measurement).
    """
    by_algo: dict[str, list[dict]] = {}
    for r in rows:
        if r.get("episodes", 0) > 0:
            by_algo.setdefault(r["algo"], []).append(r)
    order = {a: i for i, a in enumerate(ALGOS)}
    metrics = [c for c in row_columns(rows) if c not in IDENTIFIERS] if rows else METRICS
    return {
        algo: {m: Spread.of([_float(r.get(m)) for r in rs]) for m in metrics}
        for algo, rs in sorted(by_algo.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0]))
    }
