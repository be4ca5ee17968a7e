"""From a pixel grasp in a synthetic view back to a 6-DoF grasp (thesis §4.3, docs/original_code.md §6).

Grasp frame (as `gg.types.Grasp6D`): column 0 = the jaws' closing axis, column 2 = the approach
direction (gripper -> object), column 1 = column 2 × column 0. The grasp position is the visible
surface point at the grasp centre pixel, which the gripper centre line aims at.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gg.geometry import FINGER_LENGTH, FINGER_THICKNESS, FINGER_WIDTH, gripper_lowest_z


class Jaws(NamedTuple):
    """Jaw geometry for the table collision check, metres.

    The defaults are the default gripper's jaws (`gg.geometry.FINGER_*`); a caller that executes
    grasps with another gripper passes its sizes (`gg.pipelines.ortho_grasps` does).

    finger_length: jaw extent along the approach.
    finger_thickness: jaw extent along the closing axis.
    finger_width: jaw extent along column 1 of the grasp rotation.
    tip_depth: how far past the grasp point (along the approach) the fingertips are when the
        check is made. 0 checks the jaws with their tips level with the grasp point: it rejects
        grasps whose closing axis puts a jaw into the table (the front/side-view failure the
        thesis guards against) without rejecting every top grasp of a flat object. Pass the
        executor's insertion depth to check the final jaw pose instead.
    margin: the lowest jaw point must be at least this high above the table.
    """

    finger_length: float = FINGER_LENGTH
    finger_thickness: float = FINGER_THICKNESS
    finger_width: float = FINGER_WIDTH
    tip_depth: float = 0.0
    margin: float = 0.0


def pixel_to_object(row: jax.Array, col: jax.Array, axes: jax.Array, centre: jax.Array,
                    pixel_size: jax.Array, surface: jax.Array, near: jax.Array, size: int) -> jax.Array:
    """The visible surface point (3,) in the object frame, metres, at pixel (row, col) of one view.

    Inverts Eq. 4.3 at the pixel centre; the coordinate along the view axis is the visible surface
    (the dilated, filled, unsmoothed image) at that pixel.

    Args:
      row, col: () int pixel indices.
      axes: (3, 3) (right, down, forward) of the view, object frame.
      centre: (3,) box centre, object frame.
      pixel_size: () metres per pixel.
      surface: (l, l) distances from the virtual camera plane (`Views.surface[v]`).
      near: () `Views.near[v]`.
      size: l.
    """
    u_right = (col.astype(pixel_size.dtype) + 0.5 - size / 2) * pixel_size
    u_down = (row.astype(pixel_size.dtype) + 0.5 - size / 2) * pixel_size
    height = near - surface[row, col]
    return centre + u_right * axes[0] + u_down * axes[1] - height * axes[2]


def grasp_rotation(angle: jax.Array, axes: jax.Array) -> jax.Array:
    """(3, 3) grasp rotation in the object frame for an image angle (radians) in one view.

    The angle follows `gg.types.PixelGrasps`: counter-clockwise from the column axis with rows down,
    so the closing axis in (row, col) is (-sin θ, cos θ) (the original's endpoint rule).
    """
    closing = jnp.cos(angle) * axes[0] - jnp.sin(angle) * axes[1]
    approach = axes[2]
    return jnp.stack([closing, jnp.cross(approach, closing), approach], axis=1)


def jaw_clearance(position: jax.Array, rotation: jax.Array, width_m: jax.Array, jaws: Jaws) -> jax.Array:
    """Height (metres) of the lowest point of either jaw box above the table (object frame z).

    Each jaw is a box of `finger_thickness` × `finger_width` × `finger_length` (closing axis, column
    1, approach), its inner face `width_m / 2` from the centre line, its tip `tip_depth` past the
    grasp point along the approach. The lowest point of a box of centre c and half extents e along
    unit axes a_i is c_z - Σ |a_i,z| e_i (`gg.geometry.gripper_lowest_z`, without the palm).
    """
    return gripper_lowest_z(position, rotation, width_m, finger_length=jaws.finger_length,
                            finger_thickness=jaws.finger_thickness, finger_width=jaws.finger_width,
                            tip_depth=jaws.tip_depth)


def endpoint_clearance(position: jax.Array, rotation: jax.Array, width_m: jax.Array) -> jax.Array:
    """Height (metres, object frame z) of the lower of the grasp's two end points p ± x·w/2.

    x is the closing axis (rotation column 0) and w the opening: the points where the jaws'
    inner faces meet the object's outline. This is the thesis's ground collision test for the
    front and side views (docs/original_code.md §6, "Grasp"; its code's version always passed,
    §9.2 item 4c); it ignores the jaws' own size, which `jaw_clearance` accounts for.
    """
    r = jnp.asarray(rotation, jnp.float32)
    return (jnp.asarray(position, jnp.float32)[..., 2]
            - 0.5 * jnp.abs(r[..., 2, 0]) * jnp.asarray(width_m, jnp.float32))


def clears_table(position: jax.Array, rotation: jax.Array, width_m: jax.Array, jaws: Jaws) -> jax.Array:
    """() bool: both jaws stay at least `jaws.margin` above the table."""
    return jaw_clearance(position, rotation, width_m, jaws) >= jaws.margin
