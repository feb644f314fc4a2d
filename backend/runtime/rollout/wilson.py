"""Two-sided Wilson score interval for a binomial success rate (the paper reports 95% Wilson intervals).

    wilson_interval(8, 10)        # (0.4902, 0.9433): statsmodels' proportion_confint(8, 10, method="wilson")

Unlike the normal ("Wald") interval it stays inside [0, 1] and does not collapse to a point at 0/n or n/n.
"""

from __future__ import annotations

import math
from statistics import NormalDist


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """(low, high) bounds of the success rate ``successes / n`` at ``confidence`` (two-sided).

    Raises ValueError for n < 1, successes outside 0..n or confidence outside (0, 1).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in 0..{n}, got {successes}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends (no 1e-17 rounding residue)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


__all__ = ["wilson_interval"]
