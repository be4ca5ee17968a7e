"""The rectangle metric: IoU of grasp rectangles, the π-wrapped angle test, and grasp matching.

A predicted grasp matches the ground truth when its rectangle has IoU > 0.25 (strict) with some
ground-truth rectangle whose angle differs by at most 30° (`gg`'s fixed π wrap, dougsm/ggcnn PR
#15); an image succeeds when any of its top-n predictions matches (`evaluation.calculate_iou_match`
of the original). `legacy_angle=True` reproduces the RSS2018 / thesis test `|a - b| mod π > π/6`,
which wrongly rejects e.g. 1.57 vs -1.57 (docs/original_code.md §4).

`iou` is the exact area IoU of two convex polygons (Sutherland–Hodgman clipping with fixed-size
buffers); `iou_raster` counts pixel centres as the original does (skimage.draw.polygon fill on a
canvas), for cross-checks. They agree to a few hundredths on rectangles tens of pixels wide.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gg.data.rect import corners_to_rect, polygon_mask, wrap_angle


def angle_diff(a: jax.Array, b: jax.Array) -> jax.Array:
    """Difference of grasp angles modulo π: |(a - b + π/2) mod π - π/2|, in [0, π/2].

    Args:
      a, b: broadcastable float arrays, radians.
    """
    return jnp.abs(wrap_angle(jnp.asarray(a) - jnp.asarray(b)))


def _cross(o: jax.Array, a: jax.Array, p: jax.Array) -> jax.Array:
    return (a[..., 0] - o[..., 0]) * (p[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (p[..., 0] - o[..., 0])


def _area(poly: jax.Array) -> jax.Array:
    nxt = jnp.roll(poly, -1, axis=0)
    return 0.5 * jnp.sum(poly[:, 0] * nxt[:, 1] - nxt[:, 0] * poly[:, 1])


def _clip_half_plane(poly, count, e0, e1, sign):
    """One Sutherland–Hodgman step: keeps the part of `poly[:count]` left of e0->e1 (times sign)."""
    m = poly.shape[0]
    idx = jnp.arange(m)
    nxt = poly[jnp.where(idx + 1 < count, idx + 1, 0)]
    d_cur = sign * _cross(e0, e1, poly)
    d_nxt = sign * _cross(e0, e1, nxt)
    cur_in, nxt_in = d_cur >= 0, d_nxt >= 0
    denom = d_cur - d_nxt
    t = jnp.where(denom == 0, 0.0, d_cur / jnp.where(denom == 0, 1.0, denom))
    crossing = poly + t[:, None] * (nxt - poly)
    edge_ok = idx < count
    # Each edge cur->nxt emits [its crossing with the line, if any] then [nxt, if inside].
    cand = jnp.stack([crossing, nxt], axis=1).reshape(2 * m, 2)
    keep = jnp.stack([edge_ok & (cur_in != nxt_in), edge_ok & nxt_in], axis=1).reshape(2 * m)
    slot = jnp.where(keep, jnp.cumsum(keep) - 1, m)
    out = jnp.zeros_like(poly).at[slot].set(cand, mode="drop")
    return out, jnp.minimum(jnp.sum(keep), m)


def _iou_one(a: jax.Array, b: jax.Array) -> jax.Array:
    a = a.astype(jnp.float32)
    b = b.astype(jnp.float32)
    m = a.shape[0] + b.shape[0]
    poly = jnp.zeros((m, 2), jnp.float32).at[: a.shape[0]].set(a)
    count = jnp.asarray(a.shape[0])
    area_b = _area(b)
    sign = jnp.where(area_b >= 0, 1.0, -1.0)
    for k in range(b.shape[0]):
        poly, count = _clip_half_plane(poly, count, b[k], b[(k + 1) % b.shape[0]], sign)
    # Pad unused slots with the first vertex: the shoelace terms they add are zero.
    poly = jnp.where((jnp.arange(m) < count)[:, None], poly, poly[0])
    inter = jnp.where(count >= 3, jnp.abs(_area(poly)), 0.0)
    union = jnp.abs(_area(a)) + jnp.abs(area_b) - inter
    return jnp.where(union > 0, inter / jnp.where(union > 0, union, 1.0), 0.0)


def iou(rect_a: jax.Array, rect_b: jax.Array) -> jax.Array:
    """Exact area intersection-over-union of convex polygons (grasp rectangles).

    Args:
      rect_a: (..., V, 2) float corners, [row, col] pixels, in order (either orientation).
      rect_b: (..., U, 2) float corners; leading axes broadcast against `rect_a`'s.

    Returns:
      (...) float32 IoU in [0, 1]; 0 where the union has zero area.
    """
    return jnp.vectorize(_iou_one, signature="(v,2),(u,2)->()")(jnp.asarray(rect_a), jnp.asarray(rect_b))


def iou_raster(rect_a: jax.Array, rect_b: jax.Array, *, shape: tuple[int, int]) -> jax.Array:
    """IoU counted on pixel centres, as the original `GraspRectangle.iou`.

    Both polygons are filled like `skimage.draw.polygon` (pixel centres inside or on the boundary);
    union = pixels in either, intersection = pixels in both. Pixels outside [0, H) × [0, W) are
    dropped: the original also drops negative coordinates and sizes its canvas to fit both
    rectangles, so pass a `shape` that covers them to reproduce it.

    Args:
      rect_a, rect_b: (V, 2) float corners, [row, col] pixels.
      shape: static (H, W) canvas size.

    Returns:
      () float32 IoU; 0 where the union is empty.
    """
    ma = polygon_mask(rect_a, shape)
    mb = polygon_mask(rect_b, shape)
    inter = jnp.sum(ma & mb)
    union = jnp.sum(ma | mb)
    return jnp.where(union > 0, inter / jnp.maximum(union, 1), 0.0).astype(jnp.float32)


def grasp_match(pred_rects: jax.Array, gt_rects: jax.Array, gt_valid: jax.Array, *,
                pred_valid: jax.Array | None = None, iou_threshold: float = 0.25,
                angle_threshold: float = jnp.pi / 6, legacy_angle: bool = False) -> jax.Array:
    """Whether any of the top-n predicted rectangles matches a ground-truth rectangle (one image).

    Success: IoU > `iou_threshold` (strict) and angle difference <= `angle_threshold` with at least
    one valid ground-truth rectangle. Angles are taken from the corners (`corners_to_rect`).

    Args:
      pred_rects: (n, 4, 2) float corners of the n predictions, [row, col] pixels.
      gt_rects: (G, 4, 2) float ground-truth corners, [row, col] pixels.
      gt_valid: (G,) bool, False for padding rows of `gt_rects`.
      pred_valid: (n,) bool, False for missing predictions (`PixelGrasps.valid`); default all valid.
      iou_threshold: IoU that must be exceeded.
      angle_threshold: largest allowed angle difference, radians.
      legacy_angle: use the RSS2018 / thesis test `|a - b| mod π <= angle_threshold` (no π wrap)
        instead of `angle_diff`, to compare with the thesis numbers.

    Returns:
      () bool.
    """
    pred_rects = jnp.asarray(pred_rects, jnp.float32)
    gt_rects = jnp.asarray(gt_rects, jnp.float32)
    if pred_valid is None:
        pred_valid = jnp.ones(pred_rects.shape[:-2], bool)
    ious = iou(pred_rects[:, None], gt_rects[None, :])  # (n, G)
    a_pred = corners_to_rect(pred_rects).angle[:, None]
    a_gt = corners_to_rect(gt_rects).angle[None, :]
    if legacy_angle:
        angle_ok = (jnp.abs(a_pred - a_gt) % jnp.pi) <= angle_threshold
    else:
        angle_ok = angle_diff(a_pred, a_gt) <= angle_threshold
    hit = angle_ok & (ious > iou_threshold) & jnp.asarray(gt_valid, bool)[None, :] \
        & jnp.asarray(pred_valid, bool)[:, None]
    return jnp.any(hit)


def grasp_match_batch(pred_rects: jax.Array, gt_rects: jax.Array, gt_valid: jax.Array, *,
                      pred_valid: jax.Array | None = None, iou_threshold: float = 0.25,
                      angle_threshold: float = jnp.pi / 6, legacy_angle: bool = False) -> jax.Array:
    """`grasp_match` over a batch of images.

    Args:
      pred_rects: (B, n, 4, 2); gt_rects: (B, G, 4, 2); gt_valid: (B, G); pred_valid: (B, n) or None.
      Other arguments as `grasp_match`.

    Returns:
      (B,) bool; its mean is the IoU success rate.
    """
    pred_rects = jnp.asarray(pred_rects, jnp.float32)
    if pred_valid is None:
        pred_valid = jnp.ones(pred_rects.shape[:-2], bool)

    def one(p, g, gv, pv):
        return grasp_match(p, g, gv, pred_valid=pv, iou_threshold=iou_threshold,
                           angle_threshold=angle_threshold, legacy_angle=legacy_angle)

    return jax.vmap(one)(pred_rects, gt_rects, gt_valid, pred_valid)
