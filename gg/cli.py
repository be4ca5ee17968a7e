"""The `gg` command line: thin wrappers that parse, call library functions and print.

Subcommands live in `COMMANDS` (name -> Command(help, add_arguments, run)); a new one is
added with `register(name, help, add_arguments, run)` before `main` builds the parser.
Bad input ends with one line `gg: error: ...` on stderr and exit code 2.

Start-up stays light: this module imports only the standard library and numpy, and
`main` fills in only the options of the subcommand being run, so `gg --help` and
`gg --version` load neither jax nor flax. Heavy modules are imported inside the commands.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import sys
import traceback
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from gg.io import json_safe, strict_json  # noqa: F401  # gg.cli.json_safe: the commands' strict JSON


class Command(NamedTuple):
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int | None]


COMMANDS: dict[str, Command] = {}


def register(name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None],
             run: Callable[[argparse.Namespace], int | None]) -> None:
    """Add a subcommand: `add_arguments(subparser)` declares its options, `run(args)` does the work.

    `add_arguments` runs only when that subcommand is invoked (or for `build_parser()` without
    `only`), so it may import its module; `run` should import heavy modules itself.
    """
    COMMANDS[name] = Command(help, add_arguments, run)


def _error(message: str) -> Exception:
    """A `gg.types.GGError` to raise (imported here: gg.types loads jax, which start-up must not)."""
    from gg.types import GGError
    return GGError(message)


def _is_gg_error(e: BaseException) -> bool:
    types = sys.modules.get("gg.types")
    return types is not None and isinstance(e, types.GGError)


def version() -> str:
    """The installed distribution's version (importlib.metadata), else `gg.__version__`."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("gg")
    except PackageNotFoundError:
        from gg import __version__
        return __version__


# ----------------------------------------------------------------------------- depth input

DEPTH_SUFFIXES = (".npy", ".png", ".tif", ".tiff", ".exr")
MAX_PLAUSIBLE_DEPTH_M = 20.0  # as gg.checks (not imported here: it loads jax); tests/test_fuzz.py compares them
MIN_PLAUSIBLE_DEPTH_M = 0.05


def _read_exr(path: Path) -> np.ndarray:
    # One channel: a depth channel by its usual names, else the only channel there is.
    import OpenEXR
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        for name in ("Z", "Y", "R", "depth", "D"):
            if name in channels:
                return np.asarray(channels[name].pixels)
        if len(channels) == 1:
            return np.asarray(next(iter(channels.values())).pixels)
    raise _error(f"{path}: EXR has channels {sorted(channels)}; expected one depth channel (Z, Y, R or depth)")


def _read_raw(path: Path, suffix: str) -> np.ndarray:
    try:
        if suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if suffix in (".tif", ".tiff"):
            from gg.data.tiff import read_tiff
            return read_tiff(path, "depth image")
        if suffix == ".exr":
            return _read_exr(path)
        import imageio.v3 as iio
        with warnings.catch_warnings():  # imageio's plugin probing warns about legacy plugins
            warnings.simplefilter("ignore", DeprecationWarning)
            return iio.imread(path, plugin="pillow") if suffix == ".png" else iio.imread(path)
    except Exception as e:  # readers raise many types (ValueError, OSError, plugin errors)
        if _is_gg_error(e):
            raise
        detail = " ".join(str(e).split())[:200]  # readers' messages span lines
        raise _error(f"cannot read depth image {path}: {type(e).__name__}: {detail}") from None


def _stored_shape(path: Path, suffix: str) -> tuple[int, ...] | None:
    """The (H, W, ...) shape a depth file declares in its header, read without decoding the pixels;
    None when the header cannot be read (the full read then names the problem)."""
    try:
        if suffix == ".npy":
            with open(path, "rb") as f:
                major, _ = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                return tuple(int(n) for n in read(f)[0])
        if suffix == ".png":
            with open(path, "rb") as f:
                head = f.read(24)
            if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
                return None
            return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
        if suffix in (".tif", ".tiff"):
            import tifffile
            with tifffile.TiffFile(path) as tf:
                return tuple(int(n) for n in tf.series[0].shape)
        if suffix == ".exr":
            import OpenEXR
            with OpenEXR.File(str(path), header_only=True) as f:
                (x0, y0), (x1, y1) = f.header()["dataWindow"]
            return int(y1 - y0 + 1), int(x1 - x0 + 1)
    except Exception:  # pylint: disable=broad-except  # a damaged header: the full read reports it
        return None
    return None


def check_frame_size(path: Path, shape: tuple[int, ...] | None) -> None:
    """Raise GGError when a depth file declares a frame beyond the caps of `gg.checks` (MAX_SIDE_PX a
    side, MAX_IMAGE_PIXELS in all), before its pixels are decoded: a small compressed file can
    declare a frame of gigabytes."""
    from gg.checks import MAX_IMAGE_PIXELS, MAX_SIDE_PX

    if shape is None or len(shape) < 2:
        return
    h, w = shape[-3:-1] if len(shape) >= 3 and shape[-1] <= 4 else shape[-2:]  # (.., H, W, channels) or (.., H, W)
    if max(h, w) > MAX_SIDE_PX or h * w > MAX_IMAGE_PIXELS:
        raise _error(f"{path}: a {w}x{h} (width x height) depth frame exceeds gg's cap of {MAX_SIDE_PX} pixels a "
                     f"side and {MAX_IMAGE_PIXELS // 2 ** 20} Mpixel (refused before decoding it); crop or "
                     "downsample it first (depth cameras give about 1 Mpixel)")


def default_scale(dtype: np.dtype) -> float:
    """Metres per stored unit when none is given: integers are millimetres (depth cameras'
    uint16 PNG/TIFF), floats are metres."""
    return 1e-3 if np.issubdtype(dtype, np.integer) else 1.0


def read_depth(path: str | Path, *, scale: float | None = None) -> np.ndarray:
    """Read a depth image and convert it to metres.

    Args:
      path: .npy, .png (16-bit), .tif/.tiff or .exr file holding one (H, W) channel.
      scale: metres per stored unit (1 for metres, 0.001 for millimetres); None picks it from
        the stored dtype (`default_scale`: integer images millimetres, float images metres).

    Returns:
      (H, W) float32 depth in metres; holes (0 or non-finite) become NaN.

    Raises:
      GGError: missing/unreadable file, unknown suffix, a frame beyond the size caps
        (`check_frame_size`, before decoding), an 8-bit image (a picture, not depth), not one
        channel, no valid pixel, or a median depth above 20 m (almost surely millimetres read as
        metres) or below 0.05 m (metres read as millimetres).
    """
    return read_depth_scaled(path, scale=scale)[0]


def read_depth_scaled(path: str | Path, *, scale: float | None = None) -> tuple[np.ndarray, float]:
    """`read_depth` and the metres per stored unit it used (`scale`, or the dtype's default)."""
    path = Path(path)
    if not path.is_file():
        raise _error(f"depth image not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in DEPTH_SUFFIXES:
        raise _error(f"{path}: unsupported depth format {suffix!r}; use one of {', '.join(DEPTH_SUFFIXES)}")
    check_frame_size(path, _stored_shape(path, suffix))
    raw = np.asarray(_read_raw(path, suffix))
    check_frame_size(path, raw.shape)  # formats whose header was not read, or lied
    if raw.dtype in (np.uint8, np.int8, np.bool_):
        raise _error(f"{path}: an 8-bit image ({raw.dtype}, shape {raw.shape}) is a picture, not depth; pass the "
                     "camera's raw depth: 16-bit integers in millimetres (PNG/TIFF) or float metres (TIFF/EXR/NPY)")
    if raw.ndim == 3 and raw.shape[-1] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise _error(f"{path}: depth image must be a single channel (H, W), got shape {raw.shape}")
    if not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
        raise _error(f"{path}: depth image has non-numeric dtype {raw.dtype}")
    if scale is None:
        scale = default_scale(raw.dtype)
    depth = raw.astype(np.float32) * np.float32(scale)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    valid = np.isfinite(depth)
    if not valid.any():
        raise _error(f"{path}: no valid depth pixel (all NaN, zero or negative); check that this is a depth "
                     "image and the camera saw something")
    median = float(np.median(depth[valid]))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        fix = ("looks like millimetres, pass --units mm (or --scale)" if scale == 1.0 else
               "is implausible, pass --scale with the metres per stored unit")
        raise _error(f"{path}: median depth {median:.4g} m {fix}")
    if median < MIN_PLAUSIBLE_DEPTH_M:
        fix = ("looks like metres read as millimetres, pass --units m (or --scale)" if scale == 1e-3 else
               "is closer than any depth camera measures, pass --scale with the metres per stored unit")
        raise _error(f"{path}: median depth {median:.4g} m {fix}")
    return depth, float(scale)


def _scale(args: argparse.Namespace) -> float | None:
    """Metres per stored unit from --scale / --units; None: from the dtype (`default_scale`)."""
    if args.scale is not None:
        if not (args.scale > 0 and math.isfinite(args.scale)):
            raise _error(f"--scale must be a positive number of metres per unit, got {args.scale}")
        return args.scale
    return {"auto": None, "m": 1.0, "mm": 1e-3}[args.units]


# ----------------------------------------------------------------------------- camera files

class CameraInfo(NamedTuple):
    """Pinhole intrinsics in pixels (as `gg.geometry.Intrinsics`), with the frame size they are
    for when the source states it (width, height in pixels, else None) and where they came from."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    source: str = "--fx/--fy/--cx/--cy"


INTRINSICS_HELP = ("JSON with fx, fy, ppx, ppy (RealSense; cx, cy also read) and optionally width, height; "
                   "or a ROS camera_info YAML/JSON (K: [fx, 0, cx, 0, fy, cy, 0, 0, 1], width, height)")


def _load_structured(path: str | Path, what: str):
    """The parsed contents of a .json or .yaml/.yml file (the first YAML document)."""
    path = Path(path)
    if not path.is_file():
        raise _error(f"{what} file not found: {path}")
    suffix = path.suffix.lower()
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise _error(f"cannot read {what} file {path}: {type(e).__name__}: {e}") from None
    if suffix == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise _error(f"{path}: not valid JSON ({e}); fix the {what} file") from None
    if suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise _error(f"reading {path} needs PyYAML (pip install pyyaml); or give the {what} as JSON") from None
        try:  # `rostopic echo` output ends with '---': take the first document
            docs = [d for d in yaml.safe_load_all(text) if d is not None]
        except yaml.YAMLError as e:
            detail = " ".join(str(e).split())[:200]
            raise _error(f"{path}: not valid YAML ({detail}); fix the {what} file") from None
        return docs[0] if docs else None
    raise _error(f"{path}: unknown {what} file type {suffix!r}; use .json or .yaml")


def _as_number(value, name: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _error(f"{source}: {name} must be a number, got {value!r}; fix the intrinsics file")
    return float(value)


def _as_size(value, name: str, source: str) -> int:
    whole = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
             and value == int(value) and value > 0)
    if not whole:
        raise _error(f"{source}: {name} must be a positive whole number of pixels, got {value!r}; "
                     "fix the intrinsics file or leave it out")
    return int(value)


def _first(d: dict, *keys):
    return next((d[k] for k in keys if k in d), None)


def intrinsics_from_mapping(d, source: str) -> CameraInfo:
    """CameraInfo from a parsed intrinsics file.

    Accepted forms (all sizes in pixels):
      * RealSense-style: fx, fy, ppx, ppy (or cx, cy), optional width, height;
      * ROS camera_info message (ROS 1 `K`, ROS 2 `k`): [fx, 0, cx, 0, fy, cy, 0, 0, 1]
        row-major, width, height;
      * ROS calibration file: camera_matrix.data as K, image_width, image_height;
      * any of these under a top-level "intrinsics" key.
    Distortion coefficients (D, d, coeffs, distortion_coefficients) are not used; a warning
    says so when they are not zero (gg assumes a rectified depth image).

    Raises:
      GGError: no intrinsics found, or a value that is not a number.
    """
    if not isinstance(d, dict):
        raise _error(f"{source}: expected a mapping of intrinsics, got {type(d).__name__}; {INTRINSICS_HELP}")
    k = _first(d, "K", "k")
    if k is None and isinstance(d.get("camera_matrix"), dict):
        k = d["camera_matrix"].get("data")
    if k is not None:
        flat = list(np.ravel(np.asarray(k, dtype=object))) if isinstance(k, (list, tuple)) else None
        if flat is None or len(flat) != 9:
            raise _error(f"{source}: K must hold 9 numbers [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {k!r}")
        kk = [_as_number(v, f"K[{i}]", source) for i, v in enumerate(flat)]
        if kk[3] != 0 or kk[6] != 0 or kk[7] != 0 or kk[8] != 1:
            raise _error(f"{source}: K = {kk} is not a pinhole camera matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1]; "
                         "pass the camera_info of the depth stream")
        fx, cx, fy, cy = kk[0], kk[2], kk[4], kk[5]
    elif "fx" in d:
        missing = [n for n, keys in (("fy", ("fy",)), ("ppx", ("ppx", "cx")), ("ppy", ("ppy", "cy")))
                   if _first(d, *keys) is None]
        if missing:
            raise _error(f"{source}: missing {', '.join(missing)}; {INTRINSICS_HELP}")
        fx, fy = _as_number(d["fx"], "fx", source), _as_number(d["fy"], "fy", source)
        cx = _as_number(_first(d, "ppx", "cx"), "ppx", source)
        cy = _as_number(_first(d, "ppy", "cy"), "ppy", source)
    elif isinstance(d.get("intrinsics"), dict):
        return intrinsics_from_mapping(d["intrinsics"], source)
    else:
        raise _error(f"{source}: no intrinsics found (keys {sorted(d)[:12]}); {INTRINSICS_HELP}")
    width, height = _first(d, "width", "image_width"), _first(d, "height", "image_height")
    width = None if width is None else _as_size(width, "width", source)
    height = None if height is None else _as_size(height, "height", source)
    dist = _first(d, "D", "d", "coeffs", "distortion_coefficients")
    if isinstance(dist, dict):
        dist = dist.get("data")
    try:
        distorted = dist is not None and bool(np.any(np.asarray(dist, np.float64) != 0))
    except (TypeError, ValueError):
        distorted = False
    if distorted:
        print(f"gg: warning: {source}: distortion coefficients are ignored (gg assumes a rectified depth image)",
              file=sys.stderr)
    return CameraInfo(fx, fy, cx, cy, width, height, str(source))


def read_intrinsics(path: str | Path) -> CameraInfo:
    """CameraInfo from a .json (RealSense-style or ROS) or .yaml/.yml (ROS camera_info) file.

    See `intrinsics_from_mapping` for the keys. Raises GGError naming the file and the problem.
    """
    return intrinsics_from_mapping(_load_structured(path, "intrinsics"), str(path))


def check_intrinsics(cam: CameraInfo, shape: tuple[int, int]) -> None:
    """Raise GGError unless `cam` fits a depth frame of `shape` = (H, W) pixels.

    fx, fy must be finite, > 0 and a real camera's (`gg.checks.check_pinhole`: field of view in
    [1°, 170°], fx / fy within 2x), cx, cy finite and inside the frame, and width/height (when
    the source gives them) equal to the frame's. A principal point more than a quarter of
    the frame away from its centre only warns (on stderr): real cameras keep it near the
    centre, so it hints at intrinsics for another resolution.
    """
    h, w = shape
    src = cam.source
    for name in ("fx", "fy"):
        v = getattr(cam, name)
        if not (math.isfinite(v) and v > 0):
            raise _error(f"{src}: focal length {name} = {v} must be a finite number > 0 pixels; "
                         "fix the intrinsics")
    for name in ("cx", "cy"):
        v = getattr(cam, name)
        if not math.isfinite(v):
            raise _error(f"{src}: principal point {name} = {v} must be finite; fix the intrinsics")
    from gg.checks import check_pinhole

    check_pinhole(cam.fx, cam.fy, shape, src)
    if (cam.width is not None and cam.width != w) or (cam.height is not None and cam.height != h):
        raise _error(f"{src}: intrinsics are for a {cam.width}x{cam.height} (width x height) frame but the depth "
                     f"image is {w}x{h}; use the intrinsics of the depth stream at this resolution")
    if not (-0.5 <= cam.cx <= w - 0.5 and -0.5 <= cam.cy <= h - 0.5):
        raise _error(f"{src}: principal point (cx, cy) = ({cam.cx:g}, {cam.cy:g}) lies outside the {w}x{h} "
                     "(width x height) depth image; these intrinsics are for another resolution or image")
    if abs(cam.cx - (w - 1) / 2) > w / 4 or abs(cam.cy - (h - 1) / 2) > h / 4:
        print(f"gg: warning: {src}: principal point (cx, cy) = ({cam.cx:g}, {cam.cy:g}) is far from the centre "
              f"of the {w}x{h} depth image; are these intrinsics for another resolution?", file=sys.stderr)


def _intrinsics_from_args(args: argparse.Namespace) -> CameraInfo | None:
    flags = [args.fx, args.fy, args.cx, args.cy]
    given = [v is not None for v in flags]
    if args.intrinsics is not None:
        if any(given):
            raise _error("give the intrinsics either as --intrinsics FILE or as --fx --fy --cx --cy, not both")
        return read_intrinsics(args.intrinsics)
    if any(given) and not all(given):
        raise _error("give all four intrinsics --fx --fy --cx --cy, or none (or --intrinsics FILE)")
    return CameraInfo(*flags) if all(given) else None


EXTRINSICS_KEYS = ("camera_to_world", "matrix", "T")
ORTHONORMAL_TOL = 1e-3
MAX_PLAUSIBLE_TRANSLATION_M = 100.0


def check_extrinsics(m, source: str) -> np.ndarray:
    """Validate a camera-to-world transform and return it with its rotation re-orthonormalised.

    Args:
      m: (4, 4) [[R, t], [0, 0, 0, 1]]: p_world = R p_cam + t, t in metres, camera frame OpenCV
        (x right, y down, z forward). R must be orthonormal to `ORTHONORMAL_TOL` with det +1.
      source: named in error messages.

    Returns:
      (4, 4) float64, R replaced by its nearest rotation (SVD), so that it is exactly rigid.

    Raises:
      GGError: wrong shape, non-finite values, a last row other than [0, 0, 0, 1], a
        non-orthonormal R, a reflection, or a translation beyond 100 m (likely millimetres).
    """
    try:
        m = np.asarray(m, np.float64)
    except (TypeError, ValueError):
        raise _error(f"{source}: extrinsics must be a 4x4 matrix of numbers") from None
    if m.shape == (16,):
        m = m.reshape(4, 4)
    if m.shape != (4, 4):
        raise _error(f"{source}: extrinsics must be a 4x4 camera-to-world matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise _error(f"{source}: extrinsics hold non-finite values; give a finite 4x4 matrix")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise _error(f"{source}: the last row of the extrinsics must be [0, 0, 0, 1], got {m[3].tolist()}")
    r, t = m[:3, :3], m[:3, 3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise _error(f"{source}: the extrinsics' rotation is not orthonormal (max |R^T R - I| = {err:.3g} > "
                     f"{ORTHONORMAL_TOL:g}); give a rigid camera-to-world transform [R t; 0 0 0 1] (no scale, "
                     "R a rotation)")
    if np.linalg.det(r) < 0:
        raise _error(f"{source}: the extrinsics' rotation is a reflection (det R = -1); give a right-handed "
                     "camera-to-world rotation (camera x right, y down, z forward)")
    if np.linalg.norm(t) > MAX_PLAUSIBLE_TRANSLATION_M:
        raise _error(f"{source}: extrinsics translation {np.linalg.norm(t):.4g} m looks like millimetres; "
                     "give it in metres")
    u, _, vt = np.linalg.svd(r)
    out = m.copy()
    out[:3, :3] = u @ vt
    return out


def read_extrinsics(path: str | Path) -> np.ndarray:
    """(4, 4) camera-to-world transform from a JSON file, checked by `check_extrinsics`.

    The file holds the matrix as 4 rows of 4 numbers (or 16 numbers, row-major), or an
    object with it under "camera_to_world", "matrix" or "T".
    """
    d = _load_structured(path, "extrinsics")
    if isinstance(d, dict):
        d = _first(d, *EXTRINSICS_KEYS)
        if d is None:
            raise _error(f"{path}: no extrinsics found; give a 4x4 list or an object with key "
                         f"{' / '.join(EXTRINSICS_KEYS)}")
    return check_extrinsics(d, str(path))


OVERLAY_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")


def check_out_path(path: str | Path, flag: str = "--out", suffixes: tuple[str, ...] = OVERLAY_SUFFIXES,
                   kind: str = "picture") -> Path:
    """Check before any work that a file can be written at `path`: its folder exists and is
    writable, it is not a folder, and its suffix is one of `suffixes`. Raises GGError."""
    path = Path(path)
    if path.is_dir():
        raise _error(f"{flag} {path} is a folder; give a file name such as {path / ('out' + suffixes[0])}")
    if path.suffix.lower() not in suffixes:
        raise _error(f"{flag} {path}: unknown {kind} type {path.suffix!r}; use one of {', '.join(suffixes)}")
    folder = path.parent
    if not folder.is_dir():
        raise _error(f"{flag} {path}: folder {folder} does not exist; create it first (mkdir -p {folder})")
    if not os.access(folder, os.W_OK):
        raise _error(f"{flag} {path}: folder {folder} is not writable; write somewhere else")
    return path


# ----------------------------------------------------------------------------- predict

WEIGHTS_HELP = ("a packaged model name (ggcnn, ggcnn_plus), a gg checkpoint (.msgpack) or a Keras GG-CNN (.hdf5, "
                "e.g. the RSS ggcnn_rss_epoch29.hdf5); default: the packaged ggcnn_plus")


def _add_depth_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("depth", help="depth image of any size: .png/.tif (16-bit, mm), .tif/.exr/.npy (float, m)")
    units = p.add_mutually_exclusive_group()
    units.add_argument("--scale", type=float, help="metres per stored unit (e.g. 0.001 for millimetres)")
    units.add_argument("--units", choices=("auto", "m", "mm"), default="auto",
                       help="units of the stored depth (default auto: integer images mm, float images m)")


def _add_intrinsics_args(p: argparse.ArgumentParser, needed: str) -> None:
    p.add_argument("--intrinsics", metavar="FILE", help=f"camera intrinsics file: {INTRINSICS_HELP}")
    for name in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{name}", type=float, help=f"camera intrinsics in pixels ({needed})")


def _add_weights_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", help=WEIGHTS_HELP)
    p.add_argument("--arch", help="check the weights against this architecture name (e.g. ggcnn)")


def _predict_args(p: argparse.ArgumentParser) -> None:
    _add_depth_args(p)
    _add_weights_args(p)
    p.add_argument("--k", type=int, default=1, help="number of grasps (top-k quality peaks, default 1)")
    p.add_argument("--crop", type=int, help="run on the centred SIZE x SIZE crop only (e.g. 300 for a 640x480 "
                                            "camera, as the original GG-CNN); default: the whole frame")
    p.add_argument("--scale-reference", type=float, metavar="M",
                   help="resample the frame by camera distance / M before the network (0: as it is; default: the "
                        "packaged model's setting, chosen on validation objects; none for other weights)")
    p.add_argument("--camera-distance", type=float, metavar="M",
                   help="camera distance to the table, m, for --scale-reference (default: the median depth)")
    p.add_argument("--tta", action=argparse.BooleanOptionalAction, default=None,
                   help="average the network over 8 flips and turns (default: the packaged model's setting)")
    p.add_argument("--threshold", type=float, help="quality threshold of the peaks (default: the packaged "
                                                   "model's setting, else 0.2)")
    _add_intrinsics_args(p, "all four for metric poses")
    p.add_argument("--extrinsics", metavar="FILE", help="JSON 4x4 camera-to-world transform (metres); poses "
                                                        "are then in the world frame")
    p.add_argument("--out", required=True, help="overlay picture to write (.png); its folder must exist")


def network_from_args(weights: str | None, arch_name: str | None):
    """(arch, params, weights file) for `--weights` / `--arch`.

    `weights` None: the packaged weights of `arch_name` (default ggcnn_plus); a packaged name
    (`gg.nets.pretrained.PRETRAINED`): those weights; otherwise a file for `gg.nets.weights.load_weights`.
    """
    from gg.nets.pretrained import PRETRAINED, load_pretrained, pretrained_path
    from gg.nets.weights import load_weights

    if weights is None or weights in PRETRAINED:
        name = weights or arch_name or "ggcnn_plus"
        arch, params = load_pretrained(name)
        if arch_name is not None and weights is not None and arch_name != weights:
            raise _error(f"--weights {weights} is the packaged {weights} model; it does not fit --arch {arch_name}")
        return arch, params, str(pretrained_path(name))
    arch, params = load_weights(weights, arch_name)
    return arch, params, str(weights)


def pad_to_multiple(depth: np.ndarray, multiple: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Edge-replicate an (H, W) image to the next multiple of `multiple` on both sides.

    The padding is split evenly (the odd pixel after), so the image stays centred.

    Returns:
      (H', W') padded image and (top, bottom, left, right) pixels added.
    """
    h, w = depth.shape
    dh, dw = -h % multiple, -w % multiple
    pad = (dh // 2, dh - dh // 2, dw // 2, dw - dw // 2)
    return np.pad(depth, ((pad[0], pad[1]), (pad[2], pad[3])), mode="edge"), pad


def _crop_box(shape: tuple[int, int], size: int | None) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the centred square crop, or the whole image."""
    h, w = shape
    if size is None:
        return 0, 0, h, w
    if not 0 < size <= min(h, w):
        raise _error(f"--crop {size} does not fit the {h}x{w} image; give a size up to {min(h, w)} or leave "
                     "--crop out to use the whole frame")
    return (h - size) // 2, (w - size) // 2, size, size


class FramePrediction(NamedTuple):
    """Grasps of one frame of any size, in that frame's pixels.

    grasps: `gg.types.PixelGrasps` with fields (k,); row/col are pixels of the full frame.
    quality: (H, W) smoothed quality map of the full frame, NaN outside the crop.
    pad: (top, bottom, left, right) edge padding the network ran with (around the crop).
    net_shape: (H', W') network input size.
    """

    grasps: object
    quality: np.ndarray
    pad: tuple[int, int, int, int]
    net_shape: tuple[int, int]


def predict_frame(arch, params, depth: np.ndarray, box: tuple[int, int, int, int], *, k: int,
                  scale: float | None = None, tta: bool = False, threshold: float = 0.2) -> FramePrediction:
    """Run the network on any frame size: crop to `box`, resample by `scale` (`gg.nets.scale`,
    nearest neighbour; None: as it is), edge-pad to a size its strides divide, predict and smooth
    the maps (`tta`: averaged over the 8 flips and turns), cut them back to the crop, take the top-k
    peaks above `threshold` there and map them back to the frame's pixels. Peaks can never lie in
    the padding; the peak spacing and border are measured in the resampled crop, as for a frame of
    the right size seen at the network's training scale.

    Args:
      depth: (H, W) float32 metres, NaN holes.
      box: (top, left, height, width) of the region to run on (`_crop_box`).
      k: number of grasps.
    """
    from gg.nets.postprocess import find_grasps, predict_maps
    from gg.nets.scale import grasps_to_input, resample_depth, stride_multiple

    top, left, ch, cw = box
    region = depth[top:top + ch, left:left + cw]
    size = (ch, cw) if scale is None else (max(1, round(ch * scale)), max(1, round(cw * scale)))
    s_row, s_col = size[0] / ch, size[1] / cw
    region = region if scale is None else resample_depth(region, size)
    padded, pad = pad_to_multiple(region, stride_multiple(arch))
    maps = predict_maps(arch, params, padded, tta=tta)
    maps = type(maps)(*(m[pad[0]:pad[0] + size[0], pad[2]:pad[2] + size[1]] for m in maps))
    g = find_grasps(maps, k=k, threshold=threshold)
    grasps = grasps_to_input(g, (s_row, s_col), (ch, cw))
    grasps = grasps._replace(row=grasps.row + top, col=grasps.col + left)  # full-frame pixels
    quality = np.full(depth.shape, np.nan, np.float32)
    q = np.asarray(maps.quality)
    quality[top:top + ch, left:left + cw] = q if scale is None else resample_depth(q, (ch, cw))
    return FramePrediction(grasps, quality, pad, padded.shape)


def frame_inference(args: argparse.Namespace, depth: np.ndarray, box) -> dict:
    """The inference settings of `gg predict`: the packaged model's stored ones
    (`gg.nets.inference_settings`) or predict_grasp's defaults for other weights, then the flags.

    The resampling factor is camera distance / reference; the distance is `--camera-distance`, else
    the median valid depth of the crop (about the table's distance for a camera looking down on it).
    """
    from gg.nets.pretrained import PRETRAINED, InferenceSettings, inference_settings

    packaged = args.weights is None or args.weights in PRETRAINED
    base = inference_settings(args.weights or args.arch or "ggcnn_plus") if packaged else InferenceSettings()
    ref = base.scale_reference_m if args.scale_reference is None else (args.scale_reference or None)
    if ref is not None and not (math.isfinite(ref) and 0.05 <= ref <= 10):
        raise _error(f"--scale-reference must be 0 (off) or a distance in [0.05, 10] m, got {ref}")
    distance = args.camera_distance
    if distance is not None and not (math.isfinite(distance) and distance > 0):
        raise _error(f"--camera-distance must be a positive number of metres, got {distance}")
    scale = None
    if ref is not None:
        top, left, ch, cw = box
        region = depth[top:top + ch, left:left + cw]
        if distance is None:
            finite = region[np.isfinite(region) & (region > 0)]
            distance = float(np.median(finite)) if finite.size else None
        if distance is not None:
            scale = float(np.clip(distance / ref, 0.1, 4.0))
            if round(box[2] * scale) < 12 or round(box[3] * scale) < 12:
                raise _error(f"resampling the {box[2]}x{box[3]} region by {scale:.3g} (distance {distance:.3g} m / "
                             f"reference {ref:g} m) leaves too few pixels; pass --scale-reference 0")
    return {"scale_reference_m": ref, "camera_distance_m": distance, "scale": scale,
            "threshold": base.threshold if args.threshold is None else float(args.threshold),
            "tta": base.tta if args.tta is None else bool(args.tta)}


def write_overlay(path: str | Path, depth_m: np.ndarray, quality: np.ndarray, corners: np.ndarray) -> Path:
    """Save a two-panel PNG: depth with the grasp rectangles, and the quality map.

    Args:
      path: output picture (.png).
      depth_m: (H, W) metres (NaN holes shown blank).
      quality: (H, W) smoothed quality (NaN outside the predicted region).
      corners: (n, 4, 2) [row, col] rectangle corners, corner 0 -> 1 along the opening
        (`gg.data.rect.grasps_to_corners`); best grasp first.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.8), constrained_layout=True)
    im0 = ax0.imshow(depth_m, cmap="gray")
    fig.colorbar(im0, ax=ax0, label="depth (m)", shrink=0.8)
    for i, rc in enumerate(np.asarray(corners)):
        closed = np.vstack([rc, rc[:1]])
        ax0.plot(closed[:, 1], closed[:, 0], "-", color="lime" if i == 0 else "orange", lw=1.2)
        for j0, j1 in ((1, 2), (3, 0)):  # the jaws: the sides across the opening
            ax0.plot(rc[[j0, j1], 1], rc[[j0, j1], 0], "-", color="red", lw=2.5)
    ax0.set_title(f"depth + {len(corners)} grasp(s)")
    finite = quality[np.isfinite(quality)]
    im1 = ax1.imshow(quality, cmap="jet", vmin=0, vmax=max(1.0, float(finite.max()) if finite.size else 1.0))
    fig.colorbar(im1, ax=ax1, label="quality", shrink=0.8)
    for rc in np.asarray(corners):
        centre = rc.mean(axis=0)
        ax1.plot(centre[1], centre[0], "wx", ms=8)
    ax1.set_title("grasp quality")
    for ax in (ax0, ax1):
        ax.set_xticks([])
        ax.set_yticks([])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def standard_poses(depth: np.ndarray, grasps, cam: CameraInfo, extrinsics: np.ndarray | None) -> dict:
    """Metric 6-DoF poses of every grasp slot, in the standard form of `docs/predict_json.md`.

    Holes are filled before the depth at the grasp pixel is read (`grasps_to_poses`), so a
    grasp on a hole pixel gets the surrounding surface's depth, not a NaN pose.

    Args:
      depth: (H, W) metres, NaN holes; grasps: PixelGrasps with (k,) fields in its pixels.
      cam: the frame's intrinsics; extrinsics: optional (4, 4) camera-to-world.

    Returns:
      numpy arrays: pose_matrix (k, 4, 4), position (k, 3) m, quaternion_xyzw (k, 4),
      opening_m (k,), approach, closing (k, 3) unit; camera optical frame, world with extrinsics.
    """
    from gg.geometry import Intrinsics

    ext = None if extrinsics is None else np.asarray(extrinsics, np.float32)
    out = _standard_poses_jit()(depth, grasps, Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy), ext)
    return {name: np.asarray(v, np.float64) for name, v in out.items()}


@functools.lru_cache(maxsize=1)
def _standard_poses_jit():
    # Built on first use (jax is imported only then) and kept, so equal shapes compile once.
    import jax

    from gg.nets.pose import grasps_to_poses, matrix_to_quaternion_xyzw, pose_to_matrix

    def standard(d, g, k, e):
        pose = grasps_to_poses(d, g, k, e, fill_holes=True)
        m = pose_to_matrix(pose)
        return {"pose_matrix": m, "position": pose.position, "quaternion_xyzw": matrix_to_quaternion_xyzw(m),
                "opening_m": pose.width, "approach": pose.approach, "closing": pose.closing}

    return jax.jit(standard)


POSE_FIELDS = ("pose_matrix", "position", "quaternion_xyzw", "opening_m", "approach", "closing")


def grasps_json(grasps, poses: dict | None = None, frame: str | None = None) -> list[dict]:
    """The valid slots of `grasps` as JSON-ready dicts, best first, with their poses when given."""
    g = {f: np.asarray(v) for f, v in grasps._asdict().items()}
    out = []
    for i in np.flatnonzero(g["valid"]):
        item = {"row": int(g["row"][i]), "col": int(g["col"][i]), "angle_rad": float(g["angle"][i]),
                "width_px": float(g["width_px"][i]), "quality": float(g["quality"][i])}
        if poses is not None:
            item.update({f: (poses[f][i].tolist() if poses[f][i].ndim else float(poses[f][i])) for f in POSE_FIELDS})
            item["frame"] = frame
        out.append(item)
    return out


SCHEMA = "gg.predict/1"


def _predict(args: argparse.Namespace) -> int:
    if args.k < 1:
        raise _error(f"--k must be >= 1, got {args.k}")
    out = check_out_path(args.out)
    cam = _intrinsics_from_args(args)
    extrinsics = None if args.extrinsics is None else read_extrinsics(args.extrinsics)
    if extrinsics is not None and cam is None:
        raise _error("--extrinsics needs the camera intrinsics too: add --intrinsics FILE or --fx --fy --cx --cy")
    depth, scale = read_depth_scaled(args.depth, scale=_scale(args))
    if cam is not None:
        check_intrinsics(cam, depth.shape)
    box = _crop_box(depth.shape, args.crop)
    arch, params, weights = network_from_args(args.weights, args.arch)  # packaged: gg/weights/MODEL_CARD.md

    from gg.data.rect import grasps_to_corners

    inference = frame_inference(args, depth, box)
    if not math.isfinite(inference["threshold"]):
        raise _error(f"--threshold must be a finite number, got {inference['threshold']}")
    pred = predict_frame(arch, params, depth, box, k=args.k, scale=inference["scale"], tta=inference["tta"],
                         threshold=inference["threshold"])
    frame = None if cam is None else ("camera_optical" if extrinsics is None else "world")
    poses = None if cam is None else standard_poses(depth, pred.grasps, cam, extrinsics)
    result = {"schema": SCHEMA, "image": str(args.depth), "shape": list(depth.shape), "depth_scale_m": scale,
              "crop": list(box), "pad": list(pred.pad), "net_input_shape": list(pred.net_shape),
              "inference": inference,
              "arch": arch.name or str(arch), "weights": weights, "frame": frame,
              "intrinsics": None if cam is None else cam._asdict(),
              "extrinsics": None if extrinsics is None else extrinsics.tolist(),
              "grasps": grasps_json(pred.grasps, poses, frame)}
    corners = np.asarray(grasps_to_corners(pred.grasps))[np.asarray(pred.grasps.valid)]
    write_overlay(out, depth, pred.quality, corners)
    result["overlay"] = str(out)
    print(strict_json(result, indent=2))
    return 0


# ----------------------------------------------------------------------------- train

def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="HDF5 dataset (gg.data.h5 format)")
    p.add_argument("--arch", default="ggcnn", help="architecture name (default ggcnn)")
    p.add_argument("--epochs", type=int, required=True)
    p.add_argument("--out", required=True, help="run folder; an existing run there is resumed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--augment", action="store_true", help="random rotation/zoom per example (gg.data.augment)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--init-from", default="", metavar="PATH_OR_NAME",
                   help="fine-tune: start from these weights instead of a fresh init: a gg .msgpack checkpoint, a "
                        "Keras GG-CNN .hdf5, or a model name (rss: the published RSS 2018 GG-CNN from "
                        "shared/weights; ggcnn, ggcnn_plus: the shipped weights). Their architecture must be "
                        "--arch's (default ggcnn; it is never taken from the weights)")
    p.add_argument("--allow-changed", default="", metavar="NAME,...",
                   help="resume although these settings differ from the stored run's (data_digest: the dataset's "
                        "content; init_from, init_digest: the start weights' name or path and content)")


def _train(args: argparse.Namespace) -> int:
    from gg.nets.train import TrainConfig, train

    if args.epochs < 1 or args.batch_size < 1:
        raise _error(f"--epochs and --batch-size must be >= 1, got {args.epochs} and {args.batch_size}")
    if not Path(args.data).is_file():
        raise _error(f"dataset not found: {args.data}")
    config = TrainConfig(data=args.data, out_dir=args.out, arch=args.arch, epochs=args.epochs, seed=args.seed,
                         batch_size=args.batch_size, augment=args.augment, init_from=args.init_from)
    config.resolved_arch()  # unknown names fail before any work
    from gg.progress import emit

    allow = [n.strip() for n in args.allow_changed.split(",") if n.strip()]
    # a NaN metric is null: valid JSON
    ck = train(config, callback=lambda m: emit(strict_json(m)), progress=not args.no_progress, allow_changed=allow)
    print(strict_json({"out": args.out, "epoch": ck.meta["epoch"], "best_val_iou": ck.meta.get("best_val_iou")}))
    return 0


# ----------------------------------------------------------------------------- import-keras

def _import_keras_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="Keras HDF5 GG-CNN model, e.g. ggcnn_rss_epoch29.hdf5")
    p.add_argument("--out", required=True, help="checkpoint to write (.msgpack)")


def _import_keras(args: argparse.Namespace) -> int:
    from gg.nets import count_params
    from gg.nets.checkpoint import save_checkpoint
    from gg.nets.weights import load_keras_weights

    src = Path(args.file)
    arch, params = load_keras_weights(src)
    meta = {"source": src.name, "source_sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
            "imported_by": "gg import-keras"}
    out = save_checkpoint(args.out, arch=arch, params=params, meta=meta)
    print(json.dumps({"out": str(out), "arch": arch.name or str(arch), "params": count_params(params),
                      "bytes": out.stat().st_size}))
    return 0


register("predict", "predict grasps on one depth image, print JSON, write an overlay picture",
         _predict_args, _predict)


# ----------------------------------------------------------------------------- predict6d

SCHEMA_6D = "gg.predict6d/1"


def _predict6d_args(p: argparse.ArgumentParser) -> None:
    _add_depth_args(p)
    _add_intrinsics_args(p, "all four, or --intrinsics FILE: required")
    pose = p.add_mutually_exclusive_group()
    pose.add_argument("--extrinsics", metavar="FILE", help="JSON 4x4 camera-to-world transform (metres); the "
                                                           "pose is then in the world frame")
    pose.add_argument("--camera-elevation", type=float, metavar="DEG",
                      help="the camera looks DEG below the horizon (90 = straight down), no roll: the pose is in "
                           "the table frame (z up, origin where the optical axis meets the table)")
    pose.add_argument("--table-auto", action="store_true",
                      help="recover the camera pose from the table plane (RANSAC fit): the pose is in the table "
                           "frame; default without any of these three: the camera optical frame")
    p.add_argument("--camera-height", type=float, metavar="M",
                   help="with --camera-elevation: camera height above the table, metres (default: from the "
                        "table plane fit)")
    _add_weights_args(p)
    p.add_argument("--view", choices=("entropy", "mass", "front", "side", "top"), default="entropy",
                   help="view selection: entropy (default, thesis Eq. 4.5) or mass score, or force one view")
    p.add_argument("--k", type=int, default=5, help="candidates tried in the chosen view, best first (default 5)")
    p.add_argument("--view-size", type=int, default=300, help="synthetic view side, pixels (default 300)")
    p.add_argument("--padding", type=int, help="synthetic view padding, pixels (default: the shipped weights', "
                   "gg.ortho.SHIPPED_PADDING; the thesis used 80, Eq. 4.4)")
    p.add_argument("--seed", type=int, default=0, help="RANSAC seed (same seed, same result)")
    p.add_argument("--out", required=True, help="overlay picture to write (.png): the input with the grasp and "
                                                "the three views with their scores; its folder must exist")


def _vector(x) -> list:
    return np.asarray(x, np.float64).tolist()


def _predict6d(args: argparse.Namespace) -> int:
    if args.k < 1:
        raise _error(f"--k must be >= 1, got {args.k}")
    if args.camera_height is not None and args.camera_elevation is None:
        raise _error("--camera-height goes with --camera-elevation; give both, or use --table-auto / --extrinsics")
    out = check_out_path(args.out)
    cam = _intrinsics_from_args(args)
    if cam is None:
        raise _error("gg predict6d needs the camera intrinsics: add --intrinsics FILE or --fx --fy --cx --cy")
    depth, scale = read_depth_scaled(args.depth, scale=_scale(args))
    check_intrinsics(cam, depth.shape)
    extrinsics = None if args.extrinsics is None else read_extrinsics(args.extrinsics)
    arch, params, weights = network_from_args(args.weights, args.arch)

    import jax

    from gg.geometry import Intrinsics
    from gg.ortho import SHIPPED_PADDING, STATUS_NAMES, VIEW_NAMES, OrthoSettings
    from gg.predict6d import (camera_height_m, elevation_extrinsics, predict_6dof_frame, table_extrinsics,
                              write_views_overlay)

    k = Intrinsics(cam.fx, cam.fy, cam.cx, cam.cy)
    key = jax.random.key(args.seed)
    settings = OrthoSettings(size=args.view_size)
    if args.table_auto:
        extrinsics, frame, source = table_extrinsics(depth, k, key, settings), "table", "table-auto"
    elif args.camera_elevation is not None:
        height = args.camera_height if args.camera_height is not None else camera_height_m(depth, k, key, settings)
        extrinsics, frame = elevation_extrinsics(args.camera_elevation, height), "table"
        source = f"camera-elevation {args.camera_elevation:g} deg, height {height:.4g} m" + (
            "" if args.camera_height is not None else " (table plane fit)")
    elif extrinsics is not None:
        frame, source = "world", str(args.extrinsics)
    else:
        extrinsics, frame, source = np.eye(4), "camera_optical", None
    padding = SHIPPED_PADDING if args.padding is None else args.padding
    pred = predict_6dof_frame(arch, params, depth, k, extrinsics, key, view=args.view, k=args.k,
                              padding=padding, view_size=args.view_size)
    r = pred.result
    grasps = []
    if pred.ok:
        c = int(r.choice)
        item = {"view": VIEW_NAMES[int(r.view)], "row": int(r.grasps.row[c]), "col": int(r.grasps.col[c]),
                "angle_rad": float(r.grasps.angle[c]), "width_px": float(r.grasps.width_px[c]),
                "quality": float(r.grasps.quality[c]), "clearance_m": float(r.clearance[c])}
        item.update({f: (_vector(v) if np.ndim(v) else float(v)) for f, v in pred.pose.items()})
        item["frame"] = frame
        grasps.append(item)
    result = {"schema": SCHEMA_6D, "image": str(args.depth), "shape": list(depth.shape), "depth_scale_m": scale,
              "arch": arch.name or str(arch), "weights": weights, "frame": frame, "extrinsics_source": source,
              "intrinsics": cam._asdict(), "extrinsics": _vector(extrinsics),
              "status": pred.status, "status_code": int(r.status), "status_names": list(STATUS_NAMES),
              "view_selection": args.view, "view": VIEW_NAMES[int(r.view)],
              "scores": dict(zip(VIEW_NAMES, _vector(r.scores))),
              "entropy": dict(zip(VIEW_NAMES, _vector(r.entropy))), "mass": dict(zip(VIEW_NAMES, _vector(r.mass))),
              "view_size": args.view_size, "padding": padding, "pixel_size_m": float(r.pixel_size),
              "n_object_points": int(r.n_object), "plane_normal": _vector(r.plane_normal),
              "object_to_frame": _vector(r.object_to_world), "seed": args.seed, "grasps": grasps}
    write_views_overlay(out, depth, pred, k, extrinsics)
    result["overlay"] = str(out)
    print(strict_json(result, indent=2))
    return 0


register("predict6d", "6-DoF grasp on one depth frame by the orthographic pipeline (table plane, three views); "
         "print JSON, write an overlay picture",
         _predict6d_args, _predict6d)
register("train", "train a grasp network on an HDF5 dataset (resumes automatically)", _train_args, _train)
register("import-keras", "convert a Keras GG-CNN HDF5 file to a gg checkpoint", _import_keras_args, _import_keras)


# ----------------------------------------------------------------------------- ensemble

def _ensemble_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("members", nargs="+", metavar="CHECKPOINT", help="gg checkpoints (.msgpack) of one architecture")
    p.add_argument("--out", required=True, help="ensemble checkpoint to write (.msgpack)")
    p.add_argument("--average", action="store_true",
                   help="write one network, the members' mean weights (epoch checkpoints of one training run), "
                        "instead of an ensemble")


def _ensemble(args: argparse.Namespace) -> int:
    from gg.nets import count_params, ensemble
    from gg.nets.checkpoint import load_checkpoint, save_checkpoint

    out = check_out_path(args.out, suffixes=(".msgpack",), kind="checkpoint")
    cks = [load_checkpoint(p) for p in args.members]
    for p, ck in zip(args.members, cks):
        if ensemble.members(ck.arch, ck.params):
            raise _error(f"{p} is already an ensemble; list its member checkpoints instead")
        if ck.arch != cks[0].arch:
            raise _error(f"{p} is a {ck.arch.name or ck.arch}, {args.members[0]} a {cks[0].arch.name or cks[0].arch}: "
                         "an ensemble's members share one architecture")
    params = (ensemble.average if args.average else ensemble.stack)([ck.params for ck in cks])
    meta = {"made_by": "gg ensemble --average" if args.average else "gg ensemble", "members": [
        {"source": str(p), "sha256": hashlib.sha256(Path(p).read_bytes()).hexdigest(), "meta": ck.meta,
         "config": ck.config}
        for p, ck in zip(args.members, cks)]}
    save_checkpoint(out, arch=cks[0].arch, params=params, meta=meta)
    print(json.dumps({"out": str(out), "arch": cks[0].arch.name or str(cks[0].arch), "members": len(cks),
                      "kind": "average" if args.average else "ensemble",
                      "params_per_member": count_params(cks[0].params), "bytes": out.stat().st_size}))
    return 0


register("ensemble", "stack gg checkpoints of one architecture into one ensemble checkpoint (their mean maps), "
         "or --average their weights into one network",
         _ensemble_args, _ensemble)


# ----------------------------------------------------------------------------- convert

def _convert_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=("cornell", "jacquard"), help="the source dataset's format")
    p.add_argument("src", help="the dataset folder (searched recursively: Cornell pcd*cpos.txt, Jacquard "
                               "*_grasps.txt with *_perfect_depth.tiff beside each)")
    p.add_argument("dst", help="HDF5 dataset to write (.h5), the input of gg train and gg search; an "
                               "interrupted conversion to the same file resumes")
    p.add_argument("--size", type=int, default=300, help="output image side, pixels (default 300)")
    p.add_argument("--max-rects", type=int, help="rectangles stored per image (default: the most in the folder)")
    p.add_argument("--source", choices=("pcd", "tiff"), default="pcd",
                   help="Cornell depth from the point clouds (pcd, default) or GG-CNN's pcdXXXXd.tiff (range)")
    p.add_argument("--depth", choices=("z", "range"), default="z",
                   help="Cornell point-cloud depth: z-depth of the fitted camera (default) or the original's range")
    p.add_argument("--crop", choices=("center", "gt"), default="center",
                   help="Cornell crop: image centre (default) or the original's ground-truth centre (leaks labels)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _convert(args: argparse.Namespace) -> int:
    if not 8 <= args.size <= 4096:
        raise _error(f"--size must be in [8, 4096] pixels, got {args.size}")
    if args.max_rects is not None and args.max_rects < 1:
        raise _error(f"--max-rects must be >= 1, got {args.max_rects}")
    dst = check_out_path(args.dst, "DST", (".h5", ".hdf5"), "dataset file")
    if not Path(args.src).is_dir():
        raise _error(f"{args.dataset} folder not found: {args.src}")
    from gg.data.convert import convert_cornell, convert_jacquard
    from gg.data.h5 import read_dataset

    command = (f"gg convert {args.dataset} {args.src} {args.dst} --size {args.size}"
               + ("" if args.max_rects is None else f" --max-rects {args.max_rects}")
               + (f" --source {args.source} --depth {args.depth} --crop {args.crop}" if args.dataset == "cornell"
                  else ""))
    progress = not args.no_progress
    if args.dataset == "cornell":
        if args.source == "tiff" and args.depth != "z":
            raise _error("--depth applies to --source pcd only (GG-CNN's TIFFs hold the range)")
        out = convert_cornell(args.src, dst, size=args.size, crop=args.crop, source=args.source, depth=args.depth,
                              max_rects=args.max_rects, command=command, progress=progress)
    else:
        out = convert_jacquard(args.src, dst, size=args.size, max_rects=args.max_rects, command=command,
                               progress=progress)
    ds = read_dataset(out)
    print(json.dumps({"out": str(out), "dataset": args.dataset, "images": int(len(ds.depth)),
                      "shape": list(ds.depth.shape[1:]), "max_rects": int(ds.rects.shape[1]),
                      "bytes": out.stat().st_size}))
    return 0


register("convert", "convert a Cornell or Jacquard folder into a gg HDF5 dataset (for gg train / gg search)",
         _convert_args, _convert)


# ----------------------------------------------------------------------------- export

def _export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("format", choices=("onnx",), help="export format")
    _add_weights_args(p)
    p.add_argument("--out", required=True, help="model file to write (.onnx); its folder must exist")
    p.add_argument("--size", type=int, nargs=2, default=(300, 300), metavar=("H", "W"),
                   help="input height and width, pixels, fixed in the graph (default 300 300; multiples of the "
                        "network's stride)")
    p.add_argument("--batch", type=int, help="fixed batch size (default: dynamic)")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime parity check")
    p.epilog = ("The graph is the network (input net_input (B, H, W, 1): preprocessed depth; outputs quality, cos2, "
                "sin2, width (B, H, W)); the batch is dynamic unless --batch, H and W are fixed. Post-processing "
                "(hole filling, smoothing, peaks) is not in the graph: see docs/onnx.md. Needs pip install "
                "'gg[onnx]'.")


def _export(args: argparse.Namespace) -> int:
    out = check_out_path(args.out, suffixes=(".onnx",), kind="model file")
    if args.batch is not None and args.batch < 1:
        raise _error(f"--batch must be >= 1, got {args.batch}")
    arch, params, weights = network_from_args(args.weights, args.arch)
    from gg.nets.scale import stride_multiple

    h, w = args.size
    m = stride_multiple(arch)
    if h < m or w < m or h % m or w % m:
        raise _error(f"--size {h} {w}: {arch.name or 'this network'} needs multiples of {m} pixels (e.g. 300 300, "
                     "480 636)")

    from gg.export import PARITY_TOL, export_onnx, parity, sample_input

    export_onnx(arch, params, out, height=h, width=w, batch=args.batch, opset=args.opset)
    result = {"out": str(out), "format": "onnx", "arch": arch.name or str(arch), "weights": weights,
              "input": {"name": "net_input", "shape": ["B" if args.batch is None else args.batch, h, w, 1]},
              "outputs": ["quality", "cos2", "sin2", "width"], "opset": args.opset, "bytes": out.stat().st_size}
    if not args.no_check:
        x = sample_input(h, w, batch=2 if args.batch is None else args.batch)
        err = parity(arch, params, out, x)
        result["parity_max_abs"] = err
        result["parity_batch"] = int(x.shape[0])
        if not err <= PARITY_TOL:
            raise _error(f"the exported model differs from JAX by {err:.3g} > {PARITY_TOL:g} (written to {out}); "
                         "report it with the jax2onnx and onnxruntime versions")
    print(strict_json(result))
    return 0


register("export", "export a grasp network to ONNX (pip install 'gg[onnx]'), checked against onnxruntime",
         _export_args, _export)


# ----------------------------------------------------------------------------- samples

def _samples_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--copy", metavar="DIR",
                   help="copy the sample files into DIR (created if missing; the Cornell folder as DIR/cornell)")


def _samples(args: argparse.Namespace) -> int:
    import gg.samples as samples

    files = samples.files() if args.copy is None else samples.copy_to(args.copy)
    for f in files:
        print(f)
    return 0


register("samples", "list the shipped samples rendered by gg's simulator (depth frames with their intrinsics, a "
         "Cornell-format folder), or --copy them to a folder",
         _samples_args, _samples)


def _search_args(p: argparse.ArgumentParser) -> None:
    from gg.search.cli import add_search_args
    add_search_args(p)


def _search(args: argparse.Namespace) -> int | None:
    from gg.search.cli import run_search_cli
    return run_search_cli(args)


register("search", "grow a start model by Net2Net operators and beam search (resumes automatically)",
         _search_args, _search)


def _demo_args(p: argparse.ArgumentParser) -> None:
    from gg.demo import add_demo_args
    add_demo_args(p)


def _demo(args: argparse.Namespace) -> int:
    from gg.demo import run_demo_cli
    return run_demo_cli(args)


register("demo", "grasp eight unseen objects in the simulator and report each verdict (CPU, about 30 s)",
         _demo_args, _demo)


# ----------------------------------------------------------------------------- main

class _VersionAction(argparse.Action):
    """`--version`: print `gg <version>` on stdout and exit (the version is looked up only then)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"gg {version()}")
        parser.exit()


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The `gg` parser. `only`: declare the options of that subcommand alone (the others get
    their help line only, so that `gg --help` imports nothing heavy); None declares them all."""
    parser = argparse.ArgumentParser(prog="gg", description="Grasp detection from depth images (JAX).")
    parser.add_argument("--version", action=_VersionAction, help="print the gg version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        if only is None or name == only:
            cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def _command_of(argv: list[str]) -> str:
    """The subcommand named in argv: its first word not starting with '-' ('' if none).
    The top-level options (--help, --version) take no value, so that word is the command."""
    return next((a for a in argv if not a.startswith("-")), "")


def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg if _is_gg_error(e) else f"{type(e).__name__}: {msg}"


def _bug_line(e: BaseException, command: str) -> str:
    """The one line printed for an exception that is not a GGError or an OSError: a bug to report."""
    msg = " ".join(str(e).split())[:300]
    where = f"gg {command}" if command else "gg"
    return (f"internal error in {where} ({type(e).__name__}{': ' + msg if msg else ''}); this is a bug in gg "
            f"{version()}, not bad input: please report it to gg's maintainers with the command line and this "
            "message (GG_TRACEBACK=1 prints the traceback)")


def _stdout_to_devnull() -> None:
    # After a broken pipe, Python's exit-time flush of stdout would fail again and print
    # "Exception ignored ... BrokenPipeError": point the descriptor at /dev/null instead.
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # a replaced stdout (tests) has no descriptor
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def _print_error(message: str) -> None:
    try:
        print(f"gg: error: {message}", file=sys.stderr, flush=True)
    except OSError:  # stderr itself is gone (e.g. `2>&1 | head`): nothing left to tell
        pass


def _main(argv: list[str]) -> int:
    parser = build_parser(only=_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse already printed "gg: error: ...", the help or the version
        sys.stdout.flush()
        return int(e.code or 0)
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows up here, inside the handlers below
        return code
    except BrokenPipeError:
        raise
    except Exception as e:  # pylint: disable=broad-except
        if _is_gg_error(e) or isinstance(e, OSError):  # bad input, or a file the system refused
            _print_error(_one_line(e))
            return 2
        _print_error(_bug_line(e, _command_of(argv)))  # anything else is a bug of gg, not bad input
        if os.environ.get("GG_TRACEBACK"):
            traceback.print_exc()
        return 1


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `gg` script; returns the exit code (0 ok, 1 a bug of gg, 2 bad input, 130
    interrupted).

    Bad input (a `GGError`), an OS error (a missing output folder, a full disk) or a reader that
    closed the pipe early (`gg predict ... | head -c1`) end with one line `gg: error: ...` on stderr
    and code 2, never a traceback. Any other exception is a bug, not bad input: one line
    `gg: error: internal error in gg COMMAND (...)` asking for a report, and code 1
    (`GG_TRACEBACK=1` also prints the traceback).
    """
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    try:
        return _main(argv)
    except BrokenPipeError:
        _stdout_to_devnull()
        _print_error("the output pipe was closed before gg finished writing (broken pipe); "
                     "let the reader take the whole output, or write it to a file")
        return 2
    except KeyboardInterrupt:
        print("gg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
