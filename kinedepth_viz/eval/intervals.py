"""Confidence intervals of success rates (Table II and every other rate the project reports), and of
means and pooled ratios over seeds (the scene-event benchmark, ``benchmarks/anchoring_events.py``).

Wilson's score interval (Wilson 1927; Brown, Cai & DasGupta 2001, "Interval estimation for a binomial
proportion", recommend it over the normal (Wald) interval for small n and rates near 0 or 1, which is
where pick-and-place rates live: the Wald interval of 25/25 is [1, 1]).

Over seeds: Student's t interval of a mean, and the percentile bootstrap (Efron & Tibshirani 1993,
"An Introduction to the Bootstrap", ch. 13) of a mean or of a pooled ratio sum(num) / sum(den), the
seeds resampled with replacement by a seeded generator, so the interval is the same on every run.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Z95", "bootstrap_mean_interval", "pooled_ratio_interval", "t_mean_interval", "wilson_interval"]

Z95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: a two-sided 95 % interval."""


def wilson_interval(successes: int, trials: int, *, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate.

    Args:
        successes: k, 0 <= k <= n.
        trials: n >= 1.
        z: the normal quantile (default: 95 % two-sided).

    Returns:
        (low, high) in [0, 1].
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes}/{trials}")
    n, p = trials, successes / trials
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # k = 0 and k = n give exactly 0 and 1 analytically; clamp the rounding
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def t_mean_interval(x, *, level: float = 0.95) -> tuple[float, float]:
    """Student's t interval of the mean of ``x``: mean ± t_{(1+level)/2, n-1} · s / sqrt(n).

    Args:
        x: n >= 2 finite values (one per seed).
        level: the coverage, two-sided.
    """
    from scipy.stats import t as student_t

    x = _finite_1d(x, 2)
    half = float(student_t.ppf((1 + level) / 2, x.size - 1)) * float(x.std(ddof=1)) / math.sqrt(x.size)
    m = float(x.mean())
    return m - half, m + half


def bootstrap_mean_interval(x, *, level: float = 0.95, n_boot: int = 10000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``x`` (its entries resampled with replacement).

    Args:
        x: n >= 1 finite values (one per seed).
        level: the coverage, two-sided.
        n_boot: resamples.
        seed: the resampling generator's seed.
    """
    x = _finite_1d(x, 1)
    idx = np.random.default_rng(seed).integers(0, x.size, size=(n_boot, x.size))
    return _percentiles(x[idx].mean(axis=1), level)


def pooled_ratio_interval(
    num, den, *, level: float = 0.95, n_boot: int = 10000, seed: int = 0
) -> tuple[float, tuple[float, float]]:
    """The pooled ratio sum(num) / sum(den) and its percentile bootstrap interval (pairs resampled).

    Args:
        num, den: n >= 1 finite values each, paired (seed i's event run and undisturbed run); den > 0.
        level, n_boot, seed: as :func:`bootstrap_mean_interval`.

    Returns:
        (ratio, (low, high)).
    """
    num, den = _finite_1d(num, 1), _finite_1d(den, 1)
    if num.shape != den.shape:
        raise ValueError(f"num and den must pair up, got {num.size} and {den.size} values")
    if np.any(den <= 0):
        raise ValueError("den must be > 0")
    idx = np.random.default_rng(seed).integers(0, num.size, size=(n_boot, num.size))
    return float(num.sum() / den.sum()), _percentiles(num[idx].sum(axis=1) / den[idx].sum(axis=1), level)


def _finite_1d(x, n_min: int) -> np.ndarray:
    a = np.asarray(x, dtype=float).ravel()
    if a.size < n_min or not np.all(np.isfinite(a)):
        raise ValueError(
            f"need at least {n_min} finite values, got {a.size} ({int(np.sum(~np.isfinite(a)))} not finite)"
        )
    return a


def _percentiles(stat: np.ndarray, level: float) -> tuple[float, float]:
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    lo, hi = np.quantile(stat, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)
