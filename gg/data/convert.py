"""Convert Cornell and Jacquard folders into gg's HDF5 dataset format, at the networks' 300 × 300.

* Cornell (480 × 640): holes filled as `predict_grasp` fills them at inference (push-pull +
  Laplace smoothing, a diffusion like the original's OpenCV Navier–Stokes inpainting), then a
  `size` × `size` crop around the image centre. `crop="gt"` is the original's crop around the
  mean of the ground-truth corners (clamped to the image), which leaks the labels into the input
  (dougsm/ggcnn issue #21): use it only to reproduce old numbers.
* Jacquard (1024 × 1024): resized to `size` × `size` (bilinear with antialiasing), rectangles
  mapped with the same pixel-centre convention, p' = (p + 0.5) · size / 1024 - 0.5 (the original
  scales corners by size / 1024, 0.35 px off at the far border).

Both go through `DatasetWriter`, so an interrupted conversion resumes where it stopped.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from gg.data.cornell import CORNELL_SHAPE, DepthKind, cornell_prefixes, read_cornell_sample, read_cpos
from gg.data.h5 import DatasetWriter
from gg.data.jacquard import jacquard_prefixes, read_jacquard_grasps, read_jacquard_sample
from gg.image import fill_holes as _fill_holes
from gg.types import GGError

_CHUNK = 16  # images per DatasetWriter chunk

# Jitted once here, at the edge: called eagerly, its `fori_loop` body is a fresh closure per image,
# so each image compiled again. Compiles once per image shape.
_fill_holes_jit = jax.jit(_fill_holes)


def fill_holes(depth_m: np.ndarray) -> np.ndarray:
    """Replaces missing depth (NaN, inf or <= 0) the way `predict_grasp` does at inference.

    A NumPy-in, NumPy-out front of `gg.image.fill_holes` (push-pull fill + Laplace
    smoothing), so that stored training images and network inputs are filled alike. Compiled
    once per image shape.

    Args:
      depth_m: (H, W) float depth, metres.

    Returns:
      (H, W) float32 without holes.
    """
    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim != 2:
        raise GGError(f"depth image must be (H, W), got shape {depth_m.shape}")
    holes = ~np.isfinite(depth_m) | (depth_m <= 0)
    if holes.all():
        raise GGError("depth image has no valid pixel")
    if not holes.any():
        return depth_m
    return np.asarray(_fill_holes_jit(jnp.asarray(np.where(holes, 0.0, depth_m)), jnp.asarray(holes)))


def crop_cornell(depth_m: np.ndarray, rects: np.ndarray, *, size: int = 300,
                 crop: Literal["center", "gt"] = "center") -> tuple[np.ndarray, np.ndarray]:
    """A `size` × `size` crop of a Cornell image and its rectangles moved into the crop.

    Args:
      depth_m: (H, W) float depth, metres.
      rects: (R, 4, 2) float corners, [row, col] pixels.
      size: side of the crop.
      crop: "center" (image centre) or "gt" (the original: mean of all corners, truncated to int,
        clamped so the crop stays inside the image).

    Returns:
      (size, size) depth and (R, 4, 2) corners in crop pixels.
    """
    h, w = depth_m.shape
    if h < size or w < size:
        raise GGError(f"image {h}x{w} is smaller than the {size}x{size} crop")
    if crop == "center":
        top, left = (h - size) // 2, (w - size) // 2
    elif crop == "gt":
        if len(rects) == 0:
            raise GGError("crop='gt' needs at least one rectangle")
        c = rects.reshape(-1, 2).mean(0).astype(int)
        top = max(0, min(int(c[0]) - size // 2, h - size))
        left = max(0, min(int(c[1]) - size // 2, w - size))
    else:
        raise GGError(f"crop must be 'center' or 'gt', got {crop!r}")
    return depth_m[top:top + size, left:left + size], rects - np.array([top, left], np.float32)


def _pad(rects: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    out = np.zeros((r, 4, 2), np.float32)
    out[: len(rects)] = rects
    valid = np.zeros(r, bool)
    valid[: len(rects)] = True
    return out, valid


def _bar(prefixes: list, done: int, progress: bool, name: str):
    """The prefixes still to convert (an interrupted earlier run wrote the first `done`), counted on a
    `gg.progress.make_bar` bar: on stderr, drawn only when it is a terminal."""
    from gg.progress import make_bar  # pylint: disable=import-outside-toplevel

    with make_bar(enabled=progress, desc=f"convert {name}", unit="img", total=len(prefixes), initial=done) as bar:
        for prefix in prefixes[done:]:
            yield prefix
            bar.update(1)


class _Buffer:
    def __init__(self, writer: DatasetWriter):
        self.writer, self.items = writer, []

    def add(self, depth, rects, valid, id_, object_name):
        self.items.append((depth, rects, valid, id_, object_name))
        if len(self.items) >= _CHUNK:
            self.flush()

    def flush(self):
        if self.items:
            d, r, v, i, o = zip(*self.items)
            self.writer.append(np.stack(d), np.stack(r), np.stack(v), ids=i, object_names=o)
            self.items = []


def _convert(out_path, prefixes, n_rects, item, *, size: int, meta: dict, max_rects: int | None, progress: bool,
             name: str) -> Path:
    """The resumable conversion loop: `item(prefix) -> (sample, (size, size) depth, (R, 4, 2) rects)`
    for each prefix not yet written; `n_rects(prefix)` sizes R when `max_rects` is None."""
    if max_rects is None:
        max_rects = max(1, max(n_rects(p) for p in prefixes))
    writer = DatasetWriter(out_path, shape=(size, size), max_rects=max_rects, meta=meta)
    buf = _Buffer(writer)
    for prefix in _bar(prefixes, writer.n_written, progress, name):
        sample, d, r = item(prefix)
        if len(r) > max_rects:
            raise GGError(f"{sample.id}: {len(r)} rectangles exceed max_rects={max_rects}")
        buf.add(d, *_pad(r, max_rects), sample.id, getattr(sample, "object_name", ""))
    buf.flush()
    return writer.finalize()


def convert_cornell(folder: str | Path, out_path: str | Path, *, size: int = 300,
                    crop: Literal["center", "gt"] = "center", source: Literal["pcd", "tiff"] = "pcd",
                    depth: DepthKind = "z", max_rects: int | None = None, command: str = "",
                    progress: bool = False) -> Path:
    """Converts a Cornell folder into a gg dataset file (resumable).

    Args:
      folder: Cornell root (pcd*cpos.txt found recursively), read with `iter_cornell`.
      out_path: output `.h5` file.
      size: side of the square crop, pixels.
      crop: see `crop_cornell`.
      source, depth: see `gg.data.cornell.iter_cornell`.
      max_rects: R; default the largest count in the folder.
      command: the command line that ran this, for the provenance.
      progress: a progress bar on stderr, drawn only when stderr is a terminal (`gg.progress.make_bar`).

    Returns:
      `out_path`.
    """
    folder = Path(folder)
    prefixes = cornell_prefixes(folder)
    meta = {"source": f"cornell:{folder.resolve()}", "generator": "gg.data.convert_cornell",
            "command": command, "size": size, "crop": crop, "depth_source": source,
            "depth": "range" if source == "tiff" else depth, "hole_fill": "gg.nets.postprocess.fill_holes",
            "image_shape": list(CORNELL_SHAPE)}

    def item(prefix):
        sample = read_cornell_sample(folder, prefix, source=source, depth=depth)
        d, r = crop_cornell(fill_holes(sample.depth), sample.rects, size=size, crop=crop)
        return sample, d, r

    return _convert(out_path, prefixes, lambda p: len(read_cpos(f"{p}cpos.txt")), item, size=size, meta=meta,
                    max_rects=max_rects, progress=progress, name="cornell")


def resize_depth(depth_m: np.ndarray, size: int) -> np.ndarray:
    """Bilinear, antialiased resize of a depth image to `size` × `size` (pixel-centre aligned)."""
    return np.asarray(jax.image.resize(np.asarray(depth_m, np.float32), (size, size), "linear",
                                       antialias=True))


def convert_jacquard(folder: str | Path, out_path: str | Path, *, size: int = 300,
                     max_rects: int | None = None, command: str = "", progress: bool = False) -> Path:
    """Converts a Jacquard folder into a gg dataset file (resumable), resized to `size` × `size`.

    Args:
      folder: Jacquard root (*_grasps.txt found recursively), read with `iter_jacquard`.
      size: output side, pixels.
      out_path, max_rects, command, progress: as `convert_cornell`.

    Returns:
      `out_path`.
    """
    folder = Path(folder)
    prefixes = jacquard_prefixes(folder)
    meta = {"source": f"jacquard:{folder.resolve()}", "generator": "gg.data.convert_jacquard",
            "command": command, "size": size, "depth": "z", "resize": "linear-antialias"}

    def item(prefix):
        sample = read_jacquard_sample(folder, prefix)
        h, w = sample.depth.shape
        if h != w:
            raise GGError(f"{sample.id}: Jacquard depth must be square, got {h}x{w}")
        scale = size / h
        return sample, resize_depth(fill_holes(sample.depth), size), (sample.rects + 0.5) * scale - 0.5

    return _convert(out_path, prefixes, lambda p: len(read_jacquard_grasps(f"{p}_grasps.txt")), item, size=size,
                    meta=meta, max_rects=max_rects, progress=progress, name="jacquard")
