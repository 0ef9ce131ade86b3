"""Intervals the studies report (SPEC section 9: ``ci95`` over simulated participants)."""

from __future__ import annotations

import numpy as np

Z95 = 1.959963984540054


def wilson(successes: int, n: int) -> list:
    """The Wilson score 95% interval of a share ``successes / n`` (``[0, 1]`` when ``n = 0``).

    ``(p + z^2/2n ± z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``: unlike the normal
    interval it stays inside [0, 1] and is not empty at a share of 0 or 1.

    Example:
      >>> [round(v, 3) for v in wilson(10, 10)]
      [0.722, 1.0]
    """
    if n <= 0:
        return [0.0, 1.0]
    p = successes / n
    z2 = Z95**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return [float(max(0.0, min(p, centre - half))), float(min(1.0, max(p, centre + half)))]  # p inside despite rounding


def bootstrap_mean(values, seed: int, draws: int = 2000) -> list:
    """The percentile bootstrap 95% interval of the mean of ``values`` (resampling participants).

    Example:
      >>> lo, hi = bootstrap_mean([1.0, 2.0, 3.0, 4.0], seed=0)
      >>> lo < 2.5 < hi
      True
    """
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return [float("nan"), float("nan")]
    idx = np.random.default_rng(seed).integers(0, v.size, size=(draws, v.size))
    means = v[idx].mean(axis=1)
    return [float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))]
