"""Augmentation: determinism, exact crops, image/rectangle consistency, label maps after warping."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.data import Rect, augment, augment_batch, corners_to_rect, label_maps, rect_to_corners, wrap_angle
from gg.types import GGError

H, W, S = 160, 200, 96  # a small "camera image" and crop keep the tests fast


def _scene():
    rects = rect_to_corners(Rect(jnp.array([[70.0, 90.0], [95.0, 120.0], [0.0, 0.0]]), jnp.array([0.3, -1.0, 0.0]),
                                 jnp.array([36.0, 30.0, 1.0]), jnp.array([14.0, 12.0, 1.0])))
    valid = jnp.array([True, True, False])
    depth = np.ones((H, W), np.float32)
    for r, c in [(70, 90), (95, 120)]:
        depth[r - 2:r + 3, c - 2:c + 3] = 0.5  # a blob at each rectangle centre
    depth += np.linspace(0, 0.1, W, dtype=np.float32)[None]  # a ramp, so crops are distinguishable
    return jnp.asarray(depth), rects, valid


@pytest.fixture(scope="module")
def aug_fn():
    return jax.jit(functools.partial(augment, out_size=S))


@pytest.fixture(scope="module")
def crop_fn():
    return jax.jit(functools.partial(augment, out_size=S, rotation="none", zoom_range=(1.0, 1.0)))


def test_same_key_same_output(aug_fn):
    depth, rects, valid = _scene()
    a = aug_fn(jax.random.key(3), depth, rects, valid)
    b = aug_fn(jax.random.key(3), depth, rects, valid)
    c = aug_fn(jax.random.key(4), depth, rects, valid)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rects, b.rects)
    assert not np.allclose(a.depth, c.depth)
    assert -np.pi <= float(a.angle) < np.pi and 0.4 <= float(a.zoom) <= 1.0


def test_identity_is_an_exact_crop(crop_fn):
    depth, rects, valid = _scene()
    out = crop_fn(jax.random.key(0), depth, rects, valid)
    # Centre = mean of the 8 valid corners = mean of the two rect centres = (82.5, 105);
    # top-left = round(centre - 48) = (34, 57) (np.round: 34.5 -> 34).
    np.testing.assert_allclose(out.depth, depth[34:34 + S, 57:57 + S], atol=1e-6)
    np.testing.assert_allclose(out.rects[:2], rects[:2] - jnp.array([34.0, 57.0]), atol=1e-4)
    np.testing.assert_array_equal(out.rect_valid, valid)


def test_crop_is_clamped_to_the_image(crop_fn):
    depth, rects, valid = _scene()
    rects = rects.at[:2].add(jnp.array([-60.0, -80.0]))  # centre near the top-left corner
    out = crop_fn(jax.random.key(0), depth, rects, valid)
    np.testing.assert_allclose(out.depth, depth[:S, :S], atol=1e-6)


def test_depth_moves_with_rectangles(aug_fn):
    depth, rects, valid = _scene()
    for seed in range(6):
        out = aug_fn(jax.random.key(seed), depth, rects, valid)
        before, after = corners_to_rect(rects[:2]), corners_to_rect(out.rects[:2])
        np.testing.assert_allclose(after.length, before.length / out.zoom, rtol=1e-4)
        np.testing.assert_allclose(np.asarray(wrap_angle(after.angle - before.angle - out.angle)), 0, atol=1e-4)
        for r, c in np.asarray(after.center):
            if 0 <= r <= S - 1 and 0 <= c <= S - 1:
                assert float(out.depth[int(round(r)), int(round(c))]) < 0.62  # on the blob, not the ~1.05 floor


def test_label_maps_commute_with_augmentation(aug_fn):
    depth, rects, valid = _scene()
    maps = jax.jit(functools.partial(label_maps, shape=(H, W)))(rects, valid)
    relabel = jax.jit(functools.partial(label_maps, shape=(S, S)))
    ious = []
    for seed in range(4):
        key = jax.random.key(seed)
        warped_quality = aug_fn(key, maps.quality, rects, valid).depth  # the same transform on the label image
        out = aug_fn(key, depth, rects, valid)
        relabelled = relabel(out.rects, out.rect_valid).quality
        a, b = np.asarray(warped_quality) > 0.5, np.asarray(relabelled) > 0.5
        ious.append((a & b).sum() / max((a | b).sum(), 1))
    assert min(ious) > 0.85  # only boundary pixels differ (bilinear blur, resampled edges)


def test_quarter_rotation_and_batch():
    depth, rects, valid = _scene()
    fn = jax.jit(functools.partial(augment_batch, out_size=S, rotation="quarter"))
    batch = fn(jax.random.key(0), jnp.stack([depth] * 8), jnp.stack([rects] * 8), jnp.stack([valid] * 8))
    angles = np.asarray(batch.angle)
    np.testing.assert_allclose(np.round(angles / (np.pi / 2)) * np.pi / 2, angles, atol=1e-6)
    assert set(np.round(angles / (np.pi / 2)).astype(int)) <= {0, 1, 2, 3}
    assert len(set(np.asarray(batch.zoom).tolist())) == 8  # one key per image
    assert batch.depth.shape == (8, S, S)


def test_bad_input():
    depth, rects, valid = _scene()
    with pytest.raises(GGError, match="rotation"):
        augment(jax.random.key(0), depth, rects, valid, rotation="random")
    with pytest.raises(GGError, match="depth"):
        augment(jax.random.key(0), depth[None], rects, valid)
    with pytest.raises(GGError, match="rects"):
        augment(jax.random.key(0), depth, rects[:, :3], valid)
