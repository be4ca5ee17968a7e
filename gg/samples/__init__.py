"""Small depth frames rendered by gg's simulator, shipped so that the README's examples run as written.

Each sample `<name>` is three files in this folder (made by `tools/make_samples.py`):

* `<name>.png`: uint16 z-depth in millimetres (RealSense-style; 0 would be a hole);
* `<name>.json`: its intrinsics, RealSense style (fx, fy, ppx, ppy, width, height; pixels);
* `<name>.extrinsics.json`: the camera-to-world transform under "camera_to_world" (world = the
  simulator's: z up, ground z = 0, metres; OpenCV camera frame).

`NAMES`: "nadir_300_a", "nadir_300_b" (300×300, camera 0.5 m straight above, for `gg predict`),
"oblique_300" and "oblique_640x480" (60° elevation, 0.8 m, for `gg predict6d`).

Importing this module loads only the standard library.
"""

from __future__ import annotations

import shutil
from pathlib import Path

FOLDER = Path(__file__).resolve().parent
NAMES = ("nadir_300_a", "nadir_300_b", "oblique_300", "oblique_640x480")
SUFFIXES = (".png", ".json", ".extrinsics.json")

__all__ = ["FOLDER", "NAMES", "SUFFIXES", "copy_to", "files", "path"]


def _error(message: str) -> Exception:
    from gg.types import GGError  # loads jax: only when there is an error to raise
    return GGError(message)


def path(name: str) -> Path:
    """The path of a shipped sample file.

    Args:
      name: a sample name from `NAMES` (its depth PNG), or a file name in the folder such as
        "oblique_640x480.json" (its intrinsics) or "oblique_640x480.extrinsics.json".

    Raises:
      GGError: no such sample (the message lists them).
    """
    p = FOLDER / (f"{name}.png" if name in NAMES else name)
    if p.parent != FOLDER or not p.is_file():
        raise _error(f"no sample {name!r}; the samples are {', '.join(NAMES)} (each .png, .json, .extrinsics.json)")
    return p


def files() -> list[Path]:
    """Every shipped sample file, sorted by name."""
    return [FOLDER / f"{n}{s}" for n in NAMES for s in SUFFIXES]


def copy_to(folder: str | Path) -> list[Path]:
    """Copy every sample file into `folder` (created if missing); returns the copies' paths."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return [Path(shutil.copyfile(f, folder / f.name)) for f in files()]
    except OSError as e:
        raise _error(f"cannot copy the samples into {folder}: {e.strerror or e}") from None
