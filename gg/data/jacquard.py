"""Reader and writer for the Jacquard dataset format.

Files per image (the download nests them as `<object>/<k>_<object>_*`):

* `*_perfect_depth.tiff`: float32 depth in metres, 1024 × 1024, rendered (no holes).
* `*_grasps.txt`: one grasp per line, "x;y;theta;w;h": centre column x and row y (pixels),
  theta in degrees, w the gripper opening (our rectangle "length") and h the jaw size (our
  "width"), pixels. Jacquard's angle runs the other way round from GG-CNN's, so the original
  converts with angle = -theta in radians (`GraspRectangles.load_from_jacquard_file`); so do we.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from gg.data.cornell import read_depth_tiff
from gg.data.rect import corners_to_rect
from gg.types import GGError

JACQUARD_SHAPE = (1024, 1024)
_DEPTH_SUFFIX = "_perfect_depth.tiff"
_GRASPS_SUFFIX = "_grasps.txt"


class JacquardSample(NamedTuple):
    """One Jacquard image.

    id: the file prefix relative to the dataset folder, e.g. "1a2b/0_1a2b".
    object_name: the name of the folder holding the files (the object's id in Jacquard).
    depth: (H, W) float32, metres.
    rects: (R, 4, 2) float32 corners, [row, col] pixels.
    """

    id: str
    object_name: str
    depth: np.ndarray
    rects: np.ndarray


def read_jacquard_grasps(path: str | Path) -> np.ndarray:
    """Grasp rectangles of a Jacquard `*_grasps.txt` file.

    Returns:
      (R, 4, 2) float32 corners, [row, col] pixels (R may be 0 for an empty file), as
      `gg.data.rect.rect_to_corners` (computed in NumPy: no compile per rectangle count).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise GGError(f"cannot read Jacquard grasp file {path}: {e.strerror or e}") from None
    params = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.strip().split(";")]
            if len(values) != 5 or not all(math.isfinite(v) for v in values):
                raise ValueError
        except ValueError:
            raise GGError(f"{path}:{lineno}: expected 'x;y;theta;w;h' numbers, got {line.strip()!r}") from None
        params.append(values)
    if not params:
        return np.zeros((0, 4, 2), np.float32)
    x, y, theta, w, h = np.asarray(params, np.float32).T
    return _corners(y, x, -np.deg2rad(theta), w, h)


def _corners(row, col, angle, length, width) -> np.ndarray:
    # `gg.data.rect.rect_to_corners` in NumPy: the JAX version recompiles for every new
    # rectangle count (one per file), which made a Jacquard conversion take ~1 s a file.
    co, si = np.cos(angle), np.sin(angle)
    hl, hw = length / 2, width / 2
    r1, c1 = row + hl * si, col - hl * co
    r2, c2 = row - hl * si, col + hl * co
    rows = np.stack([r1 - hw * co, r2 - hw * co, r2 + hw * co, r1 + hw * co], axis=-1)
    cols = np.stack([c1 - hw * si, c2 - hw * si, c2 + hw * si, c1 + hw * si], axis=-1)
    return np.stack([rows, cols], axis=-1).astype(np.float32)


def write_jacquard_grasps(path: str | Path, rects: np.ndarray) -> None:
    """Writes rectangles as a Jacquard `*_grasps.txt` file (the inverse of `read_jacquard_grasps`).

    Jacquard stores centre, angle, opening and jaw size only: a corner quadrilateral that is not
    a rectangle (hand-labelled Cornell boxes) is written as the rectangle `corners_to_rect` fits.

    Args:
      path: output file.
      rects: (R, 4, 2) float corners, [row, col] pixels.
    """
    rects = np.asarray(rects, np.float32)
    if rects.ndim != 3 or rects.shape[1:] != (4, 2):
        raise GGError(f"rects must be (R, 4, 2), got shape {rects.shape}")
    r = corners_to_rect(rects)
    center, angle = np.asarray(r.center, np.float64), np.asarray(r.angle, np.float64)
    length, width = np.asarray(r.length, np.float64), np.asarray(r.width, np.float64)
    lines = [f"{c[1]:.3f};{c[0]:.3f};{-np.rad2deg(a):.4f};{l:.3f};{w:.3f}\n"
             for c, a, l, w in zip(center, angle, length, width)]
    Path(path).write_text("".join(lines))


def jacquard_prefixes(folder: str | Path) -> list[Path]:
    """Sorted prefixes (paths without `_grasps.txt`) of every grasp file under `folder`.

    Raises:
      GGError: the folder does not exist or holds no *_grasps.txt file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise GGError(f"Jacquard folder not found: {folder}")
    prefixes = sorted(Path(str(p)[: -len(_GRASPS_SUFFIX)]) for p in folder.rglob(f"*{_GRASPS_SUFFIX}"))
    if not prefixes:
        raise GGError(f"no *{_GRASPS_SUFFIX} files under {folder}")
    return prefixes


def iter_jacquard(folder: str | Path) -> Iterator[JacquardSample]:
    """Iterates the images of a Jacquard folder in sorted order.

    Args:
      folder: the dataset root (searched recursively for *_grasps.txt; the depth file beside each
        must exist).

    Yields:
      `JacquardSample` per image.
    """
    folder = Path(folder)
    for prefix in jacquard_prefixes(folder):
        yield read_jacquard_sample(folder, prefix)


def read_jacquard_sample(folder: str | Path, prefix: str | Path) -> JacquardSample:
    """One Jacquard image given its prefix (a path without `_grasps.txt`) under `folder`."""
    prefix = Path(prefix)
    depth = read_depth_tiff(f"{prefix}{_DEPTH_SUFFIX}")
    rects = read_jacquard_grasps(f"{prefix}{_GRASPS_SUFFIX}")
    return JacquardSample(id=prefix.relative_to(folder).as_posix(), object_name=prefix.parent.name,
                          depth=depth, rects=rects)
