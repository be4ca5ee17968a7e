"""Regenerate the sample depth images shipped in `gg/samples/` (rendered by gg's simulator).

    python tools/make_samples.py            # writes gg/samples/*.png and *.json
    python tools/make_samples.py --out DIR  # somewhere else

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=str(ROOT / "gg" / "samples"), help="output folder (default gg/samples)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)

    import imageio.v3 as iio
    import jax

    from gg.sim import Camera, camera_pose, intrinsics, load_objects, make_scenes
    from gg.sim.render import make_depth_renderer

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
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
