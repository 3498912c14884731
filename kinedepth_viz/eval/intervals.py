"""Confidence intervals of success rates (Table II and every other rate the project reports).

Wilson's score interval (Wilson 1927; Brown, Cai & DasGupta 2001, "Interval estimation for a binomial
proportion", recommend it over the normal (Wald) interval for small n and rates near 0 or 1, which is
where pick-and-place rates live: the Wald interval of 25/25 is [1, 1]).
"""

from __future__ import annotations

import math

__all__ = ["Z95", "wilson_interval"]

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
