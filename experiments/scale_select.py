"""Choose the inference scale on validation objects (issue 18): resample, or not, before the network.

    python experiments/scale_select.py --preset full     # 450 validation scenes × 2 cameras
    python experiments/scale_select.py --preset ci       # a smoke run

A planar network grasps best at the object sizes, in pixels, that it was trained on
(`gg.nets.scale`). This runs the published RSS weights and the packaged GG-CNN and GG-CNN+
(or `--weights-dir`) top-down on the data engine's validation scenes (train-split objects whose
folder number ends in 5, never the test split) with the headline's two nadir cameras, once on
the image as it is and once per reference distance r, resampled by distance / r. It simulates
the top-1 grasp of each (MuJoCo C) and writes `<out>/scale_select.json` and `.md`; the
reference with the best mean success over both cameras is the one to use, per model.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.types import GGError

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@dataclasses.dataclass(frozen=True)
class Config:
    """Command: `python experiments/scale_select.py --preset full`.

    data: the data engine folder whose validation scenes are used. scenes: at most this many.
    references_m: reference distances tried (0 = the image as it is).
    """

    data: str = "data/simgrasp"
    scenes: int = 450
    cameras: tuple[tuple[str, float], ...] = (("thesis", 1.5), ("close", 0.5))
    references_m: tuple[float, ...] = (0.0, 0.75, 1.0)
    models: tuple[str, ...] = ("rss", "ggcnn", "ggcnn_plus")
    weights_dir: str = ""
    rss_weights: str = ""  # "" = ../shared/weights/ggcnn_rss_epoch29.hdf5
    seed: int = 0
    out: str = "results/scale"


PRESETS = {"full": dict(), "ci": dict(data="runs/simgrasp_ci", scenes=2, references_m=(0.0, 1.0), models=("ggcnn",),
                                      out="runs/scale_ci")}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def main(argv=None) -> int:
    from gg.config import parse_config

    try:
        cfg, _ = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                              aliases={"weights-dir": "weights_dir", "rss-weights": "rss_weights", "data": "data",
                                       "out": "out"})
        run(cfg)
    except GGError as e:
        print(f"scale_select: error: {e}", file=sys.stderr)
        return 2
    return 0


def run(cfg: Config) -> dict:
    from gg.nets.scale import scale_for_distance
    from gg.nets.weights import load_model
    from gg.pipelines import choose, planar_grasps, sim_success
    from gg.provenance import machine, simulator_digest
    from gg.rundir import RunDir, tree_digest
    from gg.sim.camera import Camera
    from gg.sim.datagen import EngineConfig, read_scenes, render_nadir, spaced_indices
    from gg.sim.objects import is_validation_object, load_objects, random_urdfs_paths

    t0 = time.perf_counter()
    man = json.loads((Path(cfg.data) / "manifest.json").read_text())
    ecfg = EngineConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in man["config"].items()})
    objects = load_objects(ecfg.split, indices=spaced_indices(ecfg.objects, len(random_urdfs_paths(ecfg.split))))
    scenes = read_scenes(Path(cfg.data), objects)
    if scenes is None:
        raise GGError(f"{cfg.data}/scenes.npz is missing; run experiments/data_engine.py first")
    names = [scenes.objects[i].name for i in scenes.object_index]
    val = np.flatnonzero([is_validation_object(n) for n in names])
    if len(val) == 0:  # tiny sets (ci): the last object
        val = np.flatnonzero(scenes.object_index == scenes.object_index.max())
    val = val[:cfg.scenes]
    scenes = scenes.take(val)
    n = len(scenes)
    log(f"{n} validation scenes of {len(set(scenes.object_index.tolist()))} objects")
    rss_path = cfg.rss_weights or SHARED / "weights" / "ggcnn_rss_epoch29.hdf5"
    nets = {m: load_model(m, weights_dir=cfg.weights_dir, rss_path=rss_path) for m in cfg.models}
    key = jax.random.key(cfg.seed)
    run_dir = RunDir(cfg.out)
    base = {"scenes": tree_digest((scenes.object_index, scenes.position, scenes.quaternion)),
            "simulator": simulator_digest(), "seed": cfg.seed, "k": 5}
    cells = {}
    for cam_name, distance in cfg.cameras:
        camera = Camera(distance_m=distance)
        depth = poses = None
        for m, (arch, params) in nets.items():
            for ref in cfg.references_m:
                ident = {**base, "camera": [cam_name, distance], "params": tree_digest(params), "reference_m": ref}
                name = f"cells/{cam_name}_{m}_{ref:g}.json"
                cell = run_dir.cached(name, ident)
                if cell is None:
                    if depth is None:
                        depth, poses = render_nadir(scenes, distance, camera)
                    scale = None if ref == 0 else scale_for_distance(distance, ref)
                    res = planar_grasps(arch, params, depth, poses, camera, k=5, scale=scale)
                    grasp, found, _ = choose(res)
                    res = sim_success(scenes, grasp, found, jax.random.fold_in(key, 1))
                    cell = run_dir.store(name, ident, {k: v for k, v in res.items() if k.startswith("sim/")})
                cells[f"{cam_name}/{m}/{ref}"] = cell
                log(f"{cam_name} {m} reference {ref or 'none'}: {cell['sim/successes']}/{n} = "
                    f"{cell['sim/success']:.3f}")
    best = {}
    for m in cfg.models:
        mean = {ref: float(np.mean([cells[f"{c}/{m}/{ref}"]["sim/success"] for c, _ in cfg.cameras]))
                for ref in cfg.references_m}
        best[m] = {"reference_m": max(mean, key=lambda r: (mean[r], -r)), "mean_success": mean}
    result = {"command": "python experiments/scale_select.py " + " ".join(sys.argv[1:]), "machine": machine(),
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "config": dataclasses.asdict(cfg),
              "n_scenes": n, "cells": cells, "best": best, "seconds": time.perf_counter() - t0}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "scale_select.json", (json.dumps(result, indent=1) + "\n").encode())
    write_bytes_atomic(out / "scale_select.md", markdown(result).encode())
    log(f"done in {result['seconds']:.0f} s: {out / 'scale_select.md'}")
    return result


def markdown(result: dict) -> str:
    cfg = result["config"]
    lines = ["# Inference scale, chosen on validation objects", "",
             f"- command: `{result['command']}`", f"- machine: {result['machine']}; date: {result['date']}",
             f"- {result['n_scenes']} validation scenes (train-split objects ending in 5), nadir cameras, "
             "top-1 grasp, MuJoCo C; reference 0 = the image as it is", "",
             "| model | reference (m) | " + " | ".join(f"{c} {d} m" for c, d in cfg["cameras"]) + " | mean |",
             "|---|---|" + "---|" * (len(cfg["cameras"]) + 1)]
    for m in cfg["models"]:
        for ref in cfg["references_m"]:
            vals = [result["cells"][f"{c}/{m}/{ref}"] for c, _ in cfg["cameras"]]
            cells = [f"{v['sim/success']:.1%} [{v['sim/wilson95'][0]:.1%}, {v['sim/wilson95'][1]:.1%}]" for v in vals]
            mean = result["best"][m]["mean_success"][ref]
            lines.append(f"| {m} | {ref or 'none'} | " + " | ".join(cells) + f" | {mean:.1%} |")
    lines += ["", "Chosen: " + ", ".join(f"{m}: {b['reference_m'] or 'none'}" for m, b in result["best"].items()), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
