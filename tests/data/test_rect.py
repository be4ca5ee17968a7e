"""Rectangle conventions, conversions and polygon rasterisation (vs skimage.draw.polygon)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from skimage.draw import polygon

from gg.data import (Rect, compact_corners, corners_to_rect, grasps_to_corners, polygon_mask, rect_to_corners,
                     wrap_angle)
from gg.types import PixelGrasps


def test_angle_convention_hand_derived():
    # p0 -> p1 goes up (row -10) and right (col +10): atan2(-dy, dx) = atan2(10, 10) = +π/4.
    corners = jnp.array([[10.0, 10.0], [0.0, 20.0], [5.0, 25.0], [15.0, 15.0]])
    r = corners_to_rect(corners)
    np.testing.assert_allclose(r.angle, np.pi / 4, atol=1e-6)
    np.testing.assert_allclose(r.length, np.sqrt(200), rtol=1e-6)  # |p1 - p0|
    np.testing.assert_allclose(r.width, np.sqrt(50), rtol=1e-6)    # |p2 - p1|
    np.testing.assert_allclose(r.center, [7.5, 17.5], atol=1e-6)
    # p0 -> p1 pointing left: atan2(0, -10) = π, and ((π + π/2) mod π) - π/2 = 0 (a grasp is π-symmetric).
    r2 = corners_to_rect(jnp.array([[0.0, 10.0], [0.0, 0.0], [4.0, 0.0], [4.0, 10.0]]))
    np.testing.assert_allclose(r2.angle, 0.0, atol=1e-6)


def test_as_gr_corners_hand_derived():
    # angle 0, centre (50, 100), length 40, width 10 (the Jacquard example "100;50;0;40;10").
    c = rect_to_corners(Rect(jnp.array([50.0, 100.0]), 0.0, 40.0, 10.0))
    np.testing.assert_allclose(c, [[45, 80], [45, 120], [55, 120], [55, 80]], atol=1e-5)


def test_round_trip_batched():
    rng = np.random.default_rng(0)
    n = 64
    rect = Rect(rng.uniform(0, 300, (n, 2)).astype(np.float32),
                rng.uniform(-np.pi / 2, np.pi / 2, n).astype(np.float32),
                rng.uniform(5, 80, n).astype(np.float32), rng.uniform(5, 40, n).astype(np.float32))
    back = corners_to_rect(rect_to_corners(rect))
    np.testing.assert_allclose(back.center, rect.center, atol=1e-3)
    np.testing.assert_allclose(np.asarray(wrap_angle(back.angle - rect.angle)), 0, atol=1e-4)
    np.testing.assert_allclose(back.length, rect.length, rtol=1e-4)
    np.testing.assert_allclose(back.width, rect.width, rtol=1e-4)


def test_grasps_to_corners_uses_half_width_jaws():
    g = PixelGrasps(row=jnp.array([[40]]), col=jnp.array([[60]]), angle=jnp.array([[0.5]]),
               width_px=jnp.array([[30.0]]), quality=jnp.array([[0.9]]), valid=jnp.array([[True]]))
    c = grasps_to_corners(g)
    assert c.shape == (1, 1, 4, 2)
    r = corners_to_rect(c)
    np.testing.assert_allclose(r.center[0, 0], [40, 60], atol=1e-4)
    np.testing.assert_allclose([r.angle[0, 0], r.length[0, 0], r.width[0, 0]], [0.5, 30, 15], rtol=1e-5)


def test_compact_corners_is_central_third():
    c = rect_to_corners(Rect(jnp.array([50.0, 50.0]), 0.3, 60.0, 20.0))
    r = corners_to_rect(compact_corners(c))
    np.testing.assert_allclose([r.angle, r.length, r.width], [0.3, 20.0, 20.0], rtol=1e-5)
    np.testing.assert_allclose(r.center, [50, 50], atol=1e-4)
    ri = corners_to_rect(compact_corners(c + 0.7, int_center=True))
    np.testing.assert_allclose(ri.center, [50, 50], atol=1e-4)  # 50.7 truncated


@pytest.fixture(scope="module")
def mask_fn():
    return jax.jit(lambda c: polygon_mask(c, (60, 70)))


def _sk_mask(c, shape=(60, 70)):
    rr, cc = polygon(np.asarray(c[:, 0], np.float64), np.asarray(c[:, 1], np.float64), shape)
    m = np.zeros(shape, bool)
    m[rr, cc] = True
    return m


def test_polygon_mask_matches_skimage(mask_fn):
    rng = np.random.default_rng(1)
    # Axis-aligned integer rectangles: every boundary pixel lies exactly on an edge (skimage includes it).
    for _ in range(20):
        r0, r1 = sorted(rng.choice(np.arange(-5, 65), 2, replace=False))
        c0, c1 = sorted(rng.choice(np.arange(-5, 75), 2, replace=False))
        c = np.array([[r0, c0], [r0, c1], [r1, c1], [r1, c0]], np.float32)
        np.testing.assert_array_equal(np.asarray(mask_fn(c)), _sk_mask(c))
    # Rotated rectangles with float corners, some half-integer: float32 vs float64 may flip a rare pixel.
    bad = 0
    for k in range(60):
        rect = Rect(rng.uniform(0, 60, 2), rng.uniform(-1.6, 1.6), rng.uniform(2, 40), rng.uniform(2, 30))
        c = np.asarray(rect_to_corners(rect), np.float64)
        if k % 2:
            c = np.round(c * 2) / 2
        bad += int((np.asarray(mask_fn(jnp.asarray(c, jnp.float32))) != _sk_mask(c)).sum())
    assert bad <= 3


def test_degenerate_polygon_is_empty(mask_fn):
    c = jnp.array([[3.0, 18.0], [3.0, 57.0], [3.0, 57.0], [3.0, 18.0]])
    assert not bool(mask_fn(c).any())
