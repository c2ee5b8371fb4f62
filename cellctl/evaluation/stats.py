"""Confidence intervals for success rates.

Choice: a Wilson score interval on the attempts pooled over seeds (seeds x attempts
Bernoulli trials). Why not the mean of per-seed rates with a t-interval: with the
paper's 3 seeds the t-interval has 2 degrees of freedom (t = 4.30), so it is often
wider than [0, 1], and it collapses to zero width whenever the seeds agree (e.g. all
three at 1.00), which is exactly where a claim needs an honest interval. Wilson keeps
close to nominal coverage at rates near 0 and 1 and small n (Brown, Cai & DasGupta
2001). Its caveat: pooling treats attempts as independent, so it does not widen for
seed-to-seed (training) variance; every record therefore also carries the per-seed
rates so that spread stays visible.

Written by hand (ten lines) rather than pulling in scipy/statsmodels for one formula.
"""

from __future__ import annotations

import math

Z_95 = 1.959963984540054  # two-sided 95 % standard normal quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for `successes` out of `n` Bernoulli trials.

    Returns (nan, nan) for n == 0: no attempts, no interval.
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    low = max(0.0, centre - half)
    high = min(1.0, centre + half)
    if successes == 0:
        low = 0.0
    if successes == n:
        high = 1.0
    return (low, high)


def pooled_rate(per_seed: list[tuple[int, int]]) -> tuple[int, int, float, float, float]:
    """Pool (successes, attempts) over seeds: (successes, attempts, rate, ci_low, ci_high)."""
    successes = sum(s for s, _ in per_seed)
    attempts = sum(n for _, n in per_seed)
    rate = successes / attempts if attempts else math.nan
    low, high = wilson_interval(successes, attempts)
    return successes, attempts, rate, low, high
