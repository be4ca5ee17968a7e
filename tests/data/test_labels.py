"""Label maps against a straightforward numpy + skimage.draw.polygon version of the original."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from skimage.draw import polygon

from gg.data import Rect, label_maps, make_training_batch, rect_to_corners

SHAPE = (64, 80)


def _reference_maps(rects, shape):
    """dougsm/ggcnn BoundingBoxes.draw + dataset targets, in float64 numpy (float centre)."""
    pos, ang, wid = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    for p in rects:
        dy, dx = p[1, 0] - p[0, 0], p[1, 1] - p[0, 1]
        angle = (np.arctan2(-dy, dx) + np.pi / 2) % np.pi - np.pi / 2
        length = np.hypot(dx, dy)
        width = np.hypot(p[2, 0] - p[1, 0], p[2, 1] - p[1, 1])
        center = p.mean(axis=0)
        # Grasp6D(center, angle, length / 3, width).as_gr
        lo, xo, yo = length / 3, np.cos(angle), np.sin(angle)
        y1, x1 = center[0] + lo / 2 * yo, center[1] - lo / 2 * xo
        y2, x2 = center[0] - lo / 2 * yo, center[1] + lo / 2 * xo
        poly = np.array([[y1 - width / 2 * xo, x1 - width / 2 * yo], [y2 - width / 2 * xo, x2 - width / 2 * yo],
                         [y2 + width / 2 * xo, x2 + width / 2 * yo], [y1 + width / 2 * xo, x1 + width / 2 * yo]])
        rr, cc = polygon(poly[:, 0], poly[:, 1], shape)
        pos[rr, cc] = 1.0
        ang[rr, cc] = angle
        wid[rr, cc] = length
    return pos, np.cos(2 * ang), np.sin(2 * ang), np.clip(wid, 0, 150) / 150


@pytest.fixture(scope="module")
def labels_fn():
    return jax.jit(lambda r, v: label_maps(r, v, shape=SHAPE))


def _random_rects(rng, n):
    rect = Rect(rng.uniform([5, 5], [60, 75], (n, 2)), rng.uniform(-np.pi / 2, np.pi / 2, n),
                rng.uniform(10, 200, n), rng.uniform(4, 25, n))
    return np.asarray(rect_to_corners(rect), np.float64)


def test_matches_reference(labels_fn):
    rng = np.random.default_rng(0)
    for _ in range(4):
        rects = _random_rects(rng, 6)
        valid = np.array([True, True, True, True, False, False])
        got = labels_fn(jnp.asarray(rects, jnp.float32), jnp.asarray(valid))
        want = _reference_maps(rects[valid], SHAPE)
        q = np.asarray(got.quality)
        assert (q != want[0]).sum() <= 2  # float32 vs float64 on boundary pixels
        same = q == want[0]
        for g, w in zip(got, want):
            np.testing.assert_allclose(np.asarray(g)[same], w[same], atol=1e-5)
        assert want[0].sum() > 20  # the rectangles actually drew something


def test_background_and_overwrite(labels_fn):
    # Two axis-aligned rectangles, the second rotated 90° and drawn over the first's centre.
    a = rect_to_corners(Rect(jnp.array([30.0, 40.0]), 0.0, 60.0, 10.0))
    b = rect_to_corners(Rect(jnp.array([30.0, 40.0]), np.pi / 2 - 1e-3, 30.0, 10.0))
    pad = jnp.zeros((4, 2))
    maps = labels_fn(jnp.stack([a, b, pad]), jnp.array([True, True, False]))
    # Background: quality 0, cos 1, sin 0, width 0.
    assert float(maps.quality[0, 0]) == 0 and float(maps.cos2[0, 0]) == 1
    assert float(maps.sin2[0, 0]) == 0 and float(maps.width[0, 0]) == 0
    # Centre: b (later) wins: cos(2·π/2) = -1, width 30/150.
    np.testing.assert_allclose([maps.cos2[30, 40], maps.width[30, 40]], [-1, 0.2], atol=1e-5)
    # a's central third spans cols 30..50 (length 60 / 3 = 20) and rows 25..35 (jaw 10);
    # at (30, 48) only a applies: cos 1, width 60/150.
    np.testing.assert_allclose([maps.quality[30, 48], maps.cos2[30, 48], maps.width[30, 48]], [1, 1, 0.4], atol=1e-5)
    assert float(maps.quality[30, 52]) == 0  # outside the central third
    # a's region holds 11 x 21 pixel centres (boundaries included, as skimage); b's central third
    # (rows 25..35 along its vertical opening, cols 35..45 of jaw) lies inside it, so adds none.
    assert int(maps.quality.sum()) == 11 * 21
    np.testing.assert_allclose([maps.cos2[27, 37], maps.cos2[30, 33]], [-1, 1], atol=1e-5)


def test_width_clipped():
    rect = rect_to_corners(Rect(jnp.array([30.0, 40.0]), 0.0, 400.0, 10.0))
    maps = label_maps(rect[None], jnp.array([True]), shape=SHAPE)
    assert float(maps.width.max()) == 1.0


def test_make_training_batch_jits():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 0.7, (2, *SHAPE)).astype(np.float32)
    depth[1, :5] = 3.0  # far outlier: clipped to +1 after mean subtraction
    rects = np.stack([_random_rects(rng, 3), _random_rects(rng, 3)]).astype(np.float32)
    valid = np.array([[True, True, False], [True, False, False]])
    x, targets = jax.jit(make_training_batch)(depth, rects, valid)
    assert x.shape == (2, *SHAPE, 1) and targets.quality.shape == (2, *SHAPE)
    np.testing.assert_allclose(x[0, ..., 0], depth[0] - depth[0].mean(), atol=1e-6)
    assert float(x[1, 0, 0, 0]) == 1.0
    one = label_maps(rects[1], valid[1], shape=SHAPE)
    np.testing.assert_allclose(targets.quality[1], one.quality)
