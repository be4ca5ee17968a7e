"""Small depth frames rendered by gg's simulator, shipped so that the README's examples run as written.

Each sample `<name>` is three files in this folder (made by `tools/make_samples.py`):

* `<name>.png`: uint16 z-depth in millimetres (RealSense-style; 0 would be a hole);
* `<name>.json`: its intrinsics, RealSense style (fx, fy, ppx, ppy, width, height; pixels);
* `<name>.extrinsics.json`: the camera-to-world transform under "camera_to_world" (world = the
  simulator's: z up, ground z = 0, metres; OpenCV camera frame).

`NAMES`: "nadir_300_a", "nadir_300_b" (300×300, camera 0.5 m straight above, for `gg predict`),
"oblique_300" and "oblique_640x480" (60° elevation, 0.8 m, for `gg predict6d`).

`cornell/` (`CORNELL`, `path("cornell")`): a Cornell-format folder of six 480 × 640 images for
`gg convert cornell` (then `gg train`, `gg search`), also made by `tools/make_samples.py`, from the
data engine's stored records (data/simgrasp, `gg.sim.datagen`): one resting scene each of six
train-split objects the shipped weights trained on, seen from the record's camera (0.9-1.1 m,
81-84° elevation; 412.1 px focal length, so the converter's centre 300 × 300 crop is the engine's
image):

* `cornell/01/pcd01NN.txt`: PCD v0.7 ASCII cloud, x y z millimetres in the simulator's world frame
  (z up, ground z = 0), rgb 0, pixel index row · 640 + col. Sparse, to stay small: every object
  pixel and its 6 px surroundings, every 16th ground pixel; the converter fills the holes.
* `cornell/01/pcd01NNcpos.txt`: grasp rectangles of the antipodal candidates that succeeded in
  their MuJoCo C trial (59-64 per image; jaw side half the opening). No cneg or colour files.

Importing this module loads only the standard library.
"""

from __future__ import annotations

import shutil
from pathlib import Path

FOLDER = Path(__file__).resolve().parent
NAMES = ("nadir_300_a", "nadir_300_b", "oblique_300", "oblique_640x480")
SUFFIXES = (".png", ".json", ".extrinsics.json")
CORNELL = FOLDER / "cornell"

__all__ = ["CORNELL", "FOLDER", "NAMES", "SUFFIXES", "copy_to", "cornell_files", "files", "path"]


def _error(message: str) -> Exception:
    from gg.types import GGError  # loads jax: only when there is an error to raise
    return GGError(message)


def path(name: str) -> Path:
    """The path of a shipped sample file.

    Args:
      name: a sample name from `NAMES` (its depth PNG), a file name in the folder such as
        "oblique_640x480.json" (its intrinsics) or "oblique_640x480.extrinsics.json", or
        "cornell" (the Cornell-format folder).

    Raises:
      GGError: no such sample (the message lists them).
    """
    if name == "cornell":
        return CORNELL
    p = FOLDER / (f"{name}.png" if name in NAMES else name)
    if p.parent != FOLDER or not p.is_file():
        raise _error(f"no sample {name!r}; the samples are {', '.join(NAMES)} (each .png, .json, .extrinsics.json) "
                     "and the folder 'cornell'")
    return p


def cornell_files() -> list[Path]:
    """The files of the Cornell-format folder (`CORNELL`), sorted by path."""
    return sorted(p for p in CORNELL.rglob("pcd*.txt") if p.is_file())


def files() -> list[Path]:
    """Every shipped sample file: the frames (`NAMES` × `SUFFIXES`), then `cornell_files()`."""
    return [FOLDER / f"{n}{s}" for n in NAMES for s in SUFFIXES] + cornell_files()


def copy_to(folder: str | Path) -> list[Path]:
    """Copy every sample file into `folder` (created if missing), the Cornell files under
    `folder`/cornell/ as shipped; returns the copies' paths."""
    folder = Path(folder)
    try:
        out = []
        for f in files():
            dst = folder / f.relative_to(FOLDER)
            dst.parent.mkdir(parents=True, exist_ok=True)
            out.append(Path(shutil.copyfile(f, dst)))
        return out
    except OSError as e:
        raise _error(f"cannot copy the samples into {folder}: {e.strerror or e}") from None
