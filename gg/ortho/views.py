"""Canonical views, synthetic depth images and view scores (thesis §4.3.1–4.3.3).

A view is a virtual orthographic camera with its own (right, down, forward) axes in the object
frame, like a real camera image (not mirrored). `forward` is the approach direction of a grasp
predicted in that view (gripper -> object):
- front (index 0): forward = the horizontal object axis most aligned with the camera aim, signed
  to point along the aim (Eq. 4.1–4.2: the approach is always from the camera's side); down = -z.
- side (index 1): the other horizontal axis, signed the same way; down = -z.
- top (index 2): forward = -z; image "up" is the front approach (the far side of the object is
  at the top of the image, as in the real camera's image); down = -front approach.
In every view right = down × forward.

Pixel mapping (Eq. 4.3, the flips of the thesis are the sign of `right`/`down` above): a point
p (object frame) relative to the bounding-box centre b falls in
  col = floor((p - b)·right / p_s + l/2),  row = floor((p - b)·down / p_s + l/2),
with the one pixel size of Eq. 4.4, p_s = max AABB extent / (l - 2·padding - 1), for all three views.
Its height towards the virtual camera is h = -(p - b)·forward; each pixel keeps the largest h.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from gg.geometry import dot_rows
from gg.image import gaussian_filter, max_filter

VIEW_NAMES = ("front", "side", "top")
# padding (px each side of the object in a 300-px view) that the shipped weights were validated with
# (experiments/offnadir.py --padding on validation objects, docs/results.md §2d); the thesis used 80
SHIPPED_PADDING = 120
FRONT, SIDE, TOP = 0, 1, 2
_N_DUMP = 1024  # scatter slots for masked-out points, spread to avoid one hot atomic on GPUs


class ViewGeometry(NamedTuple):
    """The three virtual cameras.

    axes: (3, 3, 3): axes[v] = (right, down, forward) of view v, unit rows, object frame.
    centre: (3,) metres, object frame, centre of the object's axis-aligned bounding box.
    pixel_size: () metres per pixel, Eq. 4.4.
    """

    axes: jax.Array
    centre: jax.Array
    pixel_size: jax.Array


class Views(NamedTuple):
    """The three synthetic depth images and their scores (index order front, side, top).

    depth: (3, l, l) float32, metres, distance from the virtual camera plane after dilation,
        fill, inversion and Gaussian smoothing: the network input.
    surface: (3, l, l) the same before smoothing: the visible surface (used to map grasps back).
    known: (3, l, l) bool, pixels covered by the object after dilation (the rest is fill).
    near: (3,) metres, height of the nearest point towards each virtual camera, relative to the
        box centre (`surface` = near - height).
    entropy: (3,) bits, Eq. 4.5 over the points per pixel before dilation.
    mass: (3,) observable mass: the number of occupied pixels before dilation.
    """

    depth: jax.Array
    surface: jax.Array
    known: jax.Array
    near: jax.Array
    entropy: jax.Array
    mass: jax.Array


def _sign(x: jax.Array) -> jax.Array:
    return jnp.where(x >= 0, 1.0, -1.0).astype(x.dtype)


def canonical_axes(aim_obj: jax.Array) -> jax.Array:
    """(3, 3, 3) view axes (see module docstring) from the camera aim vector (3,) in the object frame."""
    ex, ey, ez = jnp.eye(3, dtype=aim_obj.dtype)
    front_is_x = jnp.abs(aim_obj[0]) >= jnp.abs(aim_obj[1])  # Eq. 4.1
    a_f = jnp.where(front_is_x, ex, ey)
    a_s = jnp.where(front_is_x, ey, ex)
    a_f = a_f * _sign(a_f @ aim_obj)  # Eq. 4.2
    a_s = a_s * _sign(a_s @ aim_obj)

    def frame(forward, down):
        return jnp.stack([jnp.cross(down, forward), down, forward])

    return jnp.stack([frame(a_f, -ez), frame(a_s, -ez), frame(-ez, -a_f)])


def view_geometry(points_obj: jax.Array, mask: jax.Array, aim_obj: jax.Array, *, size: int = 300,
                  padding: int = 80) -> ViewGeometry:
    """Axes, box centre and pixel size (Eq. 4.4) of the three views.

    Args:
      points_obj: (N, 3) float32, metres, object frame.
      mask: (N,) bool, the object points.
      aim_obj: (3,) camera aim vector, object frame.
      size: image side l in pixels (300 for GG-CNN).
      padding: d in pixels (80 as the thesis's evaluation scripts).
    """
    # per coordinate: a column reduction of the (N, 3) cloud is a strided pass on the CPU
    hi = jnp.stack([jnp.max(jnp.where(mask, points_obj[:, d], -jnp.inf)) for d in range(3)])
    lo = jnp.stack([jnp.min(jnp.where(mask, points_obj[:, d], jnp.inf)) for d in range(3)])
    any_pt = jnp.any(mask)
    hi, lo = jnp.where(any_pt, hi, 0.0), jnp.where(any_pt, lo, 0.0)
    pixel_size = jnp.max(hi - lo) / (size - 2 * padding - 1)
    return ViewGeometry(axes=canonical_axes(aim_obj), centre=(hi + lo) / 2,
                        pixel_size=jnp.maximum(pixel_size, 1e-9))


def project(points_obj: jax.Array, axes: jax.Array, centre: jax.Array, pixel_size: jax.Array,
            size: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Continuous image coordinates of points (N, 3) in one view (axes (3, 3)) or in V views at once
    (axes (V, 3, 3), one dot for all of them).

    Returns col, row, (N,) or (V, N), in pixels, with pixel (r, c) covering [c, c+1) × [r, r+1), and
    height, of the same shape, metres towards the virtual camera, relative to the box centre.
    """
    n = points_obj.shape[0]
    u = dot_rows(points_obj - centre, axes.reshape(-1, 3).T).reshape(n, -1, 3).swapaxes(0, 1)  # (V, N, 3)
    u = u[0] if axes.ndim == 2 else u
    return u[..., 0] / pixel_size + size / 2, u[..., 1] / pixel_size + size / 2, -u[..., 2]


def zbuffer(col: jax.Array, row: jax.Array, height: jax.Array, mask: jax.Array,
            size: int) -> tuple[jax.Array, jax.Array]:
    """Hard z-buffer: per pixel the largest height and the number of points.

    Returns (size, size) height (-inf where empty) and (size, size) float32 counts.
    """
    c, r = jnp.floor(col), jnp.floor(row)
    inside = mask & (c >= 0) & (c < size) & (r >= 0) & (r < size)
    dump = size * size + jnp.arange(col.shape[0]) % _N_DUMP
    idx = jnp.where(inside, r.astype(jnp.int32) * size + c.astype(jnp.int32), dump)
    n = size * size + _N_DUMP
    z = jnp.full((n,), -jnp.inf, height.dtype).at[idx].max(jnp.where(inside, height, -jnp.inf))
    counts = jnp.zeros((n,), jnp.float32).at[idx].add(inside.astype(jnp.float32))
    return z[: size * size].reshape(size, size), counts[: size * size].reshape(size, size)


def soft_zbuffer(col: jax.Array, row: jax.Array, height: jax.Array, mask: jax.Array, size: int,
                 temperature: float) -> tuple[jax.Array, jax.Array]:
    """Differentiable z-buffer: bilinear splatting with softmax-over-height weights.

    Each point spreads over the 4 pixels around it with bilinear weights b; a pixel's value is
    Σ b e^{h/τ} h / Σ b e^{h/τ}, which tends to the hard z-buffer's max as τ -> 0 and has
    gradients with respect to the heights and the in-plane positions of the points. Coverage
    Σ b plays the role of the counts (it sums to the number of points).

    Args:
      col, row, height, mask: as from `project` and the object mask, (N,).
      size: image side.
      temperature: τ, metres (e.g. a pixel size).

    Returns (size, size) height (-inf where uncovered) and (size, size) coverage.
    """
    x, y = col - 0.5, row - 0.5  # pixel centres at integers
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0, y - y0
    n = size * size + _N_DUMP
    dump = size * size + jnp.arange(col.shape[0]) % _N_DUMP
    idx, wts = [], []
    for dr, dc, b in ((0, 0, (1 - fy) * (1 - fx)), (0, 1, (1 - fy) * fx), (1, 0, fy * (1 - fx)), (1, 1, fy * fx)):
        r, c = y0 + dr, x0 + dc
        ok = mask & (c >= 0) & (c < size) & (r >= 0) & (r < size)
        idx.append(jnp.where(ok, r.astype(jnp.int32) * size + c.astype(jnp.int32), dump))
        wts.append(jnp.where(ok, b, 0.0))
    idx, b = jnp.concatenate(idx), jnp.concatenate(wts)
    h = jnp.tile(jnp.where(mask, height, 0.0), 4) / temperature
    logit = h + jnp.log(b + 1e-12)
    top = jnp.full((n,), -jnp.inf, h.dtype).at[idx].max(jnp.where(b > 0, logit, -jnp.inf))
    top = lax.stop_gradient(jnp.where(jnp.isfinite(top), top, 0.0))
    w = (b + 1e-12) * jnp.exp(h - top[idx]) * (b > 0)
    num = jnp.zeros((n,), h.dtype).at[idx].add(w * h * temperature)
    den = jnp.zeros((n,), h.dtype).at[idx].add(w)
    cover = jnp.zeros((n,), h.dtype).at[idx].add(b)
    occupied = cover > 1e-6
    z = jnp.where(occupied, num / jnp.where(occupied, den, 1.0), -jnp.inf)
    return z[: size * size].reshape(size, size), cover[: size * size].reshape(size, size)


def finish_view(z: jax.Array, *, radius: int = 3, sigma: float = 2.0,
                background: jax.Array | float = -jnp.inf) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Dilation, fill, inversion and smoothing of one z-buffer (§4.3.2).

    Smoothing is `skimage.filters.gaussian`'s (mode 'nearest', truncate 4), as the original.

    Occupied pixels are grey-dilated over a (2·radius+1)² square (each keeps the nearest height in
    its window, so nearer surfaces occlude farther ones), empty pixels get the lowest known height,
    and heights become distances from the virtual camera plane through the nearest point:
    d = near - h >= 0. The original code's `max - img + min` differs by a constant, which the
    network's mean subtraction removes.

    Args:
      z: (l, l) heights, metres, -inf where empty.
      background: () height to fill empty pixels with instead of the lowest known one, when
        finite (the table's height for the top view, see `synthesize_views`).

    Returns (depth (l, l) smoothed distances, surface (l, l) unsmoothed distances, known (l, l)
    bool, near ()).
    """
    dil = max_filter(z, radius)  # separable: equal to a (2r+1)² reduce_window with -inf padding
    known = jnp.isfinite(dil)
    any_known = jnp.any(known)
    lowest = jnp.where(any_known, jnp.min(jnp.where(known, dil, jnp.inf)), 0.0)
    lowest = jnp.where(jnp.isfinite(background), background, lowest)
    near = jnp.where(any_known, jnp.max(jnp.where(known, dil, -jnp.inf)), 0.0)
    surface = near - jnp.where(known, dil, lowest)
    return gaussian_filter(surface, sigma, mode="nearest"), surface, known, near


def view_scores(counts: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Entropy (Eq. 4.5, bits) and observable mass (occupied pixels) of a (l, l) count image.

    p_i = points in pixel i / points in the cloud; empty pixels contribute nothing.
    """
    p = counts / jnp.maximum(jnp.sum(counts), 1e-12)
    pos = p > 0
    logp = jnp.log2(jnp.where(pos, p, 1.0))
    entropy = -jnp.sum(jnp.where(pos, p * logp, 0.0))
    return entropy, jnp.sum(pos).astype(jnp.float32)


def synthesize_views(points_obj: jax.Array, mask: jax.Array, geom: ViewGeometry, *, size: int = 300,
                     radius: int = 3, sigma: float = 2.0, temperature: float | None = None,
                     table_background: bool = False) -> Views:
    """The three synthetic depth images and their scores, as one batched op over views.

    Args:
      points_obj: (N, 3) float32, metres, object frame.
      mask: (N,) bool, the object points.
      geom: from `view_geometry`.
      size: l, pixels.
      radius: dilation radius, pixels (thesis 3).
      sigma: Gaussian smoothing σ, pixels (thesis 2).
      temperature: None for the hard z-buffer (the thesis's); a float τ in metres for the
        differentiable `soft_zbuffer`.
      table_background: fill the top view's empty pixels with the table's height instead of the
        lowest object point. Not in the thesis: with its fill a flat-topped object seen from above
        (only the top face visible) gives a constant image, in which no network finds a peak.

    Returns:
      Views.
    """

    table_h = -geom.centre[2]  # height of the table z = 0 towards the top camera, relative to the centre
    background = jnp.stack([-jnp.inf, -jnp.inf, table_h if table_background else -jnp.inf]).astype(jnp.float32)

    cols, rows, heights = project(points_obj, geom.axes, geom.centre, geom.pixel_size, size)  # (3, N) each

    def one(col, row, h, background):
        if temperature is None:
            z, counts = zbuffer(col, row, h, mask, size)
        else:
            z, counts = soft_zbuffer(col, row, h, mask, size, temperature)
        depth, surface, known, near = finish_view(z, radius=radius, sigma=sigma, background=background)
        entropy, mass = view_scores(counts)
        return Views(depth, surface, known, near, entropy, mass)

    return jax.vmap(one)(cols, rows, heights, background)
