"""Markdown formatting of summary numbers (values, durations, spreads over seeds) shared by the reports."""

from __future__ import annotations

import math

from sosrl.experiments.summary import Spread

#: metrics a run without a filter (DDPG) does not have: its tables show "no filter" / "–"
FILTER_METRICS = ("intervention_rate", "uncertified_rate", "filter_time_ms_mean")


def fmt_value(value: float, kind: str) -> str:
    """One number as a table cell; `kind` picks the format (counts, percent, duration, floatN)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if kind in ("count_of_episodes", "count_of_steps", "int"):
        return f"{value:,.0f}" if float(value).is_integer() else f"{value:,.1f}"
    if kind == "percent":
        return f"{100 * value:.1f}%"
    if kind == "duration":
        return fmt_duration(value)
    digits = {"float1": 1, "float2": 2, "float3": 3, "float4": 4}.get(kind, 3)
    return f"{value:.{digits}f}"


def fmt_duration(seconds: float) -> str:
    """Seconds as `12.3 s`, `4.5 min` or `1.20 h`."""
    if seconds is None or math.isnan(seconds):
        return "n/a"
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def fmt_spread(s: Spread, kind: str) -> str:
    """`mean` for one seed, else `mean ± std` (sample std over seeds)."""
    if s.n == 0:
        return "n/a"
    if s.n == 1:
        return fmt_value(s.mean, kind)
    if kind in ("count_of_episodes", "count_of_steps"):
        return f"{s.mean:,.1f} ± {s.std:,.1f}"
    if kind == "duration":
        return f"{fmt_duration(s.mean)} ± {fmt_duration(s.std)}"
    return f"{fmt_value(s.mean, kind)} ± {fmt_value(s.std, kind)}"


def cell_ours(stats: dict[str, Spread], metric: str, kind: str) -> str:
    """Our cell of a metric: the spread, and for counts "/ episodes" or "/ steps" of the longest run."""
    text = fmt_spread(stats[metric], kind)
    if kind == "count_of_episodes" and stats["episodes"].n:
        text += f" / {fmt_value(stats['episodes'].max, 'int')}"
    if kind == "count_of_steps" and stats["steps"].n:
        text += f" / {fmt_value(stats['steps'].max, 'int')}"
    return text


def fraction(stats: dict[str, Spread], metric: str, total: str) -> float:
    """Mean of `metric` over mean of `total` (NaN when `total` is 0 or missing)."""
    num, den = stats[metric].mean, stats[total].mean
    return num / den if den and not math.isnan(den) else math.nan


def pct(x: float, digits: int = 1) -> str:
    """A fraction as a percentage (`n/a` for NaN)."""
    return "n/a" if x is None or math.isnan(x) else f"{100 * x:.{digits}f}%"


def ratio(x: float) -> str:
    """A ratio as `1.23x` (`n/a` for NaN)."""
    return "n/a" if math.isnan(x) else f"{x:.2f}x"


def model_check_sentence(s: dict[str, Spread]) -> str:
    """What the online model check saw (residuals outside W) and what the runs did about it."""
    if "model_violations" not in s or not s["model_violations"].n:
        return ""
    v, void = s["model_violations"], s["void_certified_steps"]
    starts = s["starts_outside_certified"]
    text = (
        f"Online model check: {fmt_spread(v, 'count_of_steps')} steps whose observed residual lay outside the "
        f"model interval W, {fmt_spread(void, 'count_of_steps')} of them certified steps, whose step-level "
        "guarantee is void (the certificate rested on an interval that missed the plant)"
    )
    text += (
        "; each was answered at once by the response rule (W widened from the next step, GP refit and "
        "barrier re-synthesis at the episode end). "
        if v.max > 0
        else ". "
    )
    if starts.n and starts.max > 0:
        text += (
            f"{fmt_spread(starts, 'count_of_episodes')} episodes started outside the certified set (their "
            "first steps can only be steered towards it). "
        )
    return text
