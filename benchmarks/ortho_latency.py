"""Latency of the orthographic pipeline: one 500×500 depth image -> 6-DoF grasp, end to end.

Runs on every platform jax sees (CPU always, GPU when present), batch 1 (the public
`predict_grasp_6dof`, with its input checks and status read-back, and the jitted core alone) and
batched (`predict_grasp_6dof_batch`, per-batch and per-scene). Prints the medians and writes JSON to
--out. The thesis's closed-loop budget is 20 ms (50 Hz).

With --profile it times the pipeline's stages instead, each jitted on its own and fed the previous
stage's outputs (`profile_stages`): depth to points, plane fit, segmentation (table, object, object
frame), view synthesis, network, smoothing, peaks, and the grasp poses with their jaw clearance; the
stages are called in turn, round after round, beside the whole jitted pipeline, so that load changes
hit all of them. The chained stages must give the whole pipeline's grasp (checked, in the JSON).

    python benchmarks/ortho_latency.py --out results/ortho_latency.json
    python benchmarks/ortho_latency.py --weights ../shared/weights/ggcnn_rss_epoch29.hdf5 --batch 1 8 64
    python benchmarks/ortho_latency.py --profile --weights ../shared/weights/ggcnn_rss_epoch29.hdf5 \\
        --platforms cpu --out results/ortho_profile_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gg.nets.arch import apply, get_arch, init
from gg.nets.postprocess import grasps_from_maps, smooth_maps
from gg.geometry import depth_to_points
from gg.io import write_bytes_atomic
from gg.ortho import pipeline as P
from gg.ortho.grasp import grasp_rotation, jaw_clearance, pixel_to_object
from gg.ortho.plane import CAMERA_AIM, fit_plane
from gg.ortho.segment import object_to_plane, plane_to_camera, segment_object, to_frame
from gg.ortho.views import synthesize_views, view_geometry
from gg.provenance import cpu_model as cpu_name, machine_info

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import box_scene  # noqa: E402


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


def _stages(arch, intrinsics, s: P.OrthoSettings, padding: int, k: int) -> dict:
    """The pipeline of `P.grasp_6dof` (view "entropy") cut into stages: name -> fn(*inputs) -> outputs.

    Each stage takes the previous stages' outputs as arrays (see `profile_stages` for the wiring).
    """
    def points(depth):
        return depth_to_points(depth, intrinsics)

    def plane(key, pts, valid):
        pl = fit_plane(key, pts, valid, threshold=s.plane_threshold, n_hypotheses=s.n_hypotheses, n_eval=s.n_eval,
                       min_inliers=s.min_plane_inliers, min_fraction=s.min_plane_fraction)
        return plane_to_camera(pl)

    def segmentation(t_pc, pts, valid):
        pp_ = to_frame(t_pc, pts)
        seg = segment_object(pp_, valid, roi=s.roi, table_threshold=s.table_threshold)
        aim = t_pc[:3, :3].T @ jnp.asarray(CAMERA_AIM, jnp.float32)
        t_op = object_to_plane(pp_, seg.object_mask, aim)
        return to_frame(t_op, pp_), seg.object_mask, t_op[:3, :3].T @ aim

    def views(pts_obj, mask, aim_obj):
        geom = view_geometry(pts_obj, mask, aim_obj, size=s.size, padding=padding)
        v = synthesize_views(pts_obj, mask, geom, size=s.size, radius=s.radius, sigma=s.sigma,
                             temperature=s.soft_temperature, table_background=s.table_background)
        i = jnp.argmax(v.entropy)
        return v.depth[i], v.surface[i], v.known[i], v.near[i], geom.axes[i], geom.centre, geom.pixel_size

    def network(params, image):
        x = jnp.clip(image - jnp.mean(image), -1.0, 1.0)
        return jax.tree.map(lambda a: a[0], apply(arch, params, x[None, :, :, None]))

    def smoothing(raw):
        return smooth_maps(raw, sigma_quality=s.sigma_quality, sigma_angle=s.sigma_angle, sigma_width=s.sigma_width)

    def peaks(maps):
        return grasps_from_maps(maps, k=k, min_distance=s.min_distance, threshold=s.threshold)

    def clearance(g, surface, known, near, axes, centre, pixel_size):
        def one(row, col, angle, width_px):
            p = pixel_to_object(row, col, axes, centre, pixel_size, surface, near, s.size)
            r = grasp_rotation(angle, axes)
            w = width_px * pixel_size
            return p, r, jaw_clearance(p, r, w, s.jaws), known[row, col]

        p, r, c, on = jax.vmap(one)(g.row, g.col, g.angle, g.width_px)
        ok = g.valid & on & (c >= s.jaws.margin)
        i = jnp.argmax(ok)
        return p[i], r[i], jnp.any(ok)

    return {"points": points, "plane_fit": plane, "segmentation": segmentation, "view_synthesis": views,
            "network": network, "smoothing": smoothing, "peaks": peaks, "clearance": clearance}


def profile_stages(dev, arch, params, depth, k_intr, ext, rounds: int, *, k: int = 5, padding: int = 80) -> dict:
    """Median ms of each stage of `_stages` and of the whole jitted pipeline, interleaved over `rounds` rounds.

    Returns {"stages_ms": {name: ms}, "sum_of_stages_ms", "end_to_end_ms", "staged_matches_end_to_end"}:
    the last is whether the chained stages give the whole pipeline's grasp position (object frame,
    1e-4 m) when it has one.
    """
    s = P.OrthoSettings()
    intr = P._as_intrinsics(k_intr)
    fns = {name: jax.jit(f) for name, f in _stages(arch, intr, s, padding, k).items()}
    put = lambda x: jax.device_put(x, dev)
    params_d, key, depth_d, ext_d = put(params), put(jax.random.key(0)), put(jnp.asarray(depth)), put(jnp.asarray(ext))
    with jax.default_device(dev):
        pts, valid = fns["points"](depth_d)
        t_pc = fns["plane_fit"](key, pts, valid)
        pts_obj, mask, aim_obj = fns["segmentation"](t_pc, pts, valid)
        image, surface, known, near, axes, centre, pix = fns["view_synthesis"](pts_obj, mask, aim_obj)
        raw = fns["network"](params_d, image)
        maps = fns["smoothing"](raw)
        g = fns["peaks"](maps)
        pos, _, found = fns["clearance"](g, surface, known, near, axes, centre, pix)
        calls = {
            "points": lambda: fns["points"](depth_d),
            "plane_fit": lambda: fns["plane_fit"](key, pts, valid),
            "segmentation": lambda: fns["segmentation"](t_pc, pts, valid),
            "view_synthesis": lambda: fns["view_synthesis"](pts_obj, mask, aim_obj),
            "network": lambda: fns["network"](params_d, image),
            "smoothing": lambda: fns["smoothing"](raw),
            "peaks": lambda: fns["peaks"](maps),
            "clearance": lambda: fns["clearance"](g, surface, known, near, axes, centre, pix),
            "end_to_end": lambda: P._grasp_6dof_jit(arch, params_d, depth_d, intr, ext_d, key, view="entropy", k=k,
                                                    padding=padding, settings=s),
        }
        whole = calls["end_to_end"]()
        for fn in calls.values():
            jax.block_until_ready(fn())
        times = {name: [] for name in calls}
        for _ in range(rounds):
            for name, fn in calls.items():
                t = time.perf_counter()
                jax.block_until_ready(fn())
                times[name].append(time.perf_counter() - t)
    # The whole pipeline reports the position in the world frame: object_to_world @ object-frame point.
    ours = np.asarray(whole.object_to_world) @ np.append(np.asarray(pos), 1.0)
    matches = bool(found) == (int(whole.status) == P.OK) and (
        not bool(found) or np.allclose(ours[:3], np.asarray(whole.grasp.position), atol=1e-4))
    ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    end = ms.pop("end_to_end")
    return {"platform": dev.platform, "device_kind": dev.device_kind, "rounds": rounds, "stages_ms": ms,
            "sum_of_stages_ms": sum(ms.values()), "end_to_end_ms": end, "status": P.STATUS_NAMES[int(whole.status)],
            "staged_matches_end_to_end": matches}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="ortho_latency.json")
    ap.add_argument("--arch", default="ggcnn", help="architecture (random weights unless --weights)")
    ap.add_argument("--weights", default=None, help="Keras GG-CNN .hdf5 (gg.nets.load_keras)")
    ap.add_argument("--size", type=int, default=500)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--platforms", nargs="+", default=None, help="default: every platform jax sees (cpu, gpu)")
    ap.add_argument("--profile", action="store_true", help="time each stage (interleaved) instead of batches")
    ap.add_argument("--note", default="", help="free text stored with the results (e.g. a shared machine)")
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
    if a.profile:
        out.update(benchmark="ortho_profile", machine=machine_info(), note=a.note)
    for plat in platforms:
        try:
            dev = jax.devices(plat)[0]
        except RuntimeError:
            print(f"{plat}: not available")
            continue
        if a.profile:
            r = profile_stages(dev, arch, params, depth, k, ext, a.repeats)
            out["devices"].append(r)
            print(f"{plat} ({r['device_kind']}), status {r['status']}, {r['rounds']} interleaved rounds; "
                  f"chained stages give the pipeline's grasp: {r['staged_matches_end_to_end']}")
            for name, t in r["stages_ms"].items():
                print(f"  {name:<16} {t:9.3f} ms")
            print(f"  {'sum of stages':<16} {r['sum_of_stages_ms']:9.3f} ms; whole jitted pipeline "
                  f"{r['end_to_end_ms']:.3f} ms (budget 20 ms)")
            continue
        r = bench_device(dev, arch, params, depth, k, ext, a.batch, a.repeats)
        out["devices"].append(r)
        print(f"{plat} ({r['device_kind']}), status {r['status']}, compile {r['compile_s']:.1f} s")
        for run in r["runs"]:
            print(f"  batch {run['batch']:>3}  {run['what']:<38} {run['median_ms']:9.2f} ms"
                  f"   {run['per_scene_ms']:8.2f} ms/scene")
    write_bytes_atomic(a.out, json.dumps(out, indent=2).encode())  # a temporary file of its own, then os.replace
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
