"""Statistics for reported rates: confidence intervals of a success rate over n trials, and of a
paired difference."""

from __future__ import annotations

import math
import numbers

from gg.types import GGError

__all__ = ["wilson_interval", "paired_diff_ci"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial success rate (Wilson 1927; no continuity correction).

    With p = successes / n, the interval is

        (p + z²/2n ± z·sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n),

    which, unlike the normal (Wald) interval p ± z·sqrt(p(1-p)/n), stays inside [0, 1] and does
    not collapse to a point at 0 or n successes: for 0 of n it is [0, z²/(n + z²)].

    Args:
      successes: number of successful trials, 0 <= successes <= n.
      n: number of trials. n = 0 gives (0.0, 1.0): no trials say nothing about the rate.
      z: standard-normal quantile of the two-sided level (1.96 for 95 %).

    Returns:
      (lo, hi) floats in [0, 1], lo <= successes / n <= hi.

    Raises:
      GGError: non-integer counts, successes outside [0, n], or z not finite and > 0.
    """
    for name, v in (("successes", successes), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            raise GGError(f"wilson_interval: {name} must be an integer count, got {v!r}")
    successes, n = int(successes), int(n)
    if n < 0 or not 0 <= successes <= n:
        raise GGError(f"wilson_interval: need 0 <= successes <= n, got successes={successes}, n={n}")
    if not (isinstance(z, numbers.Real) and math.isfinite(z) and z > 0):
        raise GGError(f"wilson_interval: z must be a finite number > 0, got {z!r}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    # rounding can push the ends a few ulps past p at 0 or n successes
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def paired_diff_ci(a, b, z: float = 1.96) -> tuple[float, float]:
    """Normal interval of mean(a - b) over paired per-scene values (a, b: (n,) numbers on the same
    scenes): mean ± z · std(a - b, ddof=1) / √n; (-inf, inf) for fewer than two pairs."""
    import numpy as np  # pylint: disable=import-outside-toplevel

    d = np.asarray(a, float) - np.asarray(b, float)
    half = z * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("inf")
    return float(d.mean() - half), float(d.mean() + half)
