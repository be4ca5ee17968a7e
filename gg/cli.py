"""The `gg` command line: thin wrappers that parse, call library functions and print.

Subcommands live in `COMMANDS` (name -> Command(help, add_arguments, run)); a new one is
added with `register(name, help, add_arguments, run)` before `main` builds the parser.
Bad input ends with one line `gg: error: ...` on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from gg.types import GGError


class Command(NamedTuple):
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int | None]


COMMANDS: dict[str, Command] = {}


def register(name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None],
             run: Callable[[argparse.Namespace], int | None]) -> None:
    """Add a subcommand: `add_arguments(subparser)` declares its options, `run(args)` does the work."""
    COMMANDS[name] = Command(help, add_arguments, run)


# ----------------------------------------------------------------------------- depth input

DEPTH_SUFFIXES = (".npy", ".png", ".tif", ".tiff", ".exr")
MAX_PLAUSIBLE_DEPTH_M = 20.0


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
    raise GGError(f"{path}: EXR has channels {sorted(channels)}; expected one depth channel (Z, Y, R or depth)")


def read_depth(path: str | Path, *, scale: float = 1.0) -> np.ndarray:
    """Read a depth image and convert it to metres.

    Args:
      path: .npy, .png (8/16-bit), .tif/.tiff or .exr file holding one (H, W) channel.
      scale: metres per stored unit (1 for metres, 0.001 for millimetres).

    Returns:
      (H, W) float32 depth in metres; holes (0 or non-finite) become NaN.

    Raises:
      GGError: missing/unreadable file, unknown suffix, not one channel, no valid pixel,
        or a median depth above 20 m (almost surely millimetres read as metres).
    """
    path = Path(path)
    if not path.is_file():
        raise GGError(f"depth image not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in DEPTH_SUFFIXES:
        raise GGError(f"{path}: unsupported depth format {suffix!r}; use one of {', '.join(DEPTH_SUFFIXES)}")
    try:
        if suffix == ".npy":
            raw = np.load(path, allow_pickle=False)
        elif suffix in (".tif", ".tiff"):
            import tifffile
            raw = tifffile.imread(path)
        elif suffix == ".exr":
            raw = _read_exr(path)
        else:
            import imageio.v3 as iio
            with warnings.catch_warnings():  # imageio's plugin probing warns about legacy plugins
                warnings.simplefilter("ignore", DeprecationWarning)
                raw = iio.imread(path, plugin="pillow") if suffix == ".png" else iio.imread(path)
    except Exception as e:  # readers raise many types (ValueError, OSError, plugin errors)
        if isinstance(e, GGError):
            raise
        detail = " ".join(str(e).split())[:200]  # readers' messages span lines
        raise GGError(f"cannot read depth image {path}: {type(e).__name__}: {detail}") from None
    raw = np.asarray(raw)
    if raw.ndim == 3 and raw.shape[-1] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise GGError(f"{path}: depth image must be a single channel (H, W), got shape {raw.shape}")
    if not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
        raise GGError(f"{path}: depth image has non-numeric dtype {raw.dtype}")
    depth = raw.astype(np.float32) * np.float32(scale)
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    valid = np.isfinite(depth)
    if not valid.any():
        raise GGError(f"{path}: no valid depth pixel (all NaN, zero or negative)")
    median = float(np.median(depth[valid]))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        raise GGError(f"{path}: median depth {median:.4g} m looks like millimetres, pass --units mm (or --scale)")
    return depth


def _scale(args: argparse.Namespace) -> float:
    if args.scale is not None:
        if not (args.scale > 0 and math.isfinite(args.scale)):
            raise GGError(f"--scale must be a positive number of metres per unit, got {args.scale}")
        return args.scale
    return {"m": 1.0, "mm": 1e-3}[args.units]


# ----------------------------------------------------------------------------- weights

def _load_keras(path: Path):
    from gg.nets import load_keras

    try:
        return load_keras(path)
    except (KeyError, IndexError, TypeError) as e:  # an HDF5 file whose model config is not a GG-CNN chain
        raise GGError(f"{path} is not a Keras GG-CNN model file ({type(e).__name__}: {e})") from None


def load_weights(path: str | Path, arch_name: str | None = None):
    """(arch, params) from a gg `.msgpack` checkpoint or a Keras `.hdf5`/`.h5` file.

    Raises GGError when the file is missing or unreadable, or when `arch_name` is given and
    the weights do not fit that architecture.
    """
    from gg.checkpoint import load_checkpoint
    from gg.nets import check_params, get_arch

    path = Path(path)
    if not path.is_file():
        raise GGError(f"weights file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".msgpack":
        arch, params = load_checkpoint(path)[:2]
    elif suffix in (".hdf5", ".h5"):
        arch, params = _load_keras(path)
    else:
        raise GGError(f"{path}: unknown weights format {suffix!r} (expected .msgpack or .hdf5)")
    if arch_name is not None:
        want = get_arch(arch_name)
        check_params(want, params)
        if (want.layers, want.head_kernel, want.head_padding) != (arch.layers, arch.head_kernel, arch.head_padding):
            raise GGError(f"weights in {path} are for architecture {arch}, not {want.name} ({want})")
        arch = want
    return arch, params


# ----------------------------------------------------------------------------- predict

def _predict_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("depth", help="depth image: .npy, .png (16-bit), .tif/.tiff or .exr")
    units = p.add_mutually_exclusive_group()
    units.add_argument("--scale", type=float, help="metres per stored unit (e.g. 0.001 for millimetres)")
    units.add_argument("--units", choices=("m", "mm"), default="m", help="units of the stored depth (default m)")
    p.add_argument("--weights", help="gg checkpoint (.msgpack) or Keras GG-CNN (.hdf5); default: the packaged sim-trained weights of --arch (ggcnn_plus)")
    p.add_argument("--arch", help="check the weights against this architecture name (e.g. ggcnn)")
    p.add_argument("--k", type=int, default=1, help="number of grasps (top-k quality peaks, default 1)")
    p.add_argument("--crop", type=int, help="run on the centred SIZE x SIZE crop (e.g. 300 for a 480x640 camera)")
    for name in ("fx", "fy", "cx", "cy"):
        p.add_argument(f"--{name}", type=float, help="camera intrinsics in pixels (all four for metric poses)")
    p.add_argument("--out", required=True, help="overlay picture to write (.png)")


def _grasps_json(grasps) -> list[dict]:
    g = {f: np.asarray(v) for f, v in grasps._asdict().items()}
    return [{"row": int(g["row"][i]), "col": int(g["col"][i]), "angle_rad": float(g["angle"][i]),
             "width_px": float(g["width_px"][i]), "quality": float(g["quality"][i])}
            for i in range(g["valid"].shape[0]) if bool(g["valid"][i])]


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


def _crop_box(shape: tuple[int, int], size: int | None) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the centred square crop, or the whole image."""
    h, w = shape
    if size is None:
        return 0, 0, h, w
    if not 0 < size <= min(h, w):
        raise GGError(f"--crop {size} does not fit the {h}x{w} image")
    return (h - size) // 2, (w - size) // 2, size, size


def _predict(args: argparse.Namespace) -> int:
    intr = [args.fx, args.fy, args.cx, args.cy]
    if any(v is not None for v in intr) and not all(v is not None for v in intr):
        raise GGError("give all four intrinsics --fx --fy --cx --cy, or none")
    if args.k < 1:
        raise GGError(f"--k must be >= 1, got {args.k}")
    depth = read_depth(args.depth, scale=_scale(args))
    if args.weights is None:  # the packaged sim-trained weights (gg/weights/MODEL_CARD.md)
        from gg.nets.pretrained import load_pretrained
        arch, params = load_pretrained(args.arch or "ggcnn_plus")
    else:
        arch, params = load_weights(args.weights, args.arch)
    top, left, ch, cw = _crop_box(depth.shape, args.crop)

    from gg.data.rect import grasps_to_corners
    from gg.nets.postprocess import find_grasps, predict_maps

    # One network pass: predict_grasp == find_grasps(predict_maps(...)).
    maps = predict_maps(arch, params, depth[top:top + ch, left:left + cw])
    grasps = find_grasps(maps, k=args.k)
    grasps = grasps._replace(row=grasps.row + top, col=grasps.col + left)  # full-image pixels
    result = {"image": str(args.depth), "shape": list(depth.shape), "crop": [top, left, ch, cw],
              "arch": arch.name or str(arch), "weights": str(args.weights), "grasps": _grasps_json(grasps)}
    if all(v is not None for v in intr):
        result["poses"] = _poses_json(depth, grasps, intr)
    quality = np.full(depth.shape, np.nan, np.float32)
    quality[top:top + ch, left:left + cw] = np.asarray(maps.quality)
    corners = np.asarray(grasps_to_corners(grasps))[np.asarray(grasps.valid)]
    write_overlay(args.out, depth, quality, corners)
    result["overlay"] = str(args.out)
    print(json.dumps(result, indent=2))
    return 0


def _poses_json(depth: np.ndarray, grasps, intr: list[float]) -> list[dict]:
    import jax

    from gg.geometry import Intrinsics
    from gg.nets.pose import grasps_to_poses
    from gg.nets.postprocess import fill_holes, invalid_mask

    def poses(d, grasps, intr):
        d = fill_holes(d, invalid_mask(d))  # a grasp on a hole pixel still gets a depth
        return grasps_to_poses(d, grasps, intr)

    pose = jax.jit(poses)(depth, grasps, Intrinsics(*intr))
    fields = {f: np.asarray(v) for f, v in pose._asdict().items()}
    return [{f: (v[i].tolist() if v[i].ndim else float(v[i])) for f, v in fields.items()}
            for i in np.flatnonzero(np.asarray(grasps.valid))]


# ----------------------------------------------------------------------------- train

def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="HDF5 dataset (gg.data.h5 format)")
    p.add_argument("--arch", default="ggcnn", help="architecture name (default ggcnn)")
    p.add_argument("--epochs", type=int, required=True)
    p.add_argument("--out", required=True, help="run folder; an existing run there is resumed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--augment", action="store_true", help="random rotation/zoom per example (gg.data.augment)")


def _train(args: argparse.Namespace) -> int:
    from gg.nets.train import TrainConfig, train

    if args.epochs < 1 or args.batch_size < 1:
        raise GGError(f"--epochs and --batch-size must be >= 1, got {args.epochs} and {args.batch_size}")
    if not Path(args.data).is_file():
        raise GGError(f"dataset not found: {args.data}")
    config = TrainConfig(data=args.data, out_dir=args.out, arch=args.arch, epochs=args.epochs, seed=args.seed,
                         batch_size=args.batch_size, augment=args.augment)
    config.resolved_arch()  # unknown names fail before any work
    ck = train(config, callback=lambda m: print(json.dumps(m), flush=True))
    print(json.dumps({"out": args.out, "epoch": ck.meta["epoch"], "best_val_iou": ck.meta.get("best_val_iou")}))
    return 0


# ----------------------------------------------------------------------------- import-keras

def _import_keras_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="Keras HDF5 GG-CNN model, e.g. ggcnn_rss_epoch29.hdf5")
    p.add_argument("--out", required=True, help="checkpoint to write (.msgpack)")


def _import_keras(args: argparse.Namespace) -> int:
    from gg.checkpoint import save_checkpoint
    from gg.nets import count_params

    src = Path(args.file)
    arch, params = _load_keras(src)
    meta = {"source": src.name, "source_sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
            "imported_by": "gg import-keras"}
    out = save_checkpoint(args.out, arch=arch, params=params, meta=meta)
    print(json.dumps({"out": str(out), "arch": arch.name or str(arch), "params": count_params(params),
                      "bytes": out.stat().st_size}))
    return 0


register("predict", "predict grasps on one depth image, print JSON, write an overlay picture",
         _predict_args, _predict)
register("train", "train a grasp network on an HDF5 dataset (resumes automatically)", _train_args, _train)
register("import-keras", "convert a Keras GG-CNN HDF5 file to a gg checkpoint", _import_keras_args, _import_keras)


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


register("demo", "grasp an unseen object seen from an off-nadir camera in the simulator (CPU, < 3 min)",
         _demo_args, _demo)


# ----------------------------------------------------------------------------- main

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gg", description="Grasp detection from depth images (JAX).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg if isinstance(e, GGError) else f"{type(e).__name__}: {msg}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `gg` script; returns the exit code (0 ok, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse already printed "gg: error: ..." or the help
        return int(e.code or 0)
    try:
        return int(args._run(args) or 0)
    except (GGError, OSError, ValueError) as e:
        print(f"gg: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
