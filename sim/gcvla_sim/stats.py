"""Binomial intervals and the paired test used by the eval tables.

- Wilson score interval (two-sided, 95 % by default) for a success rate
  k/n: unlike the normal approximation it stays inside [0, 1] and is not
  empty at 0/n or n/n, the usual case for a trained policy on a task.
- Exact McNemar test for two conditions run on the same episodes (same
  task, same initial state): only the discordant pairs count.
"""

import math

Z_95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes, trials, z=Z_95):
    """-> (low, high) for successes/trials; (0, 1) when trials is 0."""
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got "
                         f"{successes}/{trials}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    denom = 1.0 + z2 / trials
    centre = (p + z2 / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) \
        / denom
    # Clamp the rounding: at 0/n the low end is exactly 0, at n/n high is 1.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def mcnemar_exact_p(only_first, only_second):
    """Two-sided exact McNemar p-value from the discordant pair counts
    (pairs where only the first, or only the second, condition
    succeeded)."""
    n = only_first + only_second
    if n == 0:
        return 1.0
    k = min(only_first, only_second)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)
