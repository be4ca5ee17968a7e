"""Regenerate the sample depth images shipped in `gg/samples/` (rendered by gg's simulator).

    python tools/make_samples.py                  # writes gg/samples/*.png, *.json and gg/samples/cornell/
    python tools/make_samples.py --which cornell  # only the Cornell-format folder (about 2 minutes on 2 cores)
    python tools/make_samples.py --out DIR        # somewhere else

Each sample is one unseen (test-split) object of pybullet's random_urdfs resting on the ground
plane (dropped and settled by `gg.sim.make_scenes`), seen by a 40° pinhole camera
(`gg.sim.Camera`) and rendered by `gg.sim.render.make_depth_renderer`:

* `<name>.png`: uint16 z-depth in millimetres (a RealSense-style frame; 0 would be a hole, the
  simulator has none);
* `<name>.json`: its intrinsics, RealSense style (fx, fy, ppx, ppy, width, height; pixels);
* `<name>.extrinsics.json`: the camera-to-world transform (world = the simulator's: z up,
  ground z = 0, metres) under "camera_to_world".

The set (`SAMPLES`) holds two nadir 300×300 frames for `gg predict` and two oblique frames
(300×300 and a 640×480 one, 60° elevation) for `gg predict6d`. Same seed, same files.

`cornell/`: a Cornell-format folder for `gg convert cornell` (then `gg train`, `gg search`), made
from the data engine's stored records (`--records`, default data/simgrasp: scenes, camera views,
antipodal candidates and their MuJoCo C trial verdicts, `experiments/data_engine.py`). For each
scene of `CORNELL_OBJECTS` (train-split objects the shipped weights trained on: not the
validation objects, numbers ending in 5, nor the test split's, ending in 0), its first record:

* the scene is re-rendered from the record's camera pose at 480 × 640 with the record camera's
  focal length (412.1 px), so the converter's centre 300 × 300 crop is the engine's image exactly
  (checked here against `gg.sim.datagen.render_records`);
* `01/pcd01NN.txt`: the PCD v0.7 ASCII cloud, x y z in millimetres in the simulator's world frame
  (z up, ground z = 0; Cornell's clouds are in the robot-base frame), rgb 0, pixel index
  row · 640 + col. To stay small it keeps every object pixel and every pixel within
  `RING_PX` of one, and every `GRID_PX`-th pixel (each direction) of the rest of the ground; the
  others are missing (holes, as Cornell's), and the converter's hole filling restores the ground
  (read back here: under 1 mm off on average over the crop, at most ~4 mm, on the far ground);
* `01/pcd01NNcpos.txt`: the candidates that succeeded in their trial, as Cornell rectangles
  ("x y" corner lines, 0 -> 1 along the opening; jaw side = half the opening, as
  `gg.sim.dataset`), in 640 × 480 pixels. No cneg files (gg's reader takes positives only) and
  no colour images.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


class Sample(NamedTuple):
    name: str
    object_index: int  # position in the test split (0..99)
    elevation_deg: float
    distance_m: float
    height: int
    width: int


SAMPLES = (
    Sample("nadir_300_a", 12, 90.0, 0.5, 300, 300),
    Sample("nadir_300_b", 50, 90.0, 0.5, 300, 300),
    Sample("oblique_300", 25, 60.0, 0.8, 300, 300),
    Sample("oblique_640x480", 62, 60.0, 0.8, 480, 640),
)

# The Cornell folder: one scene (its first record) per object; camera 0.9-1.1 m away, 81-84° elevation.
CORNELL_OBJECTS = ("random_urdfs/001", "random_urdfs/007", "random_urdfs/021", "random_urdfs/049",
                   "random_urdfs/088", "random_urdfs/117")
CORNELL_SHAPE = (480, 640)
RING_PX = 6   # every pixel this close to an object pixel is kept in the cloud
GRID_PX = 16  # and every GRID_PX-th pixel of the rest
_HEADER = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\n"
           "COUNT 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n")


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Square dilation of a boolean image by r pixels."""
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, np.ones((2 * r + 1, 2 * r + 1), bool))


def make_cornell(out: Path, records_folder: Path) -> None:
    """Writes `out`/01/pcd01NN{.txt,cpos.txt} from the data engine's records (module docstring)."""
    import math

    from gg.data.convert import crop_cornell, fill_holes
    from gg.data.cornell import read_cornell_sample
    from gg.data.rect import Rect, rect_to_corners
    from gg.geometry import depth_to_points
    from gg.sim import Camera, intrinsics
    from gg.sim.datagen import load_records, render_records
    from gg.sim.objects import is_validation_object
    from gg.sim.render import make_depth_renderer

    records = load_records(records_folder)
    names = [records.scenes.objects[records.scenes.object_index[s]].name for s in records.scene]
    for name in CORNELL_OBJECTS:
        if is_validation_object(name) or name.endswith("0") or name not in names:
            raise SystemExit(f"{name}: not a training object of {records_folder}")
    rows = np.array([names.index(n) for n in CORNELL_OBJECTS])  # pass-major chunks: each object's first scene
    sub = records._replace(**{f: getattr(records, f)[rows] for f in records._fields if f != "scenes"})
    cfg = json.loads((records_folder / "manifest.json").read_text())["config"]
    if cfg["image_size"] != 300:
        raise SystemExit(f"{records_folder}: images of {cfg['image_size']} px; gg convert's default crop is 300")
    # the engine's camera (its placement comes from each record's pose)
    small = Camera(height=300, width=300, fov_y_deg=cfg["fov_y_deg"])
    f = intrinsics(small).fy
    h, w = CORNELL_SHAPE
    big = Camera(height=h, width=w, fov_y_deg=2 * math.degrees(math.atan(h / 2 / f)))
    top, left = (h - 300) // 2, (w - 300) // 2
    depth = np.asarray(make_depth_renderer(records.scenes.objects, big)(records.scenes.take(sub.scene), sub.pose))
    engine = render_records(sub, small, batch=len(rows))
    gap = float(np.abs(depth[:, top:top + 300, left:left + 300] - engine).max())
    if gap > 1e-5:
        raise SystemExit(f"the 480x640 render's centre crop is {gap} m off the engine's image")
    sub_dir = out / "01"
    sub_dir.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(CORNELL_OBJECTS):
        pts, valid = depth_to_points(depth[i], intrinsics(big), sub.pose[i], far=big.far * 0.99)
        pts, valid = np.asarray(pts, np.float64) * 1000.0, np.asarray(valid)
        on_object = (valid & (pts[:, 2] > 1.0)).reshape(h, w)  # more than 1 mm above the ground
        grid = np.zeros((h, w), bool)
        grid[GRID_PX // 2::GRID_PX, GRID_PX // 2::GRID_PX] = True
        keep = np.flatnonzero((_dilate(on_object, RING_PX) | grid).reshape(-1) & valid)
        lines = "".join(f"{x:.1f} {y:.1f} {z:.1f} 0 {j}\n" for (x, y, z), j in zip(pts[keep], keep))
        stem = sub_dir / f"pcd01{i:02d}"
        Path(f"{stem}.txt").write_text(_HEADER.format(n=len(keep)) + lines)
        ok = sub.valid[i] & sub.success[i]
        length = sub.width_px[i][ok]
        corners = np.asarray(rect_to_corners(Rect(np.stack([sub.row[i][ok], sub.col[i][ok]], -1), sub.angle[i][ok],
                                                  length, length / 2)), np.float64)
        corners += np.array([top, left], np.float64)  # [row, col] in the 480x640 image
        Path(f"{stem}cpos.txt").write_text("".join(f"{c:.2f} {r:.2f}\n" for rect in corners for r, c in rect))
        # what `gg convert cornell` will read back: z-depth of the fitted camera, holes filled, centre crop
        sample = read_cornell_sample(out, stem)
        back, rects = crop_cornell(fill_holes(sample.depth), sample.rects)
        err = np.abs(back - engine[i])
        print(f"{stem}.txt: {name}, {sub.view[i][0]:.2f} m, {sub.view[i][1]:.1f} deg, {len(keep)} points, "
              f"{Path(f'{stem}.txt').stat().st_size} bytes; {int(ok.sum())} of {int(sub.valid[i].sum())} candidates "
              f"succeeded; read back: depth off by {err.mean() * 1000:.2f} mm mean, {err.max() * 1000:.2f} mm max, "
              f"rectangles by {float(np.abs(rects - corners + np.array([top, left])).max()):.3f} px", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=str(ROOT / "gg" / "samples"), help="output folder (default gg/samples)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--which", choices=("all", "frames", "cornell"), default="all",
                   help="the depth frames, the Cornell folder (<out>/cornell), or both (default)")
    p.add_argument("--records", default=str(ROOT / "data" / "simgrasp"),
                   help="the data engine folder the Cornell samples come from (default data/simgrasp)")
    a = p.parse_args(argv)

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.which in ("all", "cornell"):
        make_cornell(out / "cornell", Path(a.records))
    if a.which == "cornell":
        return 0

    import imageio.v3 as iio
    import jax

    from gg.sim import Camera, camera_pose, intrinsics, load_objects, make_scenes
    from gg.sim.render import make_depth_renderer

    objects = load_objects("test", indices=sorted({s.object_index for s in SAMPLES}))
    by_index = dict(zip(sorted({s.object_index for s in SAMPLES}), range(len(objects))))
    scenes = make_scenes(objects, 1, jax.random.key(a.seed), backend="c")
    for s in SAMPLES:
        camera = Camera(elevation_deg=s.elevation_deg, distance_m=s.distance_m, height=s.height, width=s.width)
        one = scenes.take(np.array([by_index[s.object_index]]))
        pose = np.asarray(camera_pose(camera, one.position[0]), np.float64)
        depth = np.asarray(make_depth_renderer(one.objects, camera)(one, pose[None].astype(np.float32)))[0]
        mm = np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)
        iio.imwrite(out / f"{s.name}.png", mm)
        k = intrinsics(camera)
        (out / f"{s.name}.json").write_text(json.dumps(
            {"fx": float(k.fx), "fy": float(k.fy), "ppx": float(k.cx), "ppy": float(k.cy), "width": s.width,
             "height": s.height, "depth_units_m": 0.001,
             "note": f"gg simulator, {objects[by_index[s.object_index]].name}, elevation {s.elevation_deg:g} deg, "
                     f"{s.distance_m:g} m (tools/make_samples.py)"}, indent=1) + "\n")
        (out / f"{s.name}.extrinsics.json").write_text(json.dumps(
            {"camera_to_world": np.round(pose, 6).tolist(), "frame": "world: z up, ground z = 0, metres"},
            indent=1) + "\n")
        print(f"{out / s.name}.png: {s.width}x{s.height}, {objects[by_index[s.object_index]].name}, "
              f"{(out / f'{s.name}.png').stat().st_size} bytes", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
