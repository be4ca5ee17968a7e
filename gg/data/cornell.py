"""Reader for the Cornell grasping dataset (point clouds, GG-CNN depth TIFFs, cpos rectangles).

Files per image `pcdXXXX` (in numbered sub-folders 01/ ... 10/ of the download):

* `pcdXXXX.txt`: a PCD v0.7 ASCII point cloud. Header lines (`FIELDS x y z rgb index`, `SIZE`,
  `TYPE`, `COUNT`, `WIDTH`, `HEIGHT`, `VIEWPOINT`, `POINTS`, `DATA ascii`), then one line per
  pixel that saw a surface: x y z in millimetres, **in the frame of the robot base** (the dataset's
  README calls it "global space"), the packed colour, and the pixel index = row * 640 + col of the
  480 × 640 image (0-based). Pixels without a point are missing from the file.
* `pcdXXXXd.tiff`: float32 depth in metres written by GG-CNN's `generate_cornell_depth.py`:
  Euclidean range of the points (below), holes inpainted.
* `pcdXXXXcpos.txt`: positive grasp rectangles, 4 lines "x y" per rectangle, x = column and
  y = row (floats), corners 0 -> 1 along the gripper opening. Some rectangles hold NaN: they are
  skipped, as in the original.

Depth from a point cloud (`depth=`):

* `"z"` (default): z-depth in metres along the camera's optical axis. The points are not in the
  camera frame, so the camera is recovered from the points and their pixel indices (a DLT fit of
  the 3 × 4 projection matrix, Hartley & Zisserman §7.1), and depth = (p - C) · a with C the camera
  centre and a the unit principal axis. This is what a depth camera (and our simulator) measures.
* `"range"`: sqrt(x² + y² + z²) / 1000, what the original `DepthImage.from_pcd` stores (the distance
  from the robot-base origin, not from the camera). The GG-CNN TIFFs hold this quantity.

Missing pixels are NaN. The original rounds cpos corners to int; they are kept as floats here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Literal, NamedTuple

import numpy as np

from gg.data.tiff import read_tiff
from gg.types import GGError

CORNELL_SHAPE = (480, 640)
DepthKind = Literal["z", "range"]
_MAX_REPROJECTION_PX = 5.0  # a worse camera fit means the cloud is not one pinhole view


class CornellSample(NamedTuple):
    """One Cornell image.

    id: the file prefix relative to the dataset folder, e.g. "01/pcd0100".
    depth: (480, 640) float32, metres; NaN where the point cloud has no point.
    rects: (R, 4, 2) float32 positive rectangles, [row, col] pixels.
    """

    id: str
    depth: np.ndarray
    rects: np.ndarray


def _read_pcd_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float64 xyz in mm and (N,) int64 pixel indices of an ASCII PCD file."""
    try:
        with open(path) as f:
            fields, n_header = None, 0
            for line in f:
                n_header += 1
                parts = line.split()
                if not parts or parts[0].startswith("#"):
                    continue
                if parts[0] == "FIELDS":
                    fields = parts[1:]
                elif parts[0] == "DATA":
                    if parts[1:] != ["ascii"]:
                        raise GGError(f"{path}: only ASCII PCD files are supported, got DATA {' '.join(parts[1:])}")
                    break
            else:
                raise GGError(f"{path}: no 'DATA ascii' line: not a PCD file")
            if fields is None:
                raise GGError(f"{path}: PCD header has no FIELDS line")
            for name in ("x", "y", "z"):
                if name not in fields:
                    raise GGError(f"{path}: PCD FIELDS {fields} lack {name!r}")
            try:
                data = np.loadtxt(f, dtype=np.float64, ndmin=2)
            except ValueError as e:
                raise GGError(f"{path}: unparsable PCD data line ({e})") from None
    except OSError as e:
        raise GGError(f"cannot read PCD file {path}: {e.strerror or e}") from None
    if data.shape[0] == 0:
        raise GGError(f"{path}: PCD file has no points")
    if data.shape[1] != len(fields):
        raise GGError(f"{path}: PCD data lines have {data.shape[1]} columns, FIELDS names {len(fields)}")
    xyz = data[:, [fields.index("x"), fields.index("y"), fields.index("z")]]
    col = fields.index("index") if "index" in fields else len(fields) - 1  # Cornell: the last column
    index = data[:, col]
    if np.any(index != np.round(index)) or np.any(index < 0):
        raise GGError(f"{path}: pixel index column holds non-integer or negative values")
    return xyz, index.astype(np.int64)


def fit_camera(xyz: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Camera centre and principal axis from 3-D points and the pixels they project to (DLT).

    Args:
      xyz: (N, 3) float points, any frame and unit (N >= 6, not coplanar).
      rows, cols: (N,) pixel coordinates of the points.

    Returns:
      centre: (3,) camera centre in the frame of `xyz`.
      axis: (3,) unit principal axis (pointing into the scene).
      rms_px: root-mean-square reprojection error of the fit, pixels.
    """
    xyz = np.asarray(xyz, np.float64)
    if xyz.shape[0] < 6:
        raise GGError(f"need at least 6 points to fit a camera, got {xyz.shape[0]}")
    # Hartley normalisation keeps the linear system well conditioned.
    mx = xyz.mean(0)
    sx = np.sqrt(3) / np.mean(np.linalg.norm(xyz - mx, axis=1))
    uv = np.stack([cols, rows], 1).astype(np.float64)
    mu = uv.mean(0)
    su = np.sqrt(2) / np.mean(np.linalg.norm(uv - mu, axis=1))
    xn = np.c_[(xyz - mx) * sx, np.ones(len(xyz))]
    un = (uv - mu) * su
    zeros = np.zeros_like(xn)
    a = np.concatenate([np.c_[xn, zeros, -un[:, :1] * xn], np.c_[zeros, xn, -un[:, 1:] * xn]])
    _, _, vt = np.linalg.svd(a, full_matrices=False)
    pn = vt[-1].reshape(3, 4)
    t_x = np.block([[np.eye(3) * sx, (-mx * sx)[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
    t_u_inv = np.array([[1 / su, 0, mu[0]], [0, 1 / su, mu[1]], [0, 0, 1]])
    p = t_u_inv @ pn @ t_x
    m = p[:, :3]
    centre = -np.linalg.solve(m, p[:, 3])
    axis = np.sign(np.linalg.det(m)) * m[2] / np.linalg.norm(m[2])
    proj = np.c_[xyz, np.ones(len(xyz))] @ p.T
    rms = float(np.sqrt(np.mean(np.sum((proj[:, :2] / proj[:, 2:] - uv) ** 2, axis=1))))
    return centre, axis, rms


def read_pcd(path: str | Path, *, depth: DepthKind = "z", shape: tuple[int, int] = CORNELL_SHAPE) -> np.ndarray:
    """Depth image from a Cornell PCD point cloud.

    Args:
      path: a `pcdXXXX.txt` file.
      depth: "z" (z-depth along the optical axis of the fitted camera) or "range" (the
        original's Euclidean norm of the points); see the module docstring.
      shape: (H, W) of the image the pixel indices refer to.

    Returns:
      (H, W) float32 depth, metres; NaN where no point was recorded.
    """
    path = Path(path)
    xyz, index = _read_pcd_points(path)
    if np.any(index >= shape[0] * shape[1]):
        raise GGError(f"{path}: pixel index {int(index.max())} outside a {shape[0]}x{shape[1]} image")
    rows, cols = index // shape[1], index % shape[1]
    if depth == "range":
        values = np.linalg.norm(xyz, axis=1) / 1000.0
    elif depth == "z":
        step = max(1, len(xyz) // 5000)
        centre, axis, rms = fit_camera(xyz[::step], rows[::step], cols[::step])
        if not rms <= _MAX_REPROJECTION_PX:
            raise GGError(f"{path}: points do not fit one pinhole camera (reprojection rms {rms:.1f} px); "
                          "use depth='range'")
        values = (xyz - centre) @ axis / 1000.0
    else:
        raise GGError(f"depth must be 'z' or 'range', got {depth!r}")
    img = np.full(shape, np.nan, np.float32)
    img[rows, cols] = values
    return img


def read_depth_tiff(path: str | Path) -> np.ndarray:
    """A single-channel float depth TIFF (GG-CNN's pcdXXXXd.tiff, Jacquard's *_perfect_depth.tiff).

    LZW-compressed files (real Jacquard depth) need `imagecodecs` (`gg.data.tiff.read_tiff`).

    Returns:
      (H, W) float32, in the file's units (metres for both of those).
    """
    path = Path(path)
    img = np.squeeze(read_tiff(path))
    if img.ndim != 2:
        raise GGError(f"{path}: depth TIFF must be one (H, W) channel, got shape {img.shape}")
    return img.astype(np.float32)


def read_cpos(path: str | Path) -> np.ndarray:
    """Grasp rectangles of a Cornell `pcdXXXXcpos.txt` (or cneg) file.

    Args:
      path: text file of 4 lines "x y" (x = column, y = row) per rectangle.

    Returns:
      (R, 4, 2) float32 corners, [row, col] pixels; rectangles with a NaN coordinate are skipped.
    """
    path = Path(path)
    try:
        lines = [(i + 1, line.split()) for i, line in enumerate(path.read_text().splitlines()) if line.strip()]
    except OSError as e:
        raise GGError(f"cannot read rectangle file {path}: {e.strerror or e}") from None
    if len(lines) % 4:
        raise GGError(f"{path}: {len(lines)} corner lines is not a multiple of 4")
    points = np.empty((len(lines), 2), np.float64)
    for k, (lineno, parts) in enumerate(lines):
        try:
            if len(parts) != 2:
                raise ValueError
            x, y = float(parts[0]), float(parts[1])
        except ValueError:
            raise GGError(f"{path}:{lineno}: expected 'x y', got {' '.join(parts)!r}") from None
        points[k] = (y, x)
    rects = points.reshape(-1, 4, 2)
    rects = rects[np.all(np.isfinite(rects), axis=(1, 2))]
    return rects.astype(np.float32)


def cornell_prefixes(folder: str | Path) -> list[Path]:
    """Sorted `pcdXXXX` prefixes (paths without suffix) of every cpos file under `folder`.

    Raises:
      GGError: the folder does not exist or holds no pcd*cpos.txt file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise GGError(f"Cornell folder not found: {folder}")
    prefixes = sorted(Path(str(p)[: -len("cpos.txt")]) for p in folder.rglob("pcd*cpos.txt"))
    if not prefixes:
        raise GGError(f"no pcd*cpos.txt files under {folder}")
    return prefixes


def iter_cornell(folder: str | Path, *, source: Literal["pcd", "tiff"] = "pcd",
                 depth: DepthKind = "z") -> Iterator[CornellSample]:
    """Iterates the images of a Cornell folder in sorted order.

    Args:
      folder: the dataset root (searched recursively for pcd*cpos.txt).
      source: "pcd" reads `pcdXXXX.txt` (with `depth`), "tiff" reads GG-CNN's `pcdXXXXd.tiff`
        (Euclidean range, metres, already inpainted).
      depth: see `read_pcd`.

    Yields:
      `CornellSample` per image.
    """
    folder = Path(folder)
    for prefix in cornell_prefixes(folder):
        yield read_cornell_sample(folder, prefix, source=source, depth=depth)


def read_cornell_sample(folder: str | Path, prefix: str | Path, *, source: Literal["pcd", "tiff"] = "pcd",
                        depth: DepthKind = "z") -> CornellSample:
    """One Cornell image given its prefix (a path without suffix, e.g. `<folder>/01/pcd0100`)."""
    prefix = Path(prefix)
    if source == "pcd":
        img = read_pcd(f"{prefix}.txt", depth=depth)
    elif source == "tiff":
        img = read_depth_tiff(f"{prefix}d.tiff")
    else:
        raise GGError(f"source must be 'pcd' or 'tiff', got {source!r}")
    rects = read_cpos(f"{prefix}cpos.txt")
    return CornellSample(id=prefix.relative_to(folder).as_posix(), depth=img, rects=rects)
