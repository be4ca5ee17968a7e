"""Latency of the orthographic pipeline: one 500×500 depth image -> 6-DoF grasp, end to end.

Runs on every platform jax sees (CPU always, GPU when present), batch 1 (the public
`predict_grasp_6dof`, with its input checks and status read-back, and the jitted core alone) and
batched (`predict_grasp_6dof_batch`, per-batch and per-scene). Prints the medians and writes JSON to
--out. The thesis's closed-loop budget is 20 ms (50 Hz).

    python benchmarks/ortho_latency.py --out results/ortho_latency.json
    python benchmarks/ortho_latency.py --weights ../shared/weights/ggcnn_rss_epoch29.hdf5 --batch 1 8 64
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from gg.nets.arch import get_arch, init
from gg.geometry import intrinsics_from_fov
from gg.ortho import pipeline as P
from gg.provenance import cpu_model as cpu_name


def box_scene(size: int, elevation_deg: float = 60.0, distance: float = 1.5, fov_deg: float = 40.0):
    """Ray-cast a 12×6×6 cm box on the plane z = 0 (the tests' analytic scene): depth, intrinsics, extrinsics."""
    e = math.radians(elevation_deg)
    pos = distance * np.array([0.0, math.cos(e), math.sin(e)])
    fwd = -pos / np.linalg.norm(pos)
    right = np.array([-1.0, 0.0, 0.0])
    down = np.cross(fwd, right)
    ext = np.eye(4)
    ext[:3, :3], ext[:3, 3] = np.stack([right, down, fwd], 1), pos
    k = intrinsics_from_fov(size, size, fov_deg)
    f, c = k.fx, k.cx
    cols, rows = np.meshgrid(np.arange(size), np.arange(size))
    d = np.stack([(cols - c) / f, (rows - c) / f, np.ones((size, size))], -1) @ ext[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(-pos[2] / d[..., 2] > 0, -pos[2] / d[..., 2], np.inf)
        half, centre = np.array([0.06, 0.03, 0.03]), np.array([0.0, 0.0, 0.03])
        t1, t2 = (centre - half - pos) / d, (centre + half - pos) / d
        tmin, tmax = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
    t = np.where((tmin <= tmax) & (tmin > 0), np.minimum(t, tmin), t)
    return t.astype(np.float32), k, ext.astype(np.float32)


def timeit(fn, repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        jax.block_until_ready(fn())
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return out


def bench_device(dev, arch, params, depth, k, ext, batches, repeats) -> dict:
    put = lambda x: jax.device_put(x, dev)
    params_d, key = put(params), put(jax.random.key(0))
    depth_d, ext_d = put(jnp.asarray(depth)), put(jnp.asarray(ext))
    res = {"platform": dev.platform, "device_kind": dev.device_kind, "runs": []}
    with jax.default_device(dev):
        t0 = time.perf_counter()
        r = P.predict_grasp_6dof(arch, params_d, depth_d, k, ext_d, key, raw_status=True)
        jax.block_until_ready(r)
        res["compile_s"] = time.perf_counter() - t0
        res["status"] = P.STATUS_NAMES[int(r.status)]
        api = timeit(lambda: P.predict_grasp_6dof(arch, params_d, depth_d, k, ext_d, key, raw_status=True), repeats)
        core = timeit(lambda: P._grasp_6dof_jit(arch, params_d, depth_d, P._as_intrinsics(k), ext_d, key,
                                                view="entropy", k=5, padding=80, settings=P.OrthoSettings()), repeats)
        res["runs"].append({"batch": 1, "what": "predict_grasp_6dof (checks + status)",
                            "median_ms": 1e3 * statistics.median(api), "per_scene_ms": 1e3 * statistics.median(api)})
        res["runs"].append({"batch": 1, "what": "jitted core", "median_ms": 1e3 * statistics.median(core),
                            "per_scene_ms": 1e3 * statistics.median(core)})
        for b in batches:
            if b == 1:
                continue
            db, eb = put(jnp.broadcast_to(depth_d, (b, *depth.shape))), put(jnp.broadcast_to(ext_d, (b, 4, 4)))
            t0 = time.perf_counter()
            jax.block_until_ready(P.predict_grasp_6dof_batch(arch, params_d, db, k, eb, key))
            comp = time.perf_counter() - t0
            ts = timeit(lambda: P.predict_grasp_6dof_batch(arch, params_d, db, k, eb, key), max(3, repeats // 4))
            m = statistics.median(ts)
            res["runs"].append({"batch": b, "what": "predict_grasp_6dof_batch", "median_ms": 1e3 * m,
                                "per_scene_ms": 1e3 * m / b, "compile_s": comp})
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="ortho_latency.json")
    ap.add_argument("--arch", default="ggcnn", help="architecture (random weights unless --weights)")
    ap.add_argument("--weights", default=None, help="Keras GG-CNN .hdf5 (gg.nets.load_keras)")
    ap.add_argument("--size", type=int, default=500)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--platforms", nargs="+", default=None, help="default: every platform jax sees (cpu, gpu)")
    a = ap.parse_args()

    if a.weights:
        from gg.nets.keras_import import load_keras
        arch, params = load_keras(a.weights)
    else:
        arch = get_arch(a.arch)
        params = init(jax.random.key(0), arch)
    depth, k, ext = box_scene(a.size)
    platforms = a.platforms or sorted({d.platform for d in jax.devices()} | {"cpu"})
    out = {"benchmark": "ortho_latency", "image": [a.size, a.size], "arch": arch.name, "weights": a.weights,
           "host": platform.node(), "cpu": cpu_name(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
           "budget_ms": 20.0, "devices": []}
    for plat in platforms:
        try:
            dev = jax.devices(plat)[0]
        except RuntimeError:
            print(f"{plat}: not available")
            continue
        r = bench_device(dev, arch, params, depth, k, ext, a.batch, a.repeats)
        out["devices"].append(r)
        print(f"{plat} ({r['device_kind']}), status {r['status']}, compile {r['compile_s']:.1f} s")
        for run in r["runs"]:
            print(f"  batch {run['batch']:>3}  {run['what']:<38} {run['median_ms']:9.2f} ms"
                  f"   {run['per_scene_ms']:8.2f} ms/scene")
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
