"""gg's own grasp dataset format (HDF5), a resumable writer, and export to the Jacquard format.

Layout of a dataset file (format "gg-grasp-dataset", version 1):

    /depth          (N, H, W) float32   depth, metres (z-depth unless the provenance says otherwise)
    /rects          (N, R, 4, 2) float32  grasp rectangle corners, [row, col] pixels, corner order
                                         0 -> 1 along the gripper opening (see gg.data.rect)
    /rect_valid     (N, R) bool          False for padding rows of /rects
    /ids            (N,) str             per-image id (e.g. source file prefix or scene index)
    /object_names   (N,) str             object(s) in the image, "" when unknown
    /seeds          (N,) int64           per-image generator seed, -1 when none
    attributes:     format, format_version, source, generator, command, created (ISO 8601, UTC),
                    gg_version, and `meta`: the whole provenance dict as JSON.

Files are written to a temporary name and moved into place with os.replace, so a reader never
sees a half-written file. Long jobs use `DatasetWriter`: every `append` stores its chunk as one
atomic file in `<path>.parts/`; after an interruption a new writer on the same path continues
after the last complete chunk, and `finalize` assembles the HDF5 file.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import shutil
from pathlib import Path
from typing import NamedTuple, Sequence

import h5py
import numpy as np
import tifffile

from gg.data.jacquard import write_jacquard_grasps
from gg.io import commit_tmp, unique_tmp
from gg.types import GGError

FORMAT = "gg-grasp-dataset"
FORMAT_VERSION = 1
_STANDARD_ATTRS = ("source", "generator", "command")


class Dataset(NamedTuple):
    """A grasp dataset in memory (see the module docstring for units and frames).

    depth: (N, H, W) float32, metres.
    rects: (N, R, 4, 2) float32, [row, col] pixels.
    rect_valid: (N, R) bool.
    ids, object_names: (N,) str arrays.
    seeds: (N,) int64.
    meta: provenance dict (source, generator, command, created, gg_version, ...).
    """

    depth: np.ndarray
    rects: np.ndarray
    rect_valid: np.ndarray
    ids: np.ndarray
    object_names: np.ndarray
    seeds: np.ndarray
    meta: dict


def _gg_version() -> str:
    try:
        return importlib.metadata.version("gg")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _full_meta(meta: dict | None) -> dict:
    meta = dict(meta or {})
    for key in _STANDARD_ATTRS:
        meta.setdefault(key, "")
    meta.setdefault("created", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    meta.setdefault("gg_version", _gg_version())
    try:
        json.dumps(meta)
    except TypeError as e:
        raise GGError(f"dataset meta must be JSON-serialisable: {e}") from None
    return meta


def _check_chunk(depth, rects, rect_valid, ids, object_names, seeds, *, shape=None, max_rects=None):
    """Validates one chunk of images and pads its rectangles to `max_rects`."""
    depth = np.asarray(depth, np.float32)
    rects = np.asarray(rects, np.float32)
    rect_valid = np.asarray(rect_valid, bool)
    if depth.ndim != 3:
        raise GGError(f"depth must be (N, H, W) metres, got shape {depth.shape}")
    n = depth.shape[0]
    if shape is not None and depth.shape[1:] != tuple(shape):
        raise GGError(f"depth images must be {tuple(shape)}, got {depth.shape[1:]}")
    if rects.ndim != 4 or rects.shape[0] != n or rects.shape[2:] != (4, 2):
        raise GGError(f"rects must be (N={n}, R, 4, 2), got shape {rects.shape}")
    if rect_valid.shape != rects.shape[:2]:
        raise GGError(f"rect_valid must be {rects.shape[:2]}, got shape {rect_valid.shape}")
    if not np.all(np.isfinite(rects[rect_valid])):
        raise GGError("valid rectangles hold NaN or infinite corners")
    if max_rects is not None:
        if rects.shape[1] > max_rects:
            if rect_valid[:, max_rects:].any():
                raise GGError(f"an image has more than max_rects={max_rects} valid rectangles")
            rects, rect_valid = rects[:, :max_rects], rect_valid[:, :max_rects]
        pad = max_rects - rects.shape[1]
        rects = np.pad(rects, ((0, 0), (0, pad), (0, 0), (0, 0)))
        rect_valid = np.pad(rect_valid, ((0, 0), (0, pad)))
    ids = np.asarray([str(i) for i in ids] if ids is not None else [""] * n, dtype=str)
    object_names = np.asarray([str(o) for o in object_names] if object_names is not None else [""] * n, dtype=str)
    seeds = np.asarray(seeds if seeds is not None else np.full(n, -1), np.int64)
    for name, arr in (("ids", ids), ("object_names", object_names), ("seeds", seeds)):
        if arr.shape != (n,):
            raise GGError(f"{name} must have one entry per image ({n}), got shape {arr.shape}")
    return depth, rects, rect_valid, ids, object_names, seeds


def _write_h5(path: Path, chunks, n: int, shape: tuple[int, int], max_rects: int, meta: dict) -> Path:
    """Streams validated chunks into `path` through a temporary file and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_tmp(path)
    h, w = shape
    str_dt = h5py.string_dtype("utf-8")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            for key in ("source", "generator", "command", "created", "gg_version"):
                f.attrs[key] = str(meta.get(key, ""))
            f.attrs["meta"] = json.dumps(meta)
            d_depth = f.create_dataset("depth", (n, h, w), np.float32, chunks=(1, h, w) if n else None,
                                       compression="gzip" if n else None, compression_opts=4 if n else None,
                                       shuffle=bool(n))
            d_rects = f.create_dataset("rects", (n, max_rects, 4, 2), np.float32)
            d_valid = f.create_dataset("rect_valid", (n, max_rects), bool)
            d_ids = f.create_dataset("ids", (n,), str_dt)
            d_obj = f.create_dataset("object_names", (n,), str_dt)
            d_seeds = f.create_dataset("seeds", (n,), np.int64)
            start = 0
            for depth, rects, rect_valid, ids, object_names, seeds in chunks:
                stop = start + depth.shape[0]
                d_depth[start:stop] = depth
                d_rects[start:stop] = rects
                d_valid[start:stop] = rect_valid
                d_ids[start:stop] = ids.astype(object)
                d_obj[start:stop] = object_names.astype(object)
                d_seeds[start:stop] = seeds
                start = stop
            if start != n:
                raise GGError(f"expected {n} images, the chunks hold {start}")
        commit_tmp(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_dataset(path: str | Path, depth: np.ndarray, rects: np.ndarray, rect_valid: np.ndarray, *,
                  meta: dict | None = None, ids: Sequence[str] | None = None,
                  object_names: Sequence[str] | None = None, seeds: Sequence[int] | None = None) -> Path:
    """Writes a dataset file atomically (temporary file + os.replace).

    Args:
      path: output `.h5` file.
      depth: (N, H, W) float depth, metres.
      rects: (N, R, 4, 2) float corners, [row, col] pixels.
      rect_valid: (N, R) bool.
      meta: provenance (source, generator, command, anything JSON-serialisable); created and
        gg_version are filled in when absent.
      ids, object_names, seeds: per-image provenance, N entries each (defaults "", "", -1).

    Returns:
      The path written.
    """
    chunk = _check_chunk(depth, rects, rect_valid, ids, object_names, seeds)
    n, h, w = chunk[0].shape
    return _write_h5(Path(path), [chunk], n, (h, w), chunk[1].shape[1], _full_meta(meta))


def read_dataset(path: str | Path) -> Dataset:
    """Reads a whole dataset file into memory.

    Args:
      path: a file written by `write_dataset` or `DatasetWriter`.

    Returns:
      `Dataset`.

    Raises:
      GGError: missing or unreadable file, another format or a newer version, missing members
        or `meta` attribute, malformed content, or inconsistent shapes.
    """
    path = Path(path)
    if not path.is_file():
        raise GGError(f"dataset file not found: {path}")
    try:
        with h5py.File(path, "r") as f:
            ds = _read_open_file(path, f)
    except OSError as e:
        raise GGError(f"cannot read dataset file {path}: {e}") from None
    except (KeyError, ValueError, TypeError, AttributeError) as e:  # h5py / numpy on malformed content
        raise GGError(f"{path}: malformed {FORMAT} file ({type(e).__name__}: {e}); rewrite it with "
                      "gg.data.h5.write_dataset") from None
    n = ds.depth.shape[0]
    if (ds.depth.ndim != 3 or ds.rects.ndim != 4 or ds.rects.shape[:1] != (n,) or ds.rects.shape[2:] != (4, 2)
            or ds.rect_valid.shape != ds.rects.shape[:2]
            or any(a.shape != (n,) for a in (ds.ids, ds.object_names, ds.seeds))):
        raise GGError(f"{path}: inconsistent shapes depth {ds.depth.shape}, rects {ds.rects.shape}, "
                      f"rect_valid {ds.rect_valid.shape}, ids {ds.ids.shape}, object_names {ds.object_names.shape}, "
                      f"seeds {ds.seeds.shape}; rewrite it with gg.data.h5.write_dataset")
    return ds


def _read_meta(path: Path, f: h5py.File) -> dict:
    """The `meta` attribute as a dict (GGError when absent or not a JSON object)."""
    if "meta" not in f.attrs:
        raise GGError(f"{path}: no 'meta' attribute (the provenance every {FORMAT} file carries); rewrite it with "
                      "gg.data.h5.write_dataset(..., meta={...})")
    try:
        meta = json.loads(f.attrs["meta"])
    except (TypeError, ValueError) as e:
        raise GGError(f"{path}: the 'meta' attribute is not JSON ({e}); rewrite it with "
                      "gg.data.h5.write_dataset") from None
    if not isinstance(meta, dict):
        raise GGError(f"{path}: the 'meta' attribute must be a JSON object, got {type(meta).__name__}")
    return meta


def _read_open_file(path: Path, f: h5py.File) -> Dataset:
    """The Dataset held by an open file, its format marker, version and members checked."""
    if f.attrs.get("format") != FORMAT:
        raise GGError(f"{path}: not a {FORMAT} file (format attribute {f.attrs.get('format')!r})")
    try:
        version = int(f.attrs.get("format_version", -1))
    except (TypeError, ValueError):
        raise GGError(f"{path}: format_version {f.attrs.get('format_version')!r} is not an integer") from None
    if version > FORMAT_VERSION:
        raise GGError(f"{path}: format_version {version} is newer than this gg ({FORMAT_VERSION}); upgrade gg")
    missing = [k for k in ("depth", "rects", "rect_valid", "ids", "object_names", "seeds")
               if not isinstance(f.get(k), h5py.Dataset)]
    if missing:
        raise GGError(f"{path}: missing datasets {missing}; rewrite it with gg.data.h5.write_dataset")
    meta = _read_meta(path, f)
    return Dataset(depth=f["depth"][()].astype(np.float32), rects=f["rects"][()].astype(np.float32),
                   rect_valid=f["rect_valid"][()].astype(bool),
                   ids=np.asarray(f["ids"].asstr()[()], dtype=str),
                   object_names=np.asarray(f["object_names"].asstr()[()], dtype=str),
                   seeds=np.asarray(f["seeds"][()]).astype(np.int64), meta=meta)


class DatasetWriter:
    """Resumable writer for long generation jobs.

    Each `append` writes its chunk atomically to `<path>.parts/`; opening a writer on a path whose
    parts folder exists resumes it (the settings must match), `n_written` tells the caller where to
    continue, and `finalize` assembles `<path>` atomically and removes the parts.

    Args:
      path: the final `.h5` file.
      shape: (H, W) of every depth image.
      max_rects: R, rectangles per image after padding.
      meta: provenance, as `write_dataset`; on resume it must equal the stored one (apart from
        `created`, which keeps the first run's value).
    """

    def __init__(self, path: str | Path, *, shape: tuple[int, int], max_rects: int, meta: dict | None = None):
        self.path = Path(path)
        self.parts = self.path.with_name(self.path.name + ".parts")
        self.shape = (int(shape[0]), int(shape[1]))
        self.max_rects = int(max_rects)
        if self.path.exists():
            raise GGError(f"{self.path} already exists (finalized); remove it or write elsewhere")
        settings_file = self.parts / "settings.json"
        meta = dict(meta or {})
        if settings_file.is_file():
            stored = _read_settings(settings_file)
            old_meta = {k: v for k, v in stored["meta"].items() if k not in ("created", "gg_version")}
            new_meta = {k: v for k, v in _full_meta(meta).items() if k not in ("created", "gg_version")}
            if stored["shape"] != list(self.shape) or stored["max_rects"] != self.max_rects or old_meta != new_meta:
                raise GGError(f"{self.parts} holds a job with other settings "
                              f"(shape {stored['shape']}, max_rects {stored['max_rects']}); remove it to start over")
            self.meta = stored["meta"]
        else:
            self.parts.mkdir(parents=True, exist_ok=True)
            self.meta = _full_meta(meta)
            _atomic_write_text(settings_file, json.dumps(
                {"shape": list(self.shape), "max_rects": self.max_rects, "meta": self.meta}))
        self._chunks = self._scan()

    def _scan(self) -> list[tuple[int, int, Path]]:
        chunks = []
        for p in sorted(self.parts.glob("part_*.npz")):
            _, start, n = p.stem.split("_")
            chunks.append((int(start), int(n), p))
        expected = 0
        for start, n, p in chunks:
            if start != expected:
                raise GGError(f"{self.parts}: chunk {p.name} does not follow image {expected}")
            expected = start + n
        for stale in self.parts.glob(".*.tmp*"):
            stale.unlink()  # interrupted chunk writes
        return chunks

    @property
    def n_written(self) -> int:
        """Images stored so far (including previous runs)."""
        return sum(n for _, n, _ in self._chunks)

    def append(self, depth: np.ndarray, rects: np.ndarray, rect_valid: np.ndarray, *,
               ids: Sequence[str] | None = None, object_names: Sequence[str] | None = None,
               seeds: Sequence[int] | None = None) -> int:
        """Stores a chunk of images (shapes as `write_dataset`); returns `n_written` after it."""
        chunk = _check_chunk(depth, rects, rect_valid, ids, object_names, seeds,
                             shape=self.shape, max_rects=self.max_rects)
        n = chunk[0].shape[0]
        if n == 0:
            return self.n_written
        start = self.n_written
        target = self.parts / f"part_{start:09d}_{n:06d}.npz"
        tmp = unique_tmp(target)  # unique to this writer; ends in .npz, so np.savez adds no suffix
        np.savez(tmp, depth=chunk[0], rects=chunk[1], rect_valid=chunk[2], ids=chunk[3],
                 object_names=chunk[4], seeds=chunk[5])
        commit_tmp(tmp, target)
        self._chunks.append((start, n, target))
        return self.n_written

    def finalize(self) -> Path:
        """Writes `<path>` from all chunks (atomically) and removes the parts folder."""

        def chunks():
            for _, _, p in self._chunks:
                with np.load(p, allow_pickle=False) as z:
                    yield (z["depth"], z["rects"], z["rect_valid"], z["ids"], z["object_names"], z["seeds"])

        _write_h5(self.path, chunks(), self.n_written, self.shape, self.max_rects, self.meta)
        shutil.rmtree(self.parts)
        return self.path


def _read_settings(settings_file: Path) -> dict:
    """A writer's stored settings (shape, max_rects, meta); GGError when the file is damaged."""
    try:
        stored = json.loads(settings_file.read_text())
        ok = (isinstance(stored, dict) and isinstance(stored.get("meta"), dict) and "shape" in stored
              and "max_rects" in stored)
    except (OSError, ValueError) as e:
        raise GGError(f"{settings_file} is unreadable ({e}); remove {settings_file.parent} to start over") from None
    if not ok:
        raise GGError(f"{settings_file} lacks shape, max_rects or meta; remove {settings_file.parent} to start over")
    return stored


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = unique_tmp(path)
    try:
        tmp.write_text(text)
        commit_tmp(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def export_jacquard(dataset: Dataset, folder: str | Path) -> list[Path]:
    """Writes a dataset in the Jacquard file format, for interchange with other tools.

    Image i becomes `<folder>/<id>_perfect_depth.tiff` (float32 metres) and `<id>_grasps.txt`
    (its valid rectangles; see `gg.data.jacquard.write_jacquard_grasps` for what is lost). Ids
    containing "/" create sub-folders; empty ids become the image index.

    Args:
      dataset: a `Dataset`.
      folder: output folder (created).

    Returns:
      The prefixes written, in dataset order.
    """
    folder = Path(folder)
    prefixes = []
    for i in range(dataset.depth.shape[0]):
        name = str(dataset.ids[i]) or f"{i:06d}"
        if name.startswith("/") or ".." in Path(name).parts:
            raise GGError(f"image id {name!r} is not a relative path")
        prefix = folder / name
        prefix.parent.mkdir(parents=True, exist_ok=True)
        tifffile.imwrite(f"{prefix}_perfect_depth.tiff", np.asarray(dataset.depth[i], np.float32))
        write_jacquard_grasps(f"{prefix}_grasps.txt", dataset.rects[i][dataset.rect_valid[i]])
        prefixes.append(prefix)
    return prefixes

