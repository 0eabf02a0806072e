"""Interval estimates of few-seed results: the interquartile mean and its bootstrap interval on known answers, and
the summary's per-algorithm columns computed from the runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_report import _three_algo_root

from sosrl.experiments.stats import bootstrap_ci, iqm
from sosrl.experiments.summary import summarize_reproduction


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm([1.0, 2.0, 3.0, 4.0]) == pytest.approx(2.5)  # a quarter of 4 cut from each end: 2 and 3
    assert iqm([1.0, 2.0, 3.0, 4.0, 100.0]) == pytest.approx(3.0)  # one cut from each end of 5: the outlier too
    assert iqm([5.0, 1.0, 9.0, 3.0, 7.0, 2.0, 8.0, 4.0]) == pytest.approx(np.mean([3.0, 4.0, 5.0, 7.0]))
    assert iqm([2.0]) == 2.0 and math.isnan(iqm([])) and iqm([1.0, float("nan"), 3.0]) == pytest.approx(2.0)


def test_bootstrap_interval_contains_the_estimate_is_seeded_and_narrows_with_runs():
    rng = np.random.default_rng(3)
    few, many = rng.normal(-2.0, 0.5, 5), rng.normal(-2.0, 0.5, 80)
    lo, hi = bootstrap_ci(few, seed=1)
    assert lo <= iqm(few) <= hi and (lo, hi) == bootstrap_ci(few, seed=1)
    lo2, hi2 = bootstrap_ci(many, seed=1)
    assert hi2 - lo2 < hi - lo
    assert bootstrap_ci([4.0, 4.0, 4.0]) == (4.0, 4.0)
    assert all(math.isnan(v) for v in bootstrap_ci([]))
    with pytest.raises(ValueError, match=r"confidence must be in \(0, 1\), got 1.5"):
        bootstrap_ci([1.0], confidence=1.5)


def test_the_summary_carries_each_algorithms_interval_estimate(tmp_path):
    root = _three_algo_root(tmp_path / "repro", n_seeds=4)
    rows = summarize_reproduction(root)
    qp = [r for r in rows if r["algo"] == "ddpg-qp"]
    assert len(qp) == 4
    values = [r["mean_return_last10"] for r in qp]
    for r in qp:
        assert r["iqm_return_last10"] == pytest.approx(iqm(values))
        assert (r["iqm_return_last10_ci_low"], r["iqm_return_last10_ci_high"]) == pytest.approx(bootstrap_ci(values))
        assert math.isnan(r["iqm_gap_last10"])  # no reference.csv in this folder: no gap to estimate
