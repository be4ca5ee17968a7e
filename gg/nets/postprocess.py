"""From a depth image to grasps: preprocessing, the network, smoothing and peak picking.

The pipeline of the original GG-CNN (docs/original_code.md §2–3, PyTorch master
`models/common.py:post_process_output` and `skimage.feature.peak_local_max`), in JAX so
that one `jax.jit` covers it end to end and `jax.vmap` batches it:

1. `preprocess_depth`: fill holes (NaN / inf / ≤ 0), subtract the mean, clip to [-1, 1].
2. The network, `gg.nets.apply` (strided transposed convs run as sub-pixel convs).
3. `smooth_maps`: quality σ=2, angle = ½·atan2(sin 2θ, cos 2θ) then σ=2, width×150 px σ=1,
   with `skimage.filters.gaussian`'s defaults (truncate 4, mode 'nearest').
4. `peak_local_max`: the top-k local maxima with skimage's exact semantics.

Public entry points, jitted once: `predict_grasp`, `predict_maps`, `find_grasps`.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from gg.checks import (as_array, as_float, as_int, check_float_dtype, check_image_size, is_traced, raise_for_report,
                       value_report)
from gg.image import (FILL_SMOOTH_ITERATIONS, PAD_MODE, Mode, atan2, fill_holes, gaussian_filter, invalid_mask,
                      max_filter)
from gg.nets.arch import Arch, apply, init
from gg.nets.ensemble import check_network, forward as network_forward
from gg.types import GGError, GraspMaps, PixelGrasps, Params

WIDTH_SCALE_PX = 150.0  # the width head regresses width_px / 150 (docs/original_code.md §2.1)
MAX_SIGMA_PX = 50.0  # Gaussian σ cap: the kernel's radius is 4σ and its trace grows with it
MAX_K = 1000  # peaks per image: each costs one pass over the image


class Preprocessed(NamedTuple):
    """Network input of one image.

    net_input: (H, W) float32, metres, holes filled, mean-subtracted, clipped to [-1, 1].
    ok: () bool, False when the image had no valid pixel (then net_input is all zeros).
    """

    net_input: jax.Array
    ok: jax.Array


class SmoothedMaps(NamedTuple):
    """Post-processed network maps, each (..., H, W) float32 (NaN where the image was invalid).

    quality: smoothed grasp quality.
    angle: smoothed grasp angle, radians, image frame (see `gg.types.PixelGrasps`).
    width_px: smoothed gripper opening, pixels.
    """

    quality: jax.Array
    angle: jax.Array
    width_px: jax.Array


class Peaks(NamedTuple):
    """Top-k local maxima of one image, each (k,); slots past the last peak have valid=False."""

    row: jax.Array
    col: jax.Array
    value: jax.Array
    valid: jax.Array


# --------------------------------------------------------------------------- preprocessing

def _normalise(d: jax.Array, hole: jax.Array) -> Preprocessed:
    ok = ~jnp.all(hole)
    return Preprocessed(jnp.where(ok, jnp.clip(d - jnp.mean(d), -1.0, 1.0), 0.0), ok)


def preprocess_depth(depth_m: jax.Array, *, smooth_iterations: int = FILL_SMOOTH_ITERATIONS) -> Preprocessed:
    """Depth image in metres -> network input, as the original: clip(d - mean(d), -1, 1).

    Holes (NaN, inf, ≤ 0) are filled first with `fill_holes` (skipped by a `lax.cond` when
    there are none); the mean is taken over the filled image. Without holes this equals
    the reference `net_input` of `ggcnn_rss_reference.npz` to float32 rounding.

    Args:
      depth_m: (H, W) float, metres, camera z-depth (or range, as Cornell).
      smooth_iterations: see `fill_holes`.

    Returns:
      Preprocessed(net_input (H, W) float32, ok () bool).
    """
    d = depth_m.astype(jnp.float32)
    hole = invalid_mask(d)
    d = lax.cond(jnp.any(hole), lambda d: fill_holes(d, hole, smooth_iterations=smooth_iterations),
                 lambda d: d, d)
    return _normalise(d, hole)


def _preprocess_batch(depth_m: jax.Array) -> Preprocessed:
    # One cond for the whole batch: under vmap a per-image cond would run the fill always.
    d = depth_m.astype(jnp.float32)
    hole = invalid_mask(d)
    d = lax.cond(jnp.any(hole), lambda d: jax.vmap(fill_holes)(d, hole), lambda d: d, d)
    return jax.vmap(_normalise)(d, hole)


# --------------------------------------------------------------------------- smoothing

def smooth_maps(maps: GraspMaps, *, sigma_quality: float = 2.0, sigma_angle: float = 2.0,
                sigma_width: float = 1.0, mode: Mode = "nearest") -> SmoothedMaps:
    """Raw network maps of one image -> smoothed quality, angle and width in pixels.

    As PyTorch GG-CNN `post_process_output`: angle = ½·atan2(sin 2θ, cos 2θ) is smoothed
    after the atan2 (no wrap handling, as the original), width = 150·width head.

    Args:
      maps: GraspMaps with each field (H, W).

    Returns:
      SmoothedMaps with each field (H, W) float32.
    """
    angle = 0.5 * atan2(maps.sin2, maps.cos2)
    return SmoothedMaps(gaussian_filter(maps.quality, sigma_quality, mode=mode),
                        gaussian_filter(angle, sigma_angle, mode=mode),
                        gaussian_filter(maps.width * WIDTH_SCALE_PX, sigma_width, mode=mode))


# --------------------------------------------------------------------------- peaks

def peak_local_max(img: jax.Array, *, k: int = 1, min_distance: int = 20, threshold: float = 0.2,
                   border: int | None = None) -> Peaks:
    """`skimage.feature.peak_local_max(img, min_distance, threshold_abs=threshold,
    exclude_border=border or True, num_peaks=k)` (scikit-image 0.26) with fixed shapes.

    skimage's semantics, reproduced exactly: a candidate is a pixel equal to the max over
    its (2·min_distance+1)² window (clipped at the border) and strictly above `threshold`;
    no candidate if every pixel equals its window max (a flat image); candidates in the
    first/last `border` rows and columns are dropped (border=None means min_distance).
    Candidates are visited by descending value, ties in row-major order, and a candidate
    within Chebyshev distance < min_distance of an accepted peak is rejected (this only
    happens between equal values: a plateau yields one peak). Here each of the k steps
    takes the argmax of the remaining candidates (first index on ties, as skimage's
    stable sort) and masks its neighbourhood, which is the same greedy order.

    Args:
      img: (H, W) float32.
      k: number of peaks (static).
      min_distance, border: pixels (static).
      threshold: absolute threshold.

    Returns:
      Peaks with fields (k,): row, col int32; value float32; valid bool. Invalid slots
      hold row = col = 0 and value = 0.
    """
    h, w = img.shape
    border = min_distance if border is None else border
    if min_distance < 0 or border < 0 or k < 1:
        raise GGError(f"need min_distance >= 0, border >= 0, k >= 1; got {min_distance}, {border}, {k}")
    if min_distance == 0:
        cand = img > threshold
    else:
        cand = img == max_filter(img, min_distance)
        cand = cand & ~jnp.all(cand) & (img > threshold)
    rows = jnp.arange(h)[:, None]
    cols = jnp.arange(w)[None, :]
    if border:
        inside = (rows >= border) & (rows < h - border) & (cols >= border) & (cols < w - border)
        cand = cand & inside
    vals = jnp.where(cand, img, -jnp.inf)

    index = jnp.arange(h * w, dtype=jnp.int32)

    def step(vals, _):
        # argmax (first index on ties) as a max and a min: two vectorised reductions (XLA's CPU
        # argmax is a scalar loop); vals holds no NaN (candidates are above the threshold)
        v = jnp.max(vals)
        i = jnp.min(jnp.where(vals.ravel() == v, index, h * w))
        r, c = i // w, i % w
        ok = v > -jnp.inf
        near = (jnp.abs(rows - r) < min_distance) & (jnp.abs(cols - c) < min_distance)
        near = near | ((rows == r) & (cols == c))
        vals = jnp.where(near, -jnp.inf, vals)
        zero = jnp.zeros((), jnp.int32)
        return vals, Peaks(jnp.where(ok, r, zero).astype(jnp.int32), jnp.where(ok, c, zero).astype(jnp.int32),
                           jnp.where(ok, v, 0.0), ok)

    if k == 1:
        return jax.tree.map(lambda a: a[None], step(vals, None)[1])
    return lax.scan(step, vals, None, length=k)[1]


def grasps_from_maps(maps: SmoothedMaps, *, k: int = 1, min_distance: int = 20, threshold: float = 0.2,
                     border: int | None = None) -> PixelGrasps:
    """Top-k grasps of one image's smoothed maps (fields (H, W)) -> PixelGrasps with fields (k,).

    The angle is wrapped to [-π/2, π/2) (θ and θ ± π are the same grasp).
    """
    pk = peak_local_max(maps.quality, k=k, min_distance=min_distance, threshold=threshold, border=border)
    angle = maps.angle[pk.row, pk.col]
    angle = jnp.where(angle >= jnp.pi / 2, angle - jnp.pi, angle)
    return PixelGrasps(pk.row, pk.col, jnp.where(pk.valid, angle, 0.0),
                  jnp.where(pk.valid, maps.width_px[pk.row, pk.col], 0.0), pk.value, pk.valid)


# --------------------------------------------------------------------------- entry points

# Images per step of the CPU scan in `_per_chunk`: XLA's CPU convolutions cost more per image as the
# batch grows (a batch's activations outgrow the caches), so on the CPU predict_grasp runs a batch
# image by image (each image then gives its one-image grasps bit for bit).
CPU_CHUNK = 1


def _per_chunk(fn, *xs: jax.Array):
    # fn over the leading axis of xs, on the CPU in a scan over chunks of CPU_CHUNK rows (each a batch
    # of its own, as a call with that many images), elsewhere on the whole batch at once.
    n, c = xs[0].shape[0], CPU_CHUNK

    def chunked(*xs):
        if n <= c:
            return fn(*xs)
        m = n - n % c
        out = lax.map(lambda a: fn(*a), tuple(x[:m].reshape(m // c, c, *x.shape[1:]) for x in xs))
        out = jax.tree.map(lambda a: a.reshape(m, *a.shape[2:]), out)
        if m == n:
            return out
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), out, fn(*(x[m:] for x in xs)))

    return lax.platform_dependent(*xs, cpu=chunked, default=fn)


def _smoothed(arch: Arch, params: Params, pre: Preprocessed, sigmas: tuple[float, float, float], mode: Mode,
              tta: bool) -> SmoothedMaps:
    raw = network_forward(arch, params, pre.net_input[..., None], tta=tta)
    sm = jax.vmap(functools.partial(smooth_maps, sigma_quality=sigmas[0], sigma_angle=sigmas[1],
                                    sigma_width=sigmas[2], mode=mode))(raw)
    nan = jnp.where(pre.ok[:, None, None], 0.0, jnp.nan)
    return SmoothedMaps(*(m + nan for m in sm))


def _maps_batch(arch: Arch, params: Params, depth_m: jax.Array, sigmas: tuple[float, float, float],
                mode: Mode, tta: bool) -> tuple[SmoothedMaps, jax.Array]:
    pre = _preprocess_batch(depth_m)
    return _smoothed(arch, params, pre, sigmas, mode, tta), pre.ok


def _unbatch(tree, batched: bool):
    return tree if batched else jax.tree.map(lambda a: a[0], tree)


# Batch and unbatch inside jit: eager indexing outside would cost a dispatch per field.
@functools.partial(jax.jit, static_argnames=("arch", "batched", "k", "sigmas", "mode", "min_distance",
                                             "threshold", "border", "tta"))
def _predict_grasp_jit(arch, params, depth_m, *, batched, k, sigmas, mode, min_distance, threshold, border, tta):
    """(grasps, per-image "has a valid pixel", the inputs' `gg.checks.value_report`): the report
    rides along so that one call checks and predicts with one dispatch and one host transfer."""
    d = depth_m if batched else depth_m[None]
    pre = _preprocess_batch(d)  # whole batch: one hole-filling cond
    peaks = jax.vmap(functools.partial(grasps_from_maps, k=k, min_distance=min_distance, threshold=threshold,
                                       border=border))
    g = _per_chunk(lambda x, ok: peaks(_smoothed(arch, params, Preprocessed(x, ok), sigmas, mode, tta)),
                   pre.net_input, pre.ok)
    return _unbatch(g, batched), pre.ok, value_report(params, d)


@functools.partial(jax.jit, static_argnames=("arch", "batched", "sigmas", "mode", "tta"))
def _predict_maps_jit(arch, params, depth_m, *, batched, sigmas, mode, tta):
    d = depth_m if batched else depth_m[None]
    sm, ok = _maps_batch(arch, params, d, sigmas, mode, tta)
    return _unbatch(sm, batched), ok, value_report(params, d)


def _check_report(params, x, ok, report, *, batched: bool, check_depth: bool) -> None:
    """The checks of `gg.checks.check_values` and `_raise_if_empty` on a jitted call's outputs
    (one host transfer); nothing to check when the inputs are traced."""
    if is_traced(params, x):
        return
    ok, (finite, counts) = jax.device_get((ok, report))
    raise_for_report(finite, counts, batched=batched, check_depth=check_depth)
    _raise_if_empty(ok, batched)


@functools.partial(jax.jit, static_argnames=("batched", "k", "min_distance", "threshold", "border"))
def _find_grasps_jit(maps, *, batched, k, min_distance, threshold, border):
    maps = SmoothedMaps(*(jnp.asarray(m, jnp.float32) if batched else jnp.asarray(m, jnp.float32)[None]
                          for m in maps))
    g = jax.vmap(functools.partial(grasps_from_maps, k=k, min_distance=min_distance, threshold=threshold,
                                   border=border))(maps)
    return _unbatch(g, batched)


@functools.lru_cache(maxsize=64)
def _out_hw(arch: Arch, h: int, w: int) -> tuple[int, int]:
    p = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    return tuple(jax.eval_shape(lambda p, x: apply(arch, p, x), p,
                                jax.ShapeDtypeStruct((1, h, w, 1), jnp.float32)).quality.shape[1:])


def _check_inputs(arch: Arch, params: Params, depth_m) -> tuple[jax.Array, bool]:
    """Validate arch, params and depth (dtype, rank, size caps, strides); return (depth, batched)."""
    check_network(arch, params)  # arch, structure, each layer's shapes and dtype (one network or an ensemble)
    depth_m = as_array("depth", depth_m)
    check_float_dtype("depth", depth_m)
    if depth_m.ndim not in (2, 3):
        raise GGError(f"depth must be (H, W) or (B, H, W), got shape {tuple(depth_m.shape)}")
    if 0 in depth_m.shape:
        raise GGError(f"depth image is empty: shape {tuple(depth_m.shape)}")
    check_image_size(tuple(depth_m.shape))
    h, w = depth_m.shape[-2:]
    if _out_hw(arch, h, w) != (h, w):
        raise GGError(f"a {h}x{w} depth image gives {_out_hw(arch, h, w)} maps with {arch.name or 'this arch'}; "
                      "use a size the network's strides divide (e.g. 300x300)")
    return depth_m, depth_m.ndim == 3


def _check_sigmas(sigma_quality, sigma_angle, sigma_width, mode) -> tuple[float, float, float]:
    """Finite σ in [0, MAX_SIGMA_PX] pixels and a known border mode."""
    if not isinstance(mode, str) or mode not in PAD_MODE:
        raise GGError(f"unknown border mode {mode!r}; use one of {', '.join(PAD_MODE)}")
    return tuple(as_float(f"{name} (Gaussian sigma, pixels)", v, lo=0.0, hi=MAX_SIGMA_PX)
                 for name, v in (("sigma_quality", sigma_quality), ("sigma_angle", sigma_angle),
                                 ("sigma_width", sigma_width)))


def _check_peaks(k, min_distance, threshold, border, hw: tuple[int, int]) -> dict:
    """The static peak settings, validated: k in [1, MAX_K], distances >= 0, a finite threshold.

    Distances beyond the image's longer side are clamped to it, which changes no result (the
    window already covers the image, the border already every pixel) and bounds the padding.
    """
    side = max(int(hw[0]), int(hw[1]))
    clamp = lambda name, v: min(as_int(name, v, lo=0), side)
    return dict(k=as_int("k", k, lo=1, hi=MAX_K), min_distance=clamp("min_distance", min_distance),
                threshold=as_float("threshold", threshold),
                border=None if border is None else clamp("border", border))


def _check_tta(tta) -> bool:
    if not isinstance(tta, (bool, np.bool_)):
        raise GGError(f"tta must be True or False, got {tta!r}")
    return bool(tta)


def _raise_if_empty(ok: jax.Array, batched: bool) -> None:
    if not batched and not np.asarray(ok)[0]:
        raise GGError("depth image has no valid pixel (all NaN, inf or <= 0)")


# Concurrent calls a CPU batch of at least CPU_SPLIT_MIN_BATCH images is split into (`_split_batch`):
# each call runs its images one by one, and two calls keep both cores of a small machine busy between
# the network's multi-threaded matmuls (two single images at once contend for them instead).
CPU_PARALLEL_CALLS = 2
CPU_SPLIT_MIN_BATCH = 4


@functools.lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(CPU_PARALLEL_CALLS, thread_name_prefix="gg-predict")


def _split_batch(call, params: Params, x: jax.Array, batched: bool):
    """call(x) -> (out, ok, (finite, counts)), on a CPU batch as CPU_PARALLEL_CALLS concurrent calls
    on equal parts (the last padded with copies of its last image), joined. predict_grasp's results
    are the same bit for bit (each image is computed on its own, `_per_chunk`); predict_maps runs the
    network on each part as a batch, so its maps agree to float32 rounding (XLA may sum a convolution
    in another order for another batch size). One call elsewhere, for fewer than CPU_SPLIT_MIN_BATCH
    images, or when traced."""
    n = x.shape[0] if batched else 1
    parts = min(CPU_PARALLEL_CALLS, n) if n >= CPU_SPLIT_MIN_BATCH else 1
    if parts < 2 or is_traced(params, x) or {d.platform for d in x.devices()} != {"cpu"}:
        return call(x)
    size = -(-n // parts)
    x = jnp.concatenate([x, jnp.repeat(x[-1:], parts * size - n, axis=0)]) if parts * size > n else x
    outs = list(_pool().map(lambda i: call(x[i * size:(i + 1) * size]), range(parts)))
    join = lambda *a: jnp.concatenate(a)[:n]
    out, ok = (jax.tree.map(join, *(o[j] for o in outs)) for j in (0, 1))
    finite = functools.reduce(jnp.logical_and, [o[2][0] for o in outs])
    return out, ok, (finite, join(*(o[2][1] for o in outs)))


def predict_grasp(arch: Arch, params: Params, depth_m, *, k: int = 1, sigma_quality: float = 2.0,
                  sigma_angle: float = 2.0, sigma_width: float = 1.0, min_distance: int = 20,
                  threshold: float = 0.2, border: int | None = None, mode: Mode = "nearest",
                  check_depth: bool = True, tta: bool = False) -> PixelGrasps:
    """Top-k planar grasps from depth images, as the original GG-CNN pipeline (jitted once).

    preprocess_depth -> network -> smooth_maps -> peak_local_max (see the module docstring).
    Calls with the same shapes and settings reuse one compilation.

    Args:
      arch: the architecture (hashable; static).
      params: its param pytree, or an ensemble's (`gg.nets.ensemble.stack`: the members' mean
        maps); every value must be finite.
      depth_m: (H, W) or (B, H, W) float, metres; NaN / inf / ≤ 0 pixels are holes. Each side at
        most `gg.checks.MAX_SIDE_PX`, each image at most `MAX_IMAGE_PIXELS`, the batch at most
        `MAX_BATCH_PIXELS`.
      k: number of grasps per image, in [1, MAX_K].
      sigma_quality, sigma_angle, sigma_width: Gaussian σ in pixels, finite, in [0, MAX_SIGMA_PX]
        (0 disables).
      min_distance: peak separation and (unless `border` is given) border exclusion, pixels, >= 0.
      threshold: quality threshold (strict), as skimage's threshold_abs; any finite value.
      border: border exclusion in pixels, >= 0; None means min_distance (skimage
        exclude_border=True).
      mode: border mode of the Gaussian ('nearest' as skimage.filters.gaussian).
      check_depth: refuse an image whose median valid depth is above 20 m (millimetres read as
        metres) or below 0.05 m (`gg.checks`); False skips this test for scenes that really are
        that far or close.
      tta: average the network's maps over the eight flips and quarter turns of the input
        (`gg.nets.tta.dihedral_mean`) before smoothing; eight network passes.

    Returns:
      PixelGrasps with fields (k,) for one image or (B, k) for a batch; valid=False marks slots
      past the last peak, and every slot of an image without valid pixels.

    Raises:
      GGError: bad dtype/shape/size, params that do not fit arch or hold NaN / inf, settings
        out of range or not finite, implausible depth units (unless check_depth=False), or a
        single image without any valid pixel.
    """
    x, batched = _check_inputs(arch, params, depth_m)
    sigmas = _check_sigmas(sigma_quality, sigma_angle, sigma_width, mode)
    peaks = _check_peaks(k, min_distance, threshold, border, x.shape[-2:])
    x = jnp.asarray(x)
    tta = _check_tta(tta)
    g, ok, report = _split_batch(lambda x: _predict_grasp_jit(arch, params, x, batched=batched, sigmas=sigmas,
                                                              mode=mode, tta=tta, **peaks), params, x, batched)
    _check_report(params, x, ok, report, batched=batched, check_depth=bool(check_depth))
    return g


def predict_maps(arch: Arch, params: Params, depth_m, *, sigma_quality: float = 2.0, sigma_angle: float = 2.0,
                 sigma_width: float = 1.0, mode: Mode = "nearest", check_depth: bool = True,
                 tta: bool = False) -> SmoothedMaps:
    """The smoothed quality / angle / width maps that `predict_grasp` picks peaks from (jitted once).

    Args: as `predict_grasp`.

    Returns:
      SmoothedMaps with fields (H, W) or (B, H, W); all NaN for an image without valid pixels.
      `find_grasps` turns them into the same PixelGrasps as `predict_grasp`.

    Raises:
      GGError: as `predict_grasp`.
    """
    x, batched = _check_inputs(arch, params, depth_m)
    sigmas = _check_sigmas(sigma_quality, sigma_angle, sigma_width, mode)
    x = jnp.asarray(x)
    tta = _check_tta(tta)
    sm, ok, report = _split_batch(lambda x: _predict_maps_jit(arch, params, x, batched=batched, sigmas=sigmas,
                                                              mode=mode, tta=tta), params, x, batched)
    _check_report(params, x, ok, report, batched=batched, check_depth=bool(check_depth))
    return sm


def _check_maps(maps) -> SmoothedMaps:
    """`maps` as a SmoothedMaps of numeric arrays sharing one (H, W) or (B, H, W) shape within the size caps."""
    if not isinstance(maps, SmoothedMaps):
        raise GGError(f"maps must be the SmoothedMaps that predict_maps returns, got {type(maps).__name__}; "
                      "wrap arrays as gg.nets.postprocess.SmoothedMaps(quality, angle, width_px)")
    fields = SmoothedMaps(*(as_array(f"maps.{n}", m) for n, m in zip(SmoothedMaps._fields, maps)))
    for name, m in zip(SmoothedMaps._fields, fields):
        if m.dtype == bool or not (jnp.issubdtype(m.dtype, jnp.floating) or jnp.issubdtype(m.dtype, jnp.integer)):
            raise GGError(f"maps.{name} must be a real numeric array, got dtype {m.dtype}")
    q = fields.quality
    if q.ndim not in (2, 3) or 0 in q.shape or any(m.shape != q.shape for m in fields):
        raise GGError(f"maps must share one non-empty (H, W) or (B, H, W) shape, got "
                      f"{[tuple(m.shape) for m in fields]}")
    check_image_size(tuple(q.shape))
    return fields


def find_grasps(maps: SmoothedMaps, *, k: int = 1, min_distance: int = 20, threshold: float = 0.2,
                border: int | None = None) -> PixelGrasps:
    """Top-k grasps from smoothed maps with fields (H, W) or (B, H, W) (jitted once).

    Args:
      maps: the SmoothedMaps of `predict_maps` (NaN maps, from images without valid pixels,
        give no grasp).
      k, min_distance, threshold, border: as `predict_grasp`.

    Returns:
      PixelGrasps with fields (k,) or (B, k).

    Raises:
      GGError: maps that are not SmoothedMaps of one shape of real numbers, or settings out of
        range or not finite.
    """
    maps = _check_maps(maps)
    peaks = _check_peaks(k, min_distance, threshold, border, maps.quality.shape[-2:])
    return _find_grasps_jit(maps, batched=maps.quality.ndim == 3, **peaks)
