"""Depth images per second of gg's JAX ray caster vs batch size, and MuJoCo C's `mj_multiRay`.

Scenes: objects of the random_urdfs test split (`gg.sim.load_objects("test")`, needs trimesh and
pybullet's data) or, where those are missing (e.g. the GPU machine without the wheels), synthetic
objects of `--pieces` random convex hulls of 32 points each (scipy), sized like random_urdfs objects
(~10 cm). Each scene puts one object at a random orientation on the ground (lowest vertex at z = 0;
not physically settled, which does not matter for rendering speed). The camera is `gg.sim.Camera`
(nadir by default, 1.5 m, 40° FoV, --size² pixels).

For each batch size: the first call (compile + run) and the median of --repeats timed calls
(`block_until_ready`, host preprocessing included, as `render_fn(scenes)` is called by users).
MuJoCo C (when `mujoco` is importable): `render_depth(..., backend="mujoco")`, one thread, a few scenes.
Prints the machine and a table; writes JSON to --out.

    python benchmarks/render_throughput.py                                  # CPU, small batches
    python benchmarks/render_throughput.py --batch 1 16 64 256 1024 4096 --scene-batch 256 --out render_gpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from gg.sim.camera import Camera
from gg.sim.render import make_depth_renderer, object_triangles, render_depth
from gg.sim.types import Scenes, SimObject
from gg.provenance import machine_info as machine


def synthetic_objects(n: int, pieces: int, seed: int = 0) -> list[SimObject]:
    from scipy.spatial import ConvexHull  # pylint: disable=import-outside-toplevel

    rng = np.random.default_rng(seed)
    objects = []
    for i in range(n):
        parts = []
        for _ in range(pieces):
            centre = rng.uniform(-0.03, 0.03, 3)
            pts = centre + rng.normal(size=(32, 3)) * rng.uniform(0.01, 0.025, 3)
            hull = ConvexHull(pts)
            v = pts[hull.vertices]
            remap = {int(k): j for j, k in enumerate(hull.vertices)}
            faces = np.array([[remap[int(a)] for a in f] for f in hull.simplices], np.int32)
            parts.append((v.astype(np.float32), faces))
        objects.append(SimObject(f"synthetic/{i}", tuple(parts), 0.1, source="benchmark"))
    return objects


def random_scenes(objects: list[SimObject], n: int, seed: int = 0) -> Scenes:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    index = rng.integers(0, len(objects), n)
    pos = np.zeros((n, 3))
    pos[:, :2] = rng.uniform(-0.05, 0.05, (n, 2))
    for s in range(n):
        w, x, y, z = q[s]
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        v = np.concatenate([p[0] for p in objects[index[s]].pieces]) @ r.T
        pos[s, 2] = -v[:, 2].min()
    return Scenes(objects, index, pos, q, np.arange(n))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16, 64])
    ap.add_argument("--size", type=int, default=300)
    ap.add_argument("--elevation", type=float, default=90.0)
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--pieces", type=int, default=8, help="convex pieces per synthetic object")
    ap.add_argument("--synthetic", action="store_true", help="use synthetic objects even if random_urdfs loads")
    ap.add_argument("--scene-batch", type=int, default=64, help="scenes vmapped per lax.map step")
    ap.add_argument("--chunk", type=int, default=256, help="triangles per scan step")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mujoco-scenes", type=int, default=8)
    ap.add_argument("--out", default="")
    args = ap.parse_args()

    source = "synthetic"
    objects = None
    if not args.synthetic:
        try:
            from gg.sim.objects import load_objects  # pylint: disable=import-outside-toplevel
            objects = load_objects("test", max_objects=args.objects)
            source = "random_urdfs test split"
        except Exception as e:  # noqa: BLE001  (missing trimesh / pybullet data on the GPU machine)
            print(f"random_urdfs unavailable ({type(e).__name__}: {e}); using synthetic objects")
    if objects is None:
        objects = synthetic_objects(args.objects, args.pieces)
    table = object_triangles(objects)
    camera = Camera(elevation_deg=args.elevation, height=args.size, width=args.size)
    info = machine()
    print(f"machine: {info}")
    print(f"objects: {len(objects)} ({source}), triangles per object padded to {table.triangles.shape[1]} "
          f"(real: median {int(np.median(table.mask.sum(1)))}, max {int(table.mask.sum(1).max())})")
    print(f"camera: {camera}")

    render_fn = make_depth_renderer(objects, camera, chunk=args.chunk, scene_batch=args.scene_batch)
    rows = []
    print(f"{'batch':>7} {'first call s':>13} {'median s':>10} {'images/s':>10}")
    for b in args.batch:
        scenes = random_scenes(objects, b, seed=b)
        t0 = time.perf_counter()
        render_fn(scenes).block_until_ready()
        first = time.perf_counter() - t0
        times = []
        for r in range(args.repeats):
            scenes = random_scenes(objects, b, seed=1000 * b + r)  # new poses, same shapes
            t0 = time.perf_counter()
            render_fn(scenes).block_until_ready()
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        rows.append({"backend": "jax", "device": info["devices"][0], "batch": b, "first_call_s": first,
                     "median_s": med, "images_per_s": b / med})
        print(f"{b:>7} {first:>13.3f} {med:>10.4f} {b / med:>10.1f}")

    try:
        import mujoco  # noqa: F401  pylint: disable=import-outside-toplevel,unused-import
        # One object (one MjModel build, negligible next to the ray casts), new poses per scene.
        scenes = random_scenes(objects[:1], args.mujoco_scenes, seed=7)
        render_depth(random_scenes(objects[:1], 1, seed=8), camera, backend="mujoco")  # warm-up
        t0 = time.perf_counter()
        render_depth(scenes, camera, backend="mujoco")
        dt = time.perf_counter() - t0
        rows.append({"backend": "mujoco_c_mj_multiRay", "device": "cpu (1 thread)", "batch": args.mujoco_scenes,
                     "median_s": dt, "images_per_s": args.mujoco_scenes / dt})
        print(f"MuJoCo C mj_multiRay (1 thread, one object): "
              f"{args.mujoco_scenes / dt:.1f} images/s")
    except ImportError:
        print("mujoco not importable: no MuJoCo C comparison")

    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump({"machine": info, "objects": source, "n_objects": len(objects),
                       "triangles_padded": int(table.triangles.shape[1]), "camera": str(camera),
                       "scene_batch": args.scene_batch, "chunk": args.chunk, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
