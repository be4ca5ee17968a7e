"""Grasp rectangles: corners <-> (centre, angle, length, width), and polygon rasterisation.

Conventions (those of the GG-CNN code, `utils/dataset_processing/grasp.py`):

* Points are `[row, col]` pixel coordinates, float32; a rectangle is `corners` (..., 4, 2).
* Corners 0 -> 1 run along the gripper opening ("length" = |p1 - p0|); corners 1 -> 2 run along
  the jaws ("width" = |p2 - p1|, the jaw extent).
* angle = ((atan2(-dy, dx) + π/2) mod π) - π/2 of the edge p0 -> p1 (dy rows, dx cols), in
  [-π/2, π/2): counter-clockwise from the column axis as seen on screen (rows point down).
* `rect_to_corners` is the original `Grasp.as_gr`, so `corners_to_rect(rect_to_corners(r)) == r`
  up to the π wrap of the angle.

The original casts the centre of a rectangle to int (`points.mean(0).astype(int)`); here it is the
float mean of the corners.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gg.types import PixelGrasps

# Distance (px) under which a pixel centre counts as lying on a polygon edge. skimage.draw.polygon
# includes boundary points exactly; this tolerance only absorbs float32 rounding.
_EDGE_EPS = 1e-4


class Rect(NamedTuple):
    """A grasp rectangle in parameter form; fields broadcast over leading axes.

    center: (..., 2) float32, [row, col] pixels.
    angle: (...,) float32, radians in [-π/2, π/2), image frame (see module docstring).
    length: (...,) float32, gripper opening in pixels (|p1 - p0|).
    width: (...,) float32, jaw extent in pixels (|p2 - p1|).
    """

    center: jax.Array
    angle: jax.Array
    length: jax.Array
    width: jax.Array


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wraps grasp angles (radians) into [-π/2, π/2): a parallel-jaw grasp is symmetric under π."""
    return (angle + jnp.pi / 2) % jnp.pi - jnp.pi / 2


def corners_to_rect(corners: jax.Array) -> Rect:
    """Parameters of rectangles given by their corners.

    Args:
      corners: (..., 4, 2) float, [row, col] pixels, in the Cornell corner order (0 -> 1 along
        the opening, 1 -> 2 along the jaws).

    Returns:
      `Rect` with leading shape (...). The centre is the mean of the four corners.
    """
    corners = jnp.asarray(corners, jnp.float32)
    d01 = corners[..., 1, :] - corners[..., 0, :]
    d12 = corners[..., 2, :] - corners[..., 1, :]
    angle = wrap_angle(jnp.arctan2(-d01[..., 0], d01[..., 1]))
    return Rect(center=corners.mean(axis=-2), angle=angle,
                length=jnp.linalg.norm(d01, axis=-1), width=jnp.linalg.norm(d12, axis=-1))


def rect_to_corners(rect: Rect) -> jax.Array:
    """Corners of rectangles given by their parameters (the original `Grasp.as_gr`).

    Args:
      rect: `Rect` with broadcastable leading shapes (...).

    Returns:
      (..., 4, 2) float32 corners, [row, col] pixels.
    """
    center = jnp.asarray(rect.center, jnp.float32)
    angle, length, width = (jnp.asarray(v, jnp.float32) for v in (rect.angle, rect.length, rect.width))
    co, si = jnp.cos(angle), jnp.sin(angle)
    half_l, half_w = length / 2, width / 2
    r, c = center[..., 0], center[..., 1]
    r1, c1 = r + half_l * si, c - half_l * co
    r2, c2 = r - half_l * si, c + half_l * co
    rows = jnp.stack([r1 - half_w * co, r2 - half_w * co, r2 + half_w * co, r1 + half_w * co], axis=-1)
    cols = jnp.stack([c1 - half_w * si, c2 - half_w * si, c2 + half_w * si, c1 + half_w * si], axis=-1)
    return jnp.stack([rows, cols], axis=-1)


def grasps_to_corners(grasps: PixelGrasps) -> jax.Array:
    """Rectangles of predicted grasps, as the original `detect_grasps` builds them for the IoU.

    The rectangle is centred on the grasp pixel, rotated by its angle, with length = width_px
    (the opening) and width = width_px / 2 (the jaw size); `grasps.valid` is not applied.

    Args:
      grasps: `gg.types.PixelGrasps` with fields of shape (..., k).

    Returns:
      (..., k, 4, 2) float32 corners, [row, col] pixels.
    """
    center = jnp.stack([jnp.asarray(grasps.row, jnp.float32), jnp.asarray(grasps.col, jnp.float32)], -1)
    width_px = jnp.asarray(grasps.width_px, jnp.float32)
    return rect_to_corners(Rect(center, grasps.angle, width_px, width_px / 2))


def compact_corners(corners: jax.Array, *, int_center: bool = False) -> jax.Array:
    """The central third of rectangles along the opening axis, with the full jaw extent.

    This is the region in which the original label maps mark a grasp
    (`GraspRectangle.compact_polygon_coords`).

    Args:
      corners: (..., 4, 2) float, [row, col] pixels.
      int_center: truncate the centre to integer pixels first, as the original does.

    Returns:
      (..., 4, 2) float32 corners of the central third.
    """
    rect = corners_to_rect(corners)
    center = jnp.trunc(rect.center) if int_center else rect.center
    return rect_to_corners(Rect(center, rect.angle, rect.length / 3, rect.width))


def polygon_mask(corners: jax.Array, shape: tuple[int, int]) -> jax.Array:
    """Pixels whose centres lie inside or on a polygon, as `skimage.draw.polygon(rows, cols, shape)`.

    Crossing-number test on every pixel centre of the grid, plus points on an edge (skimage
    includes the boundary). A polygon of zero area gives an empty mask. Written for one polygon;
    vmap for several.

    Args:
      corners: (V, 2) float, [row, col] pixel coordinates of the polygon's vertices, in order.
      shape: static (H, W) of the pixel grid.

    Returns:
      (H, W) bool mask.
    """
    corners = jnp.asarray(corners, jnp.float32)
    rows = jnp.arange(shape[0], dtype=jnp.float32)[:, None]
    cols = jnp.arange(shape[1], dtype=jnp.float32)[None, :]
    a = corners
    b = jnp.roll(corners, -1, axis=0)
    inside = jnp.zeros(shape, bool)
    on_edge = jnp.zeros(shape, bool)
    for k in range(corners.shape[0]):
        (ar, ac), (br, bc) = a[k], b[k]
        # Crossing number over a ray towards +col; half-open in rows so shared vertices count once.
        spans = ((ar <= rows) & (rows < br)) | ((br <= rows) & (rows < ar))
        dr = jnp.where(br == ar, 1.0, br - ar)
        cross_col = ac + (bc - ac) * (rows - ar) / dr
        inside = inside ^ (spans & (cols < cross_col))
        length = jnp.hypot(br - ar, bc - ac)
        dist = jnp.abs((br - ar) * (cols - ac) - (bc - ac) * (rows - ar)) / jnp.maximum(length, 1e-12)
        along = ((rows - ar) * (br - ar) + (cols - ac) * (bc - ac)) / jnp.maximum(length, 1e-12)
        near_vertex = jnp.hypot(rows - ar, cols - ac) <= _EDGE_EPS
        on_edge = on_edge | near_vertex | (
            (length > _EDGE_EPS) & (dist <= _EDGE_EPS) & (along >= -_EDGE_EPS) & (along <= length + _EDGE_EPS))
    # A polygon of zero area covers no pixel (skimage returns an arbitrary part of its outline).
    return (inside | on_edge) & (jnp.abs(_signed_area(corners)) > _EDGE_EPS)


def _signed_area(poly: jax.Array) -> jax.Array:
    nxt = jnp.roll(poly, -1, axis=0)
    return 0.5 * jnp.sum(poly[:, 0] * nxt[:, 1] - nxt[:, 0] * poly[:, 1])
