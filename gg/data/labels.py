"""Training targets: label maps from grasp rectangles (as the original), and training batches.

The original (`BoundingBoxes.draw` + the dataset code, docs/original_code.md §2.1) fills, for every
ground-truth rectangle in file order, the central third of the rectangle along the opening axis
(full jaw extent) with quality 1, angle = the rectangle's angle and width = its full length in
pixels; later rectangles overwrite earlier ones. The targets are cos 2θ, sin 2θ and
clip(width, 0, 150) / 150, so the background is quality 0, cos 1, sin 0, width 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from gg.data.rect import compact_corners, corners_to_rect, polygon_mask
from gg.types import GraspMaps

MAX_WIDTH_PX = 150.0  # width targets are fractions of this opening (the original's constant)


def label_maps(rects: jax.Array, rect_valid: jax.Array, *, shape: tuple[int, int],
               int_center: bool = False) -> GraspMaps:
    """Label maps of one image from its ground-truth rectangles.

    Args:
      rects: (R, 4, 2) float corners, [row, col] pixels, padded to a fixed R.
      rect_valid: (R,) bool, False for padding rows (they draw nothing).
      shape: static (H, W) of the maps.
      int_center: truncate rectangle centres to integer pixels, as the original does (shifts the
        regions by < 1 px); off by default.

    Returns:
      `GraspMaps` with fields of shape (H, W) float32: quality in {0, 1}, cos2 / sin2 of twice the
      rectangle angle, width = clip(length_px, 0, 150) / 150. vmap for batches.
    """
    rects = jnp.asarray(rects, jnp.float32)
    rect_valid = jnp.asarray(rect_valid, bool)
    params = corners_to_rect(rects)
    regions = compact_corners(rects, int_center=int_center)

    def draw(carry, x):
        quality, angle, width = carry
        region, valid, ang, length = x
        inside = polygon_mask(region, shape) & valid
        return (jnp.where(inside, 1.0, quality), jnp.where(inside, ang, angle),
                jnp.where(inside, length, width)), None

    zeros = jnp.zeros(shape, jnp.float32)
    # A scan in rectangle order keeps "later overwrites earlier" and holds one (H, W) map at a time.
    (quality, angle, width), _ = lax.scan(draw, (zeros, zeros, zeros),
                                          (regions, rect_valid, params.angle, params.length))
    return GraspMaps(quality=quality, cos2=jnp.cos(2 * angle), sin2=jnp.sin(2 * angle),
                     width=jnp.clip(width, 0.0, MAX_WIDTH_PX) / MAX_WIDTH_PX)


def net_input(depth_m: jax.Array) -> jax.Array:
    """The network input of the original: clip(depth - mean(depth), -1, 1).

    Args:
      depth_m: (H, W) float depth, metres (holes already filled).

    Returns:
      (H, W) float32.
    """
    depth_m = jnp.asarray(depth_m, jnp.float32)
    return jnp.clip(depth_m - jnp.mean(depth_m), -1.0, 1.0)


def make_training_batch(depth: jax.Array, rects: jax.Array, rect_valid: jax.Array, *,
                        int_center: bool = False) -> tuple[jax.Array, GraspMaps]:
    """Network inputs and label maps for a batch of (augmented) images. Traceable under jit.

    Args:
      depth: (B, H, W) float depth, metres.
      rects: (B, R, 4, 2) float ground-truth corners, [row, col] pixels.
      rect_valid: (B, R) bool.
      int_center: see `label_maps`.

    Returns:
      x: (B, H, W, 1) float32 network input (`net_input` per image).
      targets: `GraspMaps`, fields (B, H, W) float32.
    """
    depth = jnp.asarray(depth, jnp.float32)
    shape = (depth.shape[1], depth.shape[2])
    x = jax.vmap(net_input)(depth)[..., None]
    targets = jax.vmap(lambda r, v: label_maps(r, v, shape=shape, int_center=int_center))(rects, rect_valid)
    return x, targets


def verdict_label_maps(rects: jax.Array, rect_valid: jax.Array, success: jax.Array, *,
                       shape: tuple[int, int]) -> GraspMaps:
    """Label maps of one image from simulated candidates and their verdicts.

    Each candidate covers the central third of its rectangle along the opening axis, full jaw
    extent (the region `label_maps` fills). The quality target of a pixel is the success rate of the
    candidates covering it (0 where none does), so the quality head learns the probability
    that a grasp centred there works: failures are negatives on the object, not background,
    and overlapping successes and failures give intermediate values that rank grasps. Angle
    and width come from the covering candidates, successful ones drawn last (they win).

    Args:
      rects: (R, 4, 2) float corners, [row, col] pixels.
      rect_valid: (R,) bool, candidates that were simulated.
      success: (R,) bool, their trial verdicts.
      shape: static (H, W).

    Returns:
      `GraspMaps` of (H, W) float32: quality in [0, 1], cos2, sin2, width / 150 px.
    """
    rects = jnp.asarray(rects, jnp.float32)
    rect_valid = jnp.asarray(rect_valid, bool)
    success = jnp.asarray(success, bool) & rect_valid
    params = corners_to_rect(rects)
    inside = _central_thirds(params, rect_valid, shape)  # (R, H, W)
    n = inside.sum(0).astype(jnp.float32)
    ok = (inside & success[:, None, None]).sum(0).astype(jnp.float32)
    # The covering candidate that sets angle and width: the last successful one, else the last one.
    r = rects.shape[0]
    rank = jnp.arange(1, r + 1) + r * success.astype(jnp.int32)  # successes outrank failures
    top = jnp.argmax(jnp.where(inside, rank[:, None, None], 0), axis=0)
    covered = n > 0
    angle = jnp.where(covered, params.angle[top], 0.0)
    width = jnp.where(covered, params.length[top], 0.0)
    quality = jnp.where(covered, ok / jnp.maximum(n, 1.0), 0.0)
    return GraspMaps(quality=quality, cos2=jnp.cos(2 * angle), sin2=jnp.sin(2 * angle),
                     width=jnp.clip(width, 0.0, MAX_WIDTH_PX) / MAX_WIDTH_PX)


def _central_thirds(params, rect_valid: jax.Array, shape: tuple[int, int]) -> jax.Array:
    """(R, H, W) bool: pixel centres inside each valid rectangle's central third along its opening axis.

    |u| <= length / 6 along the opening axis (col, row) ∝ (cos θ, -sin θ) and |v| <= width / 2
    across it, boundary included (a rotated-frame test, cheaper than `polygon_mask` by the vertex
    count; it differs from it only on boundary ties).
    """
    rows = jnp.arange(shape[0], dtype=jnp.float32)[:, None]
    cols = jnp.arange(shape[1], dtype=jnp.float32)[None, :]
    dr = rows[None] - params.center[:, 0, None, None]
    dc = cols[None] - params.center[:, 1, None, None]
    cos, sin = jnp.cos(params.angle)[:, None, None], jnp.sin(params.angle)[:, None, None]
    u = dc * cos - dr * sin
    v = dc * sin + dr * cos
    eps = 1e-4
    return ((jnp.abs(u) <= params.length[:, None, None] / 6 + eps)
            & (jnp.abs(v) <= params.width[:, None, None] / 2 + eps) & rect_valid[:, None, None])


def verdict_masked_maps(rects: jax.Array, rect_valid: jax.Array, success: jax.Array, *,
                        shape: tuple[int, int]) -> tuple[GraspMaps, jax.Array]:
    """Label maps whose angle and width come only from successful candidates, with their mask.

    Quality is `verdict_label_maps`'s (the success rate of the covering candidates). Where at
    least one successful candidate covers a pixel, cos 2θ, sin 2θ and width / 150 are the means
    over the successful covering candidates (the least-squares target of their set, so the order
    of the candidates does not matter); elsewhere they are the background values (1, 0, 0) and
    the mask is False. A loss that weights the angle and width heads by the mask learns them
    only from grasps that worked, instead of from failures and from the table.

    Args:
      rects, rect_valid, success, shape: as `verdict_label_maps`.

    Returns:
      (maps, mask): `GraspMaps` of (H, W) float32 and an (H, W) bool mask.
    """
    rects = jnp.asarray(rects, jnp.float32)
    rect_valid = jnp.asarray(rect_valid, bool)
    success = jnp.asarray(success, bool) & rect_valid
    params = corners_to_rect(rects)
    quality = verdict_label_maps(rects, rect_valid, success, shape=shape).quality
    hits = _central_thirds(params, success, shape).astype(jnp.float32)  # (R, H, W), successes only
    n = hits.sum(0)
    mask = n > 0

    def mean(values, background):
        return jnp.where(mask, jnp.einsum("rhw,r->hw", hits, values) / jnp.maximum(n, 1.0), background)

    width = jnp.clip(params.length, 0.0, MAX_WIDTH_PX) / MAX_WIDTH_PX
    maps = GraspMaps(quality=quality, cos2=mean(jnp.cos(2 * params.angle), 1.0),
                     sin2=mean(jnp.sin(2 * params.angle), 0.0), width=mean(width, 0.0))
    return maps, mask
