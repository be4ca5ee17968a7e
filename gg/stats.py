"""Statistics for reported rates: confidence intervals of a success rate over n trials, and of a
paired difference (scenes independent, or resampled by object)."""

from __future__ import annotations

import math
import numbers

from gg.types import GGError

__all__ = ["clustered_diff_ci", "paired_diff_ci", "paired_difference", "wilson_interval"]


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


def clustered_diff_ci(a, b, groups, *, seed: int = 0, n_resamples: int = 4000,
                      level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(a - b) over paired per-scene values that resamples
    whole groups (objects) with replacement (`scipy.stats.bootstrap` on the groups' sums).

    Scenes of one object are not independent trials: an object that one method grasps and the
    other does not tends to decide all its scenes the same way. `paired_diff_ci` treats every scene
    as independent and is too narrow then; this interval counts objects, which is what a new object
    set would resample. The statistic is Σ(a - b) / Σ n over the drawn groups.

    Args:
      a, b: (n,) numbers on the same scenes (e.g. top-1 success 0/1 of two models).
      groups: (n,) group label of each scene (e.g. its object index).
      seed: the resampling's seed (the same seed gives the same interval).
      n_resamples, level: bootstrap resamples and two-sided level.

    Returns:
      (lo, hi); (-inf, inf) with fewer than two groups.

    Raises:
      GGError: a, b and groups of different lengths, or none.
    """
    import numpy as np  # pylint: disable=import-outside-toplevel
    from scipy import stats  # pylint: disable=import-outside-toplevel

    a, b, g = np.asarray(a, float), np.asarray(b, float), np.asarray(groups)
    if a.ndim != 1 or len(a) == 0 or b.shape != a.shape or g.shape != a.shape:
        raise GGError(f"clustered_diff_ci: a, b and groups must be (n,) with n > 0, got {np.shape(a)}, "
                      f"{np.shape(b)}, {np.shape(groups)}")
    d = a - b
    labels, inverse = np.unique(g, return_inverse=True)
    if len(labels) < 2:
        return float("-inf"), float("inf")
    sums = np.bincount(inverse, weights=d)
    counts = np.bincount(inverse).astype(float)
    res = stats.bootstrap((sums, counts), lambda s, c, axis=-1: s.sum(axis) / c.sum(axis), paired=True,
                          vectorized=True, n_resamples=n_resamples, confidence_level=level, method="percentile",
                          rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def paired_difference(a, b, groups, *, seed: int = 0) -> dict:
    """{"diff": mean(a - b), "paired95": `paired_diff_ci`, "objects95": `clustered_diff_ci` over
    `groups`}: the record the experiments keep for one row against another on the same scenes."""
    import numpy as np  # pylint: disable=import-outside-toplevel

    a, b = np.asarray(a, float), np.asarray(b, float)
    return {"diff": float(np.mean(a - b)), "paired95": list(paired_diff_ci(a, b)),
            "objects95": list(clustered_diff_ci(a, b, groups, seed=seed))}
