"""IoU metric: hand-derived values, exact vs rasterised vs the original skimage code, angle wrap, matching."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from skimage.draw import polygon

from gg.data import Rect, angle_diff, grasp_match, grasp_match_batch, iou, iou_raster, rect_to_corners


def _square(r0, c0, s):
    return jnp.array([[r0, c0], [r0, c0 + s], [r0 + s, c0 + s], [r0 + s, c0]], jnp.float32)


def _original_iou(a, b):
    """dougsm/ggcnn GraspRectangle.iou without the angle test: skimage fill on a (max+1) canvas."""
    rr1, cc1 = polygon(a[:, 0], a[:, 1])
    rr2, cc2 = polygon(b[:, 0], b[:, 1])
    r_max = max(rr1.max(), rr2.max()) + 1
    c_max = max(cc1.max(), cc2.max()) + 1
    canvas = np.zeros((r_max, c_max))
    canvas[rr1, cc1] += 1
    canvas[rr2, cc2] += 1
    union = np.sum(canvas > 0)
    return np.sum(canvas == 2) / union if union else 0.0


@pytest.fixture(scope="module")
def iou_fn():
    return jax.jit(iou)


@pytest.fixture(scope="module")
def match_fn():
    return jax.jit(grasp_match, static_argnames=("legacy_angle",))


@pytest.fixture(scope="module")
def raster_fn():
    return jax.jit(lambda a, b: iou_raster(a, b, shape=(200, 200)))


def test_hand_derived_iou(iou_fn):
    # Squares of side 10 offset by half a side: overlap 50, union 150 -> 1/3.
    np.testing.assert_allclose(iou_fn(_square(0, 0, 10), _square(0, 5, 10)), 1 / 3, rtol=1e-6)
    np.testing.assert_allclose(iou_fn(_square(0, 0, 10), _square(0, 0, 10)), 1.0, rtol=1e-6)
    np.testing.assert_allclose(iou_fn(_square(0, 0, 10), _square(20, 20, 10)), 0.0, atol=0)
    # Touching edges share no area.
    np.testing.assert_allclose(iou_fn(_square(0, 0, 10), _square(0, 10, 10)), 0.0, atol=1e-7)
    # Nested: 5x5 inside 10x10 -> 25/100.
    np.testing.assert_allclose(iou_fn(_square(0, 0, 10), _square(2, 2, 5)), 0.25, rtol=1e-6)
    # A 40x20 rectangle and itself rotated 90° about its centre: overlap 20x20 = 400,
    # union 800 + 800 - 400 = 1200 -> 1/3 (whatever the base angle).
    r = Rect(jnp.array([50.0, 50.0]), 0.3, 40.0, 20.0)
    a, b = rect_to_corners(r), rect_to_corners(r._replace(angle=0.3 + np.pi / 2))
    np.testing.assert_allclose(iou_fn(a, b), 1 / 3, rtol=1e-5)
    # Orientation of the corner order does not matter.
    np.testing.assert_allclose(iou_fn(a[::-1], b), 1 / 3, rtol=1e-5)
    # Degenerate (zero-area) rectangles give 0, not NaN.
    flat = jnp.array([[0.0, 0], [0, 10], [0, 10], [0, 0]])
    assert float(iou_fn(flat, flat)) == 0.0


def test_iou_broadcasts(iou_fn):
    a = jnp.stack([_square(0, 0, 10), _square(0, 5, 10)])  # (2, 4, 2)
    out = iou_fn(a[:, None], a[None, :])
    np.testing.assert_allclose(out, [[1, 1 / 3], [1 / 3, 1]], rtol=1e-6)


def _random_pairs(rng, n, size=(30, 80), width=(15, 40)):
    for _ in range(n):
        c = rng.uniform(60, 140, 2)
        ra = Rect(c, rng.uniform(-1.6, 1.6), rng.uniform(*size), rng.uniform(*width))
        rb = Rect(c + rng.normal(0, 8, 2), ra.angle + rng.normal(0, 0.4), ra.length * rng.uniform(0.7, 1.3),
                  ra.width * rng.uniform(0.7, 1.3))
        yield np.asarray(rect_to_corners(ra)), np.asarray(rect_to_corners(rb))


def test_exact_vs_raster_vs_original(iou_fn, raster_fn):
    rng = np.random.default_rng(0)
    exact, raster, orig = [], [], []
    for a, b in _random_pairs(rng, 60):
        exact.append(float(iou_fn(a, b)))
        raster.append(float(raster_fn(a, b)))
        orig.append(_original_iou(a.astype(np.float64), b.astype(np.float64)))
    exact, raster, orig = map(np.asarray, (exact, raster, orig))
    assert exact.min() < 0.25 < exact.max()  # the sample straddles the threshold
    np.testing.assert_allclose(raster, orig, atol=2e-3)   # same pixels up to float32 rounding
    np.testing.assert_allclose(exact, raster, atol=0.03)  # area vs pixel count


def test_angle_diff_wrap():
    np.testing.assert_allclose(angle_diff(1.57, -1.57), np.pi - 3.14, atol=1e-6)
    np.testing.assert_allclose(angle_diff(0.2, -0.1), 0.3, atol=1e-6)
    np.testing.assert_allclose(angle_diff(np.pi / 2 - 0.1, -np.pi / 2 + 0.1), 0.2, atol=1e-6)
    np.testing.assert_allclose(angle_diff(0.0, np.pi / 2), np.pi / 2, atol=1e-6)


def _rects(centers, angles, length=40.0, width=20.0):
    return rect_to_corners(Rect(jnp.asarray(centers, jnp.float32), jnp.asarray(angles, jnp.float32),
                                jnp.full(len(angles), length), jnp.full(len(angles), width)))


def test_plus_minus_90_degrees_fixed_vs_legacy(match_fn):
    # The same vertical grasp labelled 1.57 and -1.57: identical rectangles up to π.
    pred = _rects([[100, 100]], [1.57])
    gt = _rects([[100, 100]], [-1.57])
    valid = jnp.array([True])
    assert bool(match_fn(pred, gt, valid))
    assert not bool(match_fn(pred, gt, valid, legacy_angle=True))
    # Where no wrap is involved both tests agree.
    gt2 = _rects([[100, 100]], [1.2])
    assert bool(match_fn(pred, gt2, valid)) and bool(match_fn(pred, gt2, valid, legacy_angle=True))


def test_grasp_match_thresholds(match_fn):
    valid = jnp.array([True])
    base = _rects([[100, 100]], [0.0])
    # 31° off fails the angle test even though the rectangles overlap heavily.
    assert not bool(match_fn(_rects([[100, 100]], [np.deg2rad(31)]), base, valid))
    assert bool(match_fn(_rects([[100, 100]], [np.deg2rad(29)]), base, valid))
    # Axis-aligned 40x20 shifted along the opening by s: IoU = (40-s)/(40+s); s = 24 -> 0.25 exactly.
    # The threshold is strict, so IoU = 0.25 fails and s = 23 (IoU 17/63 = 0.27) passes.
    assert not bool(match_fn(_rects([[100, 124]], [0.0]), base, valid))
    assert bool(match_fn(_rects([[100, 123]], [0.0]), base, valid))
    # Invalid ground truth and invalid predictions never match.
    assert not bool(match_fn(base, base, jnp.array([False])))
    assert not bool(match_fn(base, base, valid, pred_valid=jnp.array([False])))


def test_top_n_and_batch(match_fn):
    gt = _rects([[100, 100], [200, 50]], [0.0, 1.0])
    gt_valid = jnp.array([True, True])
    miss = _rects([[20, 20]], [0.0])[0]
    pred = jnp.stack([miss, _rects([[200, 52]], [1.05])[0]])  # the second of the top 2 hits GT 1
    assert bool(match_fn(pred, gt, gt_valid))
    assert not bool(match_fn(pred[:1], gt, gt_valid))
    traces = []

    def batch(*args):
        traces.append(1)
        return grasp_match_batch(*args)

    fn = jax.jit(batch)
    preds = jnp.stack([pred, jnp.stack([miss, miss])])
    out = fn(preds, jnp.stack([gt, gt]), jnp.stack([gt_valid, gt_valid]))
    np.testing.assert_array_equal(out, [True, False])
    fn(preds + 1.0, jnp.stack([gt, gt]), jnp.stack([gt_valid, gt_valid]))
    assert len(traces) == 1  # new values, same shapes: no retrace


def test_iou_gradient_finite():
    a = _square(0, 0, 10)
    g = jax.jit(jax.grad(lambda b: iou(a, b)))(_square(0, 5, 10))
    # Shifting b by δ columns: I = 10 (5 - δ), U = 200 - I, so dIoU/dδ = (-10·150 - 50·10) / 150² = -2/22.5.
    np.testing.assert_allclose(g[:, 1].sum(), -2 / 22.5, rtol=1e-4)
    assert np.all(np.isfinite(np.asarray(g)))
