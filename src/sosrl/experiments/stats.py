"""Interval estimates of few-seed results (Agarwal et al., NeurIPS 2021, "Deep RL at the edge of the statistical
precipice", as in their `rliable` package): the interquartile mean over runs and its stratified-bootstrap confidence
interval.

- `iqm(x)`: the mean of the middle half of the values (`scipy.stats.trim_mean(x, 0.25)`: a quarter cut off each end,
  rounded down, as rliable does);
- `bootstrap_ci(x)`: the percentile interval of the statistic over `n_resamples` resamples of the runs with
  replacement. rliable stratifies the resampling by task; a reproduction is one task (one system), so the strata are
  its runs and the stratified bootstrap is the plain one over them. Seeded: the same runs give the same interval.

>>> round(iqm([1.0, 2.0, 3.0, 4.0, 100.0]), 6)
3.0
>>> lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0], seed=0)
>>> bool(lo <= 3.0 <= hi)
True
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import trim_mean

#: the confidence of the intervals and the resamples they are estimated from
CONFIDENCE = 0.95
N_RESAMPLES = 2000


def iqm(values: Sequence[float]) -> float:
    """The interquartile mean of the finite values (NaN without any)."""
    x = np.asarray([v for v in values if math.isfinite(v)], float)
    return float(trim_mean(x, 0.25)) if len(x) else math.nan


def bootstrap_ci(
    values: Sequence[float],
    statistic: Callable[[Sequence[float]], float] = iqm,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float]:
    """The percentile bootstrap interval of `statistic` over resamples of the finite values ((nan, nan) without any;
    a single value gives a zero-width interval)."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    x = np.asarray([v for v in values if math.isfinite(v)], float)
    if len(x) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n_resamples, len(x)))
    stats = np.array([statistic(x[row]) for row in idx])
    alpha = 0.5 * (1.0 - confidence)
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1.0 - alpha))
