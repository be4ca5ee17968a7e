"""gg.stats.wilson_interval against hand-derived values and scipy's implementation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as sps

from gg.stats import wilson_interval
from gg.types import GGError

Z = 1.96
Z2 = Z * Z  # 3.8416


def test_zero_of_ten():
    # p = 0: centre = (z²/2n)/(1 + z²/n) and half = z/(1 + z²/n)·sqrt(z²/4n²) = the same value, so
    # lo = 0 and hi = 2·(z²/2n)/(1 + z²/n) = z²/(n + z²) = 3.8416/13.8416 = 0.277540...
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0
    assert hi == pytest.approx(3.8416 / 13.8416, abs=1e-12)
    assert hi == pytest.approx(0.27754, abs=1e-5)


def test_five_of_ten():
    # p = 1/2: centre = (0.5 + 0.19208)/1.38416 = 0.5 exactly (symmetric);
    # half = (1.96/1.38416)·sqrt(0.025 + 0.009604) = 1.4160212·0.1860215 = 0.2634105
    # -> (0.2365895, 0.7634105), the textbook 5/10 Wilson interval (0.2366, 0.7634).
    lo, hi = wilson_interval(5, 10)
    half = Z / (1 + Z2 / 10) * np.sqrt(0.25 / 10 + Z2 / 400)
    assert (lo, hi) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-12)
    assert (lo, hi) == pytest.approx((0.23659, 0.76341), abs=1e-5)


def test_ten_of_ten():
    # mirror of 0/10: lo = 1 - z²/(n + z²) = n/(n + z²) = 10/13.8416 = 0.722460..., hi = 1
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(10 / 13.8416, abs=1e-12)
    assert hi == 1.0


def test_other_z():
    # z = 1 (68 %), 0 of 4: hi = z²/(n + z²) = 1/5
    assert wilson_interval(0, 4, z=1.0) == pytest.approx((0.0, 0.2), abs=1e-12)


@pytest.mark.parametrize("k,n", [(1, 3), (7, 20), (19, 20), (37, 200), (150, 500)])
def test_matches_scipy(k, n):
    conf = 2 * sps.norm.cdf(Z) - 1
    ref = sps.binomtest(k, n).proportion_ci(confidence_level=conf, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-9)
    assert lo < k / n < hi


def test_narrows_with_n():
    w = [np.subtract(*wilson_interval(n // 2, n)[::-1]) for n in (10, 100, 1000)]
    assert w[0] > w[1] > w[2] > 0


def test_no_trials_and_bad_input():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(np.int64(3), np.int64(4)) == wilson_interval(3, 4)
    for args in [(5, 4), (-1, 4), (1, -1), (0.5, 4), (True, 4)]:
        with pytest.raises(GGError):
            wilson_interval(*args)
    for z in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(GGError, match="z must"):
            wilson_interval(1, 4, z=z)


def test_clustered_diff_ci_counts_objects_not_scenes():
    from gg.stats import clustered_diff_ci, paired_diff_ci

    rng = np.random.default_rng(3)
    # 60 objects × 10 scenes; within an object every scene has the same outcome difference (an object
    # one method grasps and the other does not), so the information is in 60 objects, not 600 scenes:
    # the interval must be about √10 ≈ 3.2 times the scene-paired one.
    per_object = rng.choice([-1.0, 0.0, 0.0, 1.0], size=60)
    groups = np.repeat(np.arange(60), 10)
    a = np.repeat(per_object, 10).clip(0, 1)
    b = (a - np.repeat(per_object, 10)).clip(0, 1)
    np.testing.assert_array_equal(a - b, np.repeat(per_object, 10))
    lo, hi = clustered_diff_ci(a, b, groups)
    plo, phi = paired_diff_ci(a, b)
    assert lo <= (a - b).mean() <= hi
    assert 2.0 < (hi - lo) / (phi - plo) < 5.0
    # one scene per group: the bootstrap of scenes, within 20 % of the normal interval's width
    lo1, hi1 = clustered_diff_ci(a, b, np.arange(600))
    assert 0.8 < (hi1 - lo1) / (phi - plo) < 1.2
    assert clustered_diff_ci(a, b, groups) == (lo, hi)  # the same seed, the same interval
    # every object the same difference: no spread to resample
    same = clustered_diff_ci(np.ones(20), np.zeros(20), np.repeat(np.arange(4), 5))
    assert same == pytest.approx((1.0, 1.0))
    assert clustered_diff_ci([1.0, 0.0], [0.0, 0.0], [7, 7]) == (-np.inf, np.inf)
    with pytest.raises(GGError, match="must be \\(n,\\)"):
        clustered_diff_ci([1.0, 0.0], [0.0], [0, 1])
