"""Input checks shared by the public entry points.

Every check raises `gg.types.GGError` with a message that names the problem and the fix, so no
numpy / JAX error (or a silent wrong answer) reaches the caller of `predict_grasp`,
`predict_maps`, `find_grasps` or the orthographic pipeline. Value checks (NaN params, depth
plausibility) need concrete arrays: under an outer `jax.jit` they are skipped.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gg.types import GGError

MAX_SIDE_PX = 4096  # longest image side accepted
MAX_IMAGE_PIXELS = 16 * 2 ** 20  # pixels of one image (16 Mpixel)
MAX_BATCH_PIXELS = 2 ** 27  # pixels of one call's whole batch
MIN_PLAUSIBLE_DEPTH_M = 0.05  # a median valid depth below this is not metres of a real scene
MAX_PLAUSIBLE_DEPTH_M = 20.0  # a median valid depth above this is almost surely millimetres
MIN_FOV_DEG, MAX_FOV_DEG = 1.0, 170.0  # a pinhole camera's field of view, each axis
MAX_PIXEL_ASPECT = 2.0  # fx / fy (or fy / fx): depth cameras' pixels are square to a few percent


def _scalar(value: Any) -> Any:
    """A 0-d numpy / JAX array of real numbers as its Python scalar; anything else unchanged."""
    dtype, shape = getattr(value, "dtype", None), getattr(value, "shape", None)
    if dtype is None or shape != () or _is_tracer(value):
        return value
    try:
        real = (dtype != bool  # noqa: E721 (a dtype, compared by value with bool's)
                and (jnp.issubdtype(dtype, jnp.integer) or jnp.issubdtype(dtype, jnp.floating)))
    except TypeError:
        real = False
    return np.asarray(value).item() if real else value


def as_int(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """`value` as a Python int in [lo, hi]; integral floats and 0-d arrays are accepted, bools and
    strings are not.

    Raises:
      GGError: not an integer, or out of range.
    """
    value = _scalar(value)
    ok = isinstance(value, numbers.Integral) or (isinstance(value, numbers.Real) and float(value).is_integer())
    if isinstance(value, bool) or not ok:
        raise GGError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise GGError(f"{name} must be in [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}], "
                      f"got {v}")
    return v


def as_float(name: str, value: Any, *, lo: float | None = None, hi: float | None = None) -> float:
    """`value` as a finite Python float in [lo, hi] (0-d arrays are accepted).

    Raises:
      GGError: not a real number, NaN / inf, or out of range.
    """
    value = _scalar(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise GGError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise GGError(f"{name} must be finite, got {v}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise GGError(f"{name} must be in [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}], "
                      f"got {v}")
    return v


def as_array(name: str, x: Any):
    """`x` itself if it has a shape and dtype (numpy / JAX arrays), else `np.asarray(x)`.

    Raises:
      GGError: a ragged nested list or anything numpy cannot make a rectangular array of.
    """
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return x
    try:
        return np.asarray(x)
    except (ValueError, TypeError) as e:
        raise GGError(f"{name} must be a rectangular numeric array (numpy or JAX), got {type(x).__name__} "
                      f"that numpy cannot convert ({' '.join(str(e).split('.')[0].split())})") from None


def check_float_dtype(name: str, x) -> None:
    """Raise GGError unless `x` has a real floating dtype (depth in metres is never an integer image)."""
    try:
        floating = jnp.issubdtype(x.dtype, jnp.floating)
    except TypeError:
        floating = False
    if not floating:
        raise GGError(f"{name} must be a float array in metres, got dtype {x.dtype} "
                      "(convert it, dividing millimetre images by 1000)")


def check_image_size(shape: tuple[int, ...]) -> None:
    """Raise GGError when an image or a batch of them exceeds the size caps.

    Caps: each side <= MAX_SIDE_PX, H·W <= MAX_IMAGE_PIXELS, and the whole batch <= MAX_BATCH_PIXELS.
    """
    h, w = int(shape[-2]), int(shape[-1])
    if max(h, w) > MAX_SIDE_PX or h * w > MAX_IMAGE_PIXELS:
        raise GGError(f"depth image of {h}x{w} pixels exceeds the cap of {MAX_SIDE_PX} pixels a side and "
                      f"{MAX_IMAGE_PIXELS // 2 ** 20} Mpixel; crop or resize it (e.g. to the region of interest, "
                      "or 300x300 for GG-CNN) before the call")
    total = math.prod(int(s) for s in shape)
    if total > MAX_BATCH_PIXELS:
        raise GGError(f"a batch of {shape[0]} images of {h}x{w} pixels exceeds the cap of {MAX_BATCH_PIXELS} "
                      f"pixels per call; split it into calls of at most {max(1, MAX_BATCH_PIXELS // (h * w))} images")


def check_key(key: Any) -> Any:
    """Return `key` if it is one JAX PRNG key (`jax.random.key(seed)`, or a legacy uint32 (2,) key).

    Raises:
      GGError: anything else (an int seed, None, a batch of keys, a float array).
    """
    dtype, shape = getattr(key, "dtype", None), getattr(key, "shape", None)
    if dtype is not None and shape is not None:
        if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key) and tuple(shape) == ():
            return key
        if dtype == np.uint32 and tuple(shape) == (2,):
            return key
    raise GGError(f"key must be one JAX PRNG key, e.g. jax.random.key(0); got {type(key).__name__}"
                  + (f" of dtype {dtype} and shape {tuple(shape)}" if dtype is not None and shape is not None else "")
                  + " (pass jax.random.key(seed) instead of a seed)")


def _is_tracer(x: Any) -> bool:
    return isinstance(x, jax.core.Tracer)


@jax.jit
def value_report(params, depth):
    """(params all finite, per-image (valid, beyond max, below min) pixel counts) of (B, H, W) depth.

    Traceable: a caller's jit inlines it (see `raise_for_report`)."""
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(l)) for l in jax.tree_util.tree_leaves(params)]
                               or [jnp.bool_(True)]))
    d = depth.astype(jnp.float32)
    valid = jnp.isfinite(d) & (d > 0)
    count = lambda m: jnp.sum(m, axis=(1, 2), dtype=jnp.int32)
    counts = jnp.stack([count(valid), count(valid & (d > MAX_PLAUSIBLE_DEPTH_M)),
                        count(valid & (d < MIN_PLAUSIBLE_DEPTH_M))], axis=1)
    return finite, counts


def _depth_message(i: int | None, counts: np.ndarray) -> str | None:
    n, far, near = (int(c) for c in counts)
    which = "depth image" if i is None else f"depth image {i} of the batch"
    if n and 2 * far > n:
        return (f"{which}: the median valid depth is above {MAX_PLAUSIBLE_DEPTH_M:g} m, almost surely millimetres "
                "read as metres; divide by 1000, or pass check_depth=False if the scene really is that far")
    if n and 2 * near > n:
        return (f"{which}: the median valid depth is below {MIN_PLAUSIBLE_DEPTH_M:g} m, not metres of a real scene "
                "(a wrong scale, e.g. metres divided by 1000 once more?); fix the units, or pass check_depth=False "
                "if the scene really is that close")
    return None


def check_values(params: Any, depth, *, batched: bool, check_depth: bool = True) -> None:
    """Raise GGError for non-finite params or (when `check_depth`) implausible depth units.

    One small jitted reduction and one host transfer of a few counts per call. Depth is
    implausible when more than half of an image's valid pixels (finite, > 0) lie beyond
    MAX_PLAUSIBLE_DEPTH_M or below MIN_PLAUSIBLE_DEPTH_M, i.e. its median valid depth does;
    images without a valid pixel are left to the caller. Skipped for traced inputs.

    Args:
      params: the network's param pytree.
      depth: (H, W) or (B, H, W) float depth, metres (`batched` says which).
      check_depth: False skips the depth plausibility test (params are always checked).
    """
    if is_traced(params, depth):
        return
    finite, counts = jax.device_get(value_report(params, depth if batched else depth[None]))
    raise_for_report(finite, counts, batched=batched, check_depth=check_depth)


def is_traced(params: Any, depth) -> bool:
    """Whether the inputs are being traced (under the caller's jit/vmap): their values are unknown."""
    return _is_tracer(depth) or any(_is_tracer(l) for l in jax.tree_util.tree_leaves(params))


def raise_for_report(finite, counts, *, batched: bool, check_depth: bool = True) -> None:
    """`check_values`' verdict on a `value_report` already on the host: a GGError for non-finite
    params or (when `check_depth`) implausible depth units, nothing otherwise. A jitted caller
    computes the report inside its own computation and fetches it with its result (one round trip)."""
    if not finite:
        raise GGError("params hold NaN or inf values (a diverged training run or a damaged file); "
                      "load other weights or retrain")
    if not check_depth:
        return
    for i, c in enumerate(counts):
        msg = _depth_message(i if batched else None, c)
        if msg:
            raise GGError(msg)


def check_pinhole(fx: float, fy: float, shape: tuple[int, ...], source: str = "intrinsics") -> None:
    """Raise GGError unless focal lengths fx, fy (pixels, finite and > 0 already) are those of a real
    camera for an image of `shape` (..., H, W): each axis' field of view 2·atan(side / 2f) in
    [MIN_FOV_DEG, MAX_FOV_DEG] and fx / fy within MAX_PIXEL_ASPECT. A focal length of 1e-30 px or
    one for another unit (millimetres, metres) would otherwise give finite but absurd poses."""
    h, w = int(shape[-2]), int(shape[-1])
    for name, f, side in (("fx", fx, w), ("fy", fy, h)):
        fov = math.degrees(2 * math.atan(side / (2 * f)))
        if not MIN_FOV_DEG <= fov <= MAX_FOV_DEG:
            lo = side / (2 * math.tan(math.radians(MAX_FOV_DEG / 2)))
            hi = side / (2 * math.tan(math.radians(MIN_FOV_DEG / 2)))
            raise GGError(f"{source}: focal length {name} = {f:g} pixels gives a {fov:.3g}° field of view over the "
                          f"image's {side} pixels; a camera's lies in [{MIN_FOV_DEG:g}°, {MAX_FOV_DEG:g}°] "
                          f"({name} in [{lo:.3g}, {hi:.4g}] pixels): give the focal length in pixels, for this "
                          "image's resolution")
    if max(fx / fy, fy / fx) > MAX_PIXEL_ASPECT:
        raise GGError(f"{source}: fx = {fx:g} and fy = {fy:g} pixels differ by more than {MAX_PIXEL_ASPECT:g}x "
                      "(depth cameras' pixels are square to a few percent); check that fx and fy are not swapped "
                      "with cx, cy or taken from another camera")
