"""Scale-normalised inference: run a planar network at the image scale it was trained for.

A GG-CNN-family network is not scale invariant: its receptive field and its training set fix
the object sizes, in pixels, that it grasps well. With a pinhole camera an object's size in
pixels is proportional to fx / distance. `predict_grasp_scaled` resamples the depth image by a
factor `scale` (nearest neighbour, so holes stay holes and no depth is invented), runs
`predict_grasp` on it, and maps the grasps back to the input image's pixels:

    row = (row' + 0.5) / s_row - 0.5,   col = (col' + 0.5) / s_col - 0.5,   width_px = width' / s

where s_row = H' / H and s_col = W' / W are the exact factors after rounding H' and W' up to a
multiple of the network's stride product. Angles are kept (s_row ≈ s_col; the difference is
below one pixel over the image). Peak spacing and the Gaussian σ apply in the resampled image,
i.e. in units of the training scale.

`scale_for_distance(distance_m, reference_m)` is distance / reference: an image taken from
`distance_m` is resampled so that objects appear as they would from `reference_m` with the same
intrinsics.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from gg.nets.arch import Arch
from gg.types import GGError, PixelGrasps, Params

if TYPE_CHECKING:
    from gg.nets.postprocess import SmoothedMaps

__all__ = ["stride_multiple", "resample_size", "resample_depth", "predict_grasp_scaled", "predict_maps_scaled",
           "grasps_to_input", "scale_for_distance"]

MIN_SCALE, MAX_SCALE = 0.1, 4.0


def stride_multiple(arch: Arch) -> int:
    """The step of input sizes the network maps onto themselves: the product of its down-sampling
    strides (strided convs and max-pools), 12 for GG-CNN and GG-CNN+ (3·2·2). H and W must be
    multiples of it."""
    m = 1
    for layer in arch.layers:
        if layer.kind in ("conv", "max_pool") and layer.stride > 1:
            m *= layer.stride
    return m


def scale_for_distance(distance_m, reference_m: float):
    """The resampling factor that shows objects seen from `distance_m` as from `reference_m`.

    distance_m: a distance, metres, or an (S,) array of them (one an image); reference_m: one
    distance, metres. Returns distance / reference: a float, or an (S,) float64 array.
    """
    try:
        d, r = np.asarray(distance_m, np.float64), float(reference_m)
    except (TypeError, ValueError) as e:
        raise GGError(f"distance_m must be a number or an array of numbers and reference_m a number, got "
                      f"{distance_m!r} and {reference_m!r}") from e
    if d.ndim > 1 or not (np.all(np.isfinite(d)) and math.isfinite(r) and np.all(d > 0) and r > 0):
        raise GGError(f"distance_m (a number or an (S,) array) and reference_m must be finite and > 0, got "
                      f"{distance_m} and {reference_m}")
    return float(d) / r if d.ndim == 0 else d / r


def resample_size(h: int, w: int, scale: float, multiple: int) -> tuple[int, int]:
    """(H', W'): H·scale and W·scale rounded up to a multiple of `multiple` (at least one step)."""
    up = lambda n: max(multiple, int(math.ceil(n * scale / multiple - 1e-9)) * multiple)
    return up(h), up(w)


def resample_depth(depth_m: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resampling of (..., H, W) depth to (..., H', W') (pixel centres aligned)."""
    depth_m = np.asarray(depth_m)
    h, w = depth_m.shape[-2:]
    rows = np.minimum(((np.arange(size[0]) + 0.5) * h / size[0]).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(size[1]) + 0.5) * w / size[1]).astype(np.int64), w - 1)
    return depth_m[..., rows[:, None], cols[None, :]]


def _resampled(arch: Arch, depth_m, scale: float) -> tuple[np.ndarray, tuple[int, int], tuple[float, float]]:
    """(resampled depth, its (H', W'), the factors (s_row, s_col) = (H' / H, W' / W)), checked."""
    s = float(scale)
    if not (math.isfinite(s) and MIN_SCALE <= s <= MAX_SCALE):
        raise GGError(f"scale must be a finite number in [{MIN_SCALE}, {MAX_SCALE}], got {scale}")
    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim not in (2, 3) or 0 in depth_m.shape:
        raise GGError(f"depth must be a non-empty (H, W) or (B, H, W) array, got shape {depth_m.shape}")
    h, w = depth_m.shape[-2:]
    size = resample_size(h, w, s, stride_multiple(arch))
    return resample_depth(depth_m, size), size, (size[0] / h, size[1] / w)


def predict_maps_scaled(arch: Arch, params: Params, depth_m, *, scale: float,
                        **maps_kw) -> tuple[SmoothedMaps, tuple[float, float]]:
    """`gg.nets.predict_maps` on depth resampled by `scale`.

    Returns:
      (maps, (s_row, s_col)): the `SmoothedMaps` of the resampled image, in its pixels, and the
      exact factors; the input's pixel (row, col) is the maps' ((row + 0.5)·s_row − 0.5,
      (col + 0.5)·s_col − 0.5), and a width in the maps' pixels is one of width / s in the input's.
    """
    from gg.nets.postprocess import predict_maps  # pylint: disable=import-outside-toplevel

    resampled, _, factors = _resampled(arch, depth_m, scale)
    return predict_maps(arch, params, resampled, **maps_kw), factors


def predict_grasp_scaled(arch: Arch, params: Params, depth_m, *, scale: float, **predict_kw) -> PixelGrasps:
    """`gg.nets.predict_grasp` on depth resampled by `scale`, grasps in the input's pixels.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (H, W) or (B, H, W) float depth, metres (holes: NaN, inf or <= 0).
      scale: resampling factor in [0.1, 4] (< 1 shrinks the image: objects appear smaller).
      predict_kw: passed to `predict_grasp` (k, threshold, sigmas, min_distance...), in pixels
        of the resampled image.

    Returns:
      `PixelGrasps` as `predict_grasp`'s, with row / col (int32, nearest pixel) and width_px in the
      input image's pixels. Invalid slots are kept as they are.
    """
    from gg.nets.postprocess import predict_grasp  # pylint: disable=import-outside-toplevel

    resampled, _, factors = _resampled(arch, depth_m, scale)
    return grasps_to_input(predict_grasp(arch, params, resampled, **predict_kw), factors, np.shape(depth_m)[-2:])


def grasps_to_input(g: PixelGrasps, factors: tuple[float, float], hw: tuple[int, int]) -> PixelGrasps:
    """PixelGrasps in the pixels of an image resampled by `factors` = (s_row, s_col) -> grasps in the
    (H, W) = `hw` input's pixels: row = (row' + 0.5) / s_row - 0.5 rounded to the nearest pixel and
    clipped to the image (the same for col), width_px = width' / mean(s); angles, quality and
    valid are kept (s_row ≈ s_col)."""
    (s_row, s_col), (h, w) = factors, hw
    row = np.clip(np.rint((np.asarray(g.row) + 0.5) / s_row - 0.5), 0, h - 1).astype(np.int32)
    col = np.clip(np.rint((np.asarray(g.col) + 0.5) / s_col - 0.5), 0, w - 1).astype(np.int32)
    width = np.asarray(g.width_px) / (0.5 * (s_row + s_col))
    return PixelGrasps(row=row, col=col, angle=np.asarray(g.angle), width_px=width.astype(np.float32),
                  quality=np.asarray(g.quality), valid=np.asarray(g.valid))
