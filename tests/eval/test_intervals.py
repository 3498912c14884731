"""Intervals over seeds (``eval.intervals``), against values worked out by hand on tiny arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinedepth_viz.eval.intervals import bootstrap_mean_interval, pooled_ratio_interval, t_mean_interval


def test_t_interval_of_a_mean_by_hand():
    # x = 1, 2, 3, 6: mean 3, s² = (4 + 1 + 0 + 9) / 3 = 14/3; t_{0.975, 3} = 3.182446 (printed tables)
    lo, hi = t_mean_interval([1.0, 2.0, 3.0, 6.0])
    half = 3.182446 * math.sqrt(14 / 3) / 2
    assert lo == pytest.approx(3 - half, abs=1e-5)
    assert hi == pytest.approx(3 + half, abs=1e-5)
    # 90 %: t_{0.95, 3} = 2.353363
    lo, hi = t_mean_interval([1.0, 2.0, 3.0, 6.0], level=0.90)
    assert hi - 3 == pytest.approx(2.353363 * math.sqrt(14 / 3) / 2, abs=1e-5)


def test_bootstrap_of_two_values_spans_them():
    # resampling [1, 3] gives means 1, 2, 3 with probabilities 1/4, 1/2, 1/4: the 2.5 % and 97.5 %
    # percentiles are 1 and 3
    assert bootstrap_mean_interval([1.0, 3.0]) == (1.0, 3.0)
    assert bootstrap_mean_interval([2.5, 2.5, 2.5]) == (2.5, 2.5)


def test_bootstrap_is_seeded_and_near_the_normal_interval_for_many_values():
    x = np.random.default_rng(7).normal(10.0, 2.0, size=400)
    a = bootstrap_mean_interval(x, seed=3)
    assert a == bootstrap_mean_interval(x, seed=3)
    # the mean's standard error is s / sqrt(n); the bootstrap's half-width is about 1.96 of it
    se = x.std(ddof=1) / math.sqrt(x.size)
    assert (a[1] - a[0]) / 2 == pytest.approx(1.96 * se, rel=0.1)


def test_pooled_ratio_is_not_the_mean_of_ratios():
    # num 2, 4 over den 1, 3: pooled 6 / 4 = 1.5, the mean of the ratios (2 + 4/3) / 2 = 1.667.
    # Resampled pairs: (0, 0) -> 2, (0, 1) -> 1.5, (1, 1) -> 4/3, so the interval is [4/3, 2]
    r, (lo, hi) = pooled_ratio_interval([2.0, 4.0], [1.0, 3.0])
    assert r == 1.5
    assert lo == pytest.approx(4 / 3) and hi == pytest.approx(2.0)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="finite"):
        t_mean_interval([1.0])
    with pytest.raises(ValueError, match="finite"):
        bootstrap_mean_interval([1.0, float("nan")])
    with pytest.raises(ValueError, match="pair"):
        pooled_ratio_interval([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="> 0"):
        pooled_ratio_interval([1.0], [0.0])
