"""gg.nets.scale: resampling sizes, nearest-neighbour depth, and grasps mapped back to the input."""

import jax
import numpy as np
import pytest

from gg.nets import get_arch, init
from gg.nets.postprocess import predict_grasp
from gg.nets.scale import (predict_grasp_scaled, resample_depth, resample_size, scale_for_distance,
                           stride_multiple)
from gg.types import GGError

ARCH = get_arch("ggcnn")


def _scene(h: int, w: int) -> np.ndarray:
    d = np.full((h, w), 0.6, np.float32)
    d[h // 3: h // 2, w // 4: w // 2] = 0.55  # a box on the table
    d[5, 7] = np.nan  # a hole
    return d


def test_sizes_round_up_to_the_stride_product():
    assert stride_multiple(ARCH) == 12  # strides 3, 2, 2
    assert resample_size(300, 300, 0.5, 12) == (156, 156)  # 150 -> 13 steps of 12
    assert resample_size(300, 300, 1.0, 12) == (300, 300)
    assert resample_size(480, 640, 1.5, 12) == (720, 960)
    assert resample_size(30, 30, 0.1, 12) == (12, 12)  # at least one step
    assert scale_for_distance(0.5, 1.0) == 0.5
    np.testing.assert_array_equal(scale_for_distance(np.array([0.5, 1.5]), 0.75), [0.5 / 0.75, 1.5 / 0.75])


def test_nearest_resampling_keeps_holes_and_values():
    d = _scene(24, 24)
    up = np.repeat(np.repeat(d, 2, 0), 2, 1)
    # pixel i of the half-size image samples (i + 0.5) * 2 = 2i + 1 of the full one, which is d[i]
    np.testing.assert_array_equal(resample_depth(up, (24, 24)), d)
    assert np.isnan(resample_depth(up, (24, 24))[5, 7])
    r = resample_depth(d, (36, 36))
    assert set(np.unique(r[np.isfinite(r)]).tolist()) <= set(np.unique(d[np.isfinite(d)]).tolist())


def test_scaled_prediction_maps_back_to_the_input_pixels():
    params = init(jax.random.key(0), ARCH)
    small = _scene(156, 156)
    big = np.repeat(np.repeat(small, 2, 0), 2, 1)  # 312 x 312, every pixel doubled
    kw = dict(k=3, threshold=-1e9)
    ref = predict_grasp(ARCH, params, small, **kw)
    got = predict_grasp_scaled(ARCH, params, big, scale=0.5, **kw)
    # row = (row' + 0.5) * 2 - 0.5 = 2 row' + 0.5, rounded half to even: 2 row'
    np.testing.assert_array_equal(got.row, 2 * np.asarray(ref.row))
    np.testing.assert_array_equal(got.col, 2 * np.asarray(ref.col))
    np.testing.assert_allclose(got.width_px, 2 * np.asarray(ref.width_px), rtol=1e-6)
    np.testing.assert_array_equal(got.angle, ref.angle)
    np.testing.assert_array_equal(got.valid, ref.valid)
    same = predict_grasp_scaled(ARCH, params, small, scale=1.0, **kw)
    for a, b in zip(same, ref):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), 10.0])
def test_bad_scale_is_refused(scale):
    with pytest.raises(GGError, match="scale"):
        predict_grasp_scaled(ARCH, init(jax.random.key(0), ARCH), _scene(48, 48), scale=scale)
    for distance, reference in ((0.0, 1.0), (np.array([0.5, -1.0]), 1.0), (0.5, np.nan), ("far", 1.0),
                                (np.ones((2, 2)), 1.0), (0.5, np.ones(2))):
        with pytest.raises(GGError, match="distance"):
            scale_for_distance(distance, reference)
