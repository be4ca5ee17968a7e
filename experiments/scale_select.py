"""Choose the inference settings on validation objects (issue 18): scale, then threshold and TTA.

    python experiments/scale_select.py --preset full     # 450 validation scenes × 2 cameras
    python experiments/scale_select.py --preset ci       # a smoke run

A planar network grasps best at the object sizes, in pixels, that it was trained on
(`gg.nets.scale`). This runs the published RSS weights and the packaged GG-CNN and GG-CNN+
(or `--weights-dir`) top-down on the data engine's validation scenes (train-split objects whose
folder number ends in 5, never the test split) with the headline's two nadir cameras, once on
the image as it is and once per reference distance r, resampled by distance / r. It simulates
the top-1 grasp of each (MuJoCo C); the reference with the best mean success over both cameras
is the one to use, per model.

Then, at each model's chosen reference, it tries the other `variants` of `predict_grasp`: the
quality threshold (0: the best peak is taken however low its quality, so that an image always
has a grasp when the network sees anything) and the eight-fold test-time augmentation
(`tta`, `gg.nets.tta`). The variant with the best mean success wins (ties: the earlier one).
The antipodal sampler's analytic baseline (`gg.sim.baselines`) is simulated on the same scenes
for reference, and so are the same candidates ranked by the `ranked` networks' quality at their
centres (`gg.pipelines.scored_candidates`, at the network's chosen reference and TTA).
Writes `<out>/scale_select.json` and `.md`.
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
from gg.progress import emit, make_bar
from gg.types import GGError, exits_on_error
from configs.scale_select import PRESETS, Config


def log(msg: str) -> None:
    emit(f"[{time.strftime('%H:%M:%S')}] {msg}")  # stdout, without tearing the progress bar


@exits_on_error("scale_select")
def main(argv=None) -> int:
    from gg.config import parse_config

    def flags(p):
        p.add_argument("--ship", action="store_true",
                       help="store each chosen setting in the meta of the weights it was chosen for (not RSS)")

    cfg, a = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"weights-dir": "weights_dir", "rss-weights": "rss_weights", "data": "data",
                                   "out": "out"}, extra=flags)
    result = run(cfg)
    if a.ship:
        ship(cfg, result)
    return 0


def stored(res: dict) -> dict:
    """A cell's stored value: the `sim/` metrics and the per-scene verdicts (0/1, for paired comparisons)."""
    return {**{k: v for k, v in res.items() if k.startswith("sim/")},
            "per_scene/success": np.asarray(res["per_scene/success"], int).tolist()}


def best_cell(result: dict, m: str, cam: str) -> dict:
    """The cell of model m's chosen reference and variant on camera `cam`."""
    b, first = result["best"][m], result["config"]["variants"][0][0]
    return result["cells"][f"{cam}/{m}/{b['reference_m']}" + ("" if b["variant"] == first else f"/{b['variant']}")]


def run(cfg: Config) -> dict:
    from gg.nets.scale import scale_for_distance
    from gg.nets.weights import load_model
    from gg.pipelines import choose, planar_grasps, scored_candidates, sim_success
    from gg.provenance import machine, simulator_digest
    from gg.rundir import RunDir, tree_digest
    from gg.sim.camera import Camera
    from gg.sim.datagen import engine_config, read_scenes, render_nadir, spaced_indices, validation_scenes
    from gg.sim.objects import load_objects, random_urdfs_paths
    from gg.types import Grasp6D

    t0 = time.perf_counter()
    if cfg.paired_with and cfg.paired_with not in cfg.models:
        raise GGError(f"paired_with={cfg.paired_with!r} is not one of the models {', '.join(cfg.models)}")
    _, ecfg = engine_config(cfg.data)
    objects = load_objects(ecfg.split, indices=spaced_indices(ecfg.objects, len(random_urdfs_paths(ecfg.split))))
    scenes = read_scenes(Path(cfg.data), objects)
    if scenes is None:
        raise GGError(f"{cfg.data}/scenes.npz is missing; run experiments/data_engine.py first")
    val = np.flatnonzero(validation_scenes(scenes))
    if len(val) == 0:  # tiny sets (ci): the last object
        val = np.flatnonzero(scenes.object_index == scenes.object_index.max())
    val = val[:cfg.scenes]
    scenes = scenes.take(val)
    n = len(scenes)
    log(f"{n} validation scenes of {len(set(scenes.object_index.tolist()))} objects")
    nets = {m: load_model(m, weights_dir=cfg.weights_dir, rss_path=cfg.rss_weights) for m in cfg.models}
    key = jax.random.key(cfg.seed)
    run_dir = RunDir(cfg.out)
    base = {"scenes": tree_digest((scenes.object_index, scenes.position, scenes.quaternion)),
            "simulator": simulator_digest(), "seed": cfg.seed, "k": 5}
    cells, images = {}, {}
    # cells a camera: each reference per model, the other variants per model, the baseline and its rankings
    per_camera = (len(nets) * len(cfg.references_m) + len(cfg.models) * (len(cfg.variants) - 1)
                  + (1 + sum(m in nets for m in cfg.ranked) if cfg.baseline else 0))
    bar = make_bar(enabled=True, desc="scale_select cells", unit="cell",  # stderr, terminals only
                   total=len(cfg.cameras) * per_camera)

    def step(text):
        bar.set_postfix_str(text, refresh=False)
        bar.update(1)

    def rendered(cam_name, distance):
        if cam_name not in images:
            images[cam_name] = render_nadir(scenes, distance, Camera(distance_m=distance))
        return images[cam_name]

    def cell_of(cam_name, distance, m, ref, variant):
        name_v, threshold, tta = variant
        ident = {**base, "camera": [cam_name, distance], "params": tree_digest(nets[m][1]), "reference_m": ref}
        if (threshold, tta) != (0.2, False):  # the default's cells keep their ids
            ident.update(threshold=threshold, tta=tta)
        suffix = "" if (threshold, tta) == (0.2, False) else f"_t{threshold:g}" + ("_tta" if tta else "")
        name = f"cells/{cam_name}_{m}_{ref:g}{suffix}.json"
        cell = run_dir.cached(name, ident)
        if cell is None:
            camera = Camera(distance_m=distance)
            depth, poses = rendered(cam_name, distance)
            scale = None if ref == 0 else scale_for_distance(distance, ref)
            res = planar_grasps(*nets[m], depth, poses, camera, k=5, scale=scale, threshold=threshold, tta=tta,
                                batch=16 if tta else 64)  # eight passes: a smaller batch bounds the memory
            grasp, found, _ = choose(res)
            res = sim_success(scenes, grasp, found, jax.random.fold_in(key, 1))
            cell = run_dir.store(name, ident, stored(res))
        log(f"{cam_name} {m} reference {ref or 'none'} {name_v}: {cell['sim/successes']}/{n} = "
            f"{cell['sim/success']:.3f}")
        step(f"{cam_name} {m} {ref:g} {name_v}")
        return cell

    def top1_cell(name, ident, cam_name, distance, grasps_fn):
        """The cached cell `name`, or the simulated top-1 of grasps_fn(depth, poses, camera) -> (grasp, found)."""
        cell = run_dir.cached(name, ident)
        if cell is None:
            camera = Camera(distance_m=distance)
            grasp, found = grasps_fn(*rendered(cam_name, distance), camera)
            res = sim_success(scenes, Grasp6D(*(np.asarray(x)[:, 0] for x in grasp)), found[:, 0],
                              jax.random.fold_in(key, 1))
            cell = run_dir.store(name, ident, stored(res))
        return cell

    default = cfg.variants[0]
    for cam_name, distance in cfg.cameras:
        for m in nets:
            for ref in cfg.references_m:
                cells[f"{cam_name}/{m}/{ref}"] = cell_of(cam_name, distance, m, ref, default)
    mean_of = lambda key_of: float(np.mean([cells[key_of(c)]["sim/success"] for c, _ in cfg.cameras]))
    best = {}
    for m in cfg.models:
        mean = {ref: mean_of(lambda c: f"{c}/{m}/{ref}") for ref in cfg.references_m}
        ref = max(mean, key=lambda r: (mean[r], -r))
        for v in cfg.variants[1:]:
            for cam_name, distance in cfg.cameras:
                cells[f"{cam_name}/{m}/{ref}/{v[0]}"] = cell_of(cam_name, distance, m, ref, v)
        var_mean = {v[0]: mean_of(lambda c: f"{c}/{m}/{ref}" + ("" if v == default else f"/{v[0]}"))
                    for v in cfg.variants}
        v_best = max(cfg.variants, key=lambda v: (var_mean[v[0]], -cfg.variants.index(v)))
        best[m] = {"reference_m": ref, "mean_success": mean, "variant": v_best[0], "threshold": v_best[1],
                   "tta": v_best[2], "variant_mean_success": var_mean, "params": tree_digest(nets[m][1])}
    if cfg.baseline:
        from gg.sim.baselines import analytic_choice, sample_image_candidates

        for cam_name, distance in cfg.cameras:
            ident = {**base, "camera": [cam_name, distance], "model": "analytic", "candidates": cfg.candidates}
            name = f"cells/{cam_name}_analytic.json"
            cell = top1_cell(name, ident, cam_name, distance, lambda depth, poses, camera: analytic_choice(
                depth, poses, camera, sample_image_candidates(depth, poses, camera, jax.random.fold_in(key, 2),
                                                              n=cfg.candidates))[:2])
            cells[f"{cam_name}/analytic"] = cell
            log(f"{cam_name} analytic: {cell['sim/successes']}/{n} = {cell['sim/success']:.3f}")
            step(f"{cam_name} analytic")
            for m in (m for m in cfg.ranked if m in nets):  # the same candidates, ranked by the network
                b = best[m]
                ident = {**base, "camera": [cam_name, distance], "model": f"{m}_ranked", "candidates": cfg.candidates,
                         "params": tree_digest(nets[m][1]), "reference_m": b["reference_m"], "tta": b["tta"]}
                name = f"cells/{cam_name}_{m}_ranked.json"
                scale = None if b["reference_m"] == 0 else scale_for_distance(distance, b["reference_m"])
                cell = top1_cell(name, ident, cam_name, distance, lambda depth, poses, camera: scored_candidates(
                    *nets[m], depth, poses, camera, jax.random.fold_in(key, 2), n=cfg.candidates, scale=scale,
                    tta=b["tta"], batch=16 if b["tta"] else 64)[:2])
                cells[f"{cam_name}/{m}_ranked"] = cell
                log(f"{cam_name} {m} ranking the candidates: {cell['sim/successes']}/{n} = {cell['sim/success']:.3f}")
                step(f"{cam_name} {m} ranked")
    bar.close()
    result = {"command": "python experiments/scale_select.py " + " ".join(sys.argv[1:]), "machine": machine(),
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "config": dataclasses.asdict(cfg),
              "n_scenes": n, "cells": cells, "best": best, "seconds": time.perf_counter() - t0}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "scale_select.json", (json.dumps(result, indent=1) + "\n").encode())
    write_bytes_atomic(out / "scale_select.md", markdown(result).encode())
    log(f"done in {result['seconds']:.0f} s: {out / 'scale_select.md'}")
    return result


def ship(cfg: Config, result: dict) -> None:
    """Write the chosen `gg.nets.InferenceSettings` into the meta of the checkpoints they were chosen
    for (`--weights-dir`, else the packaged ones), refusing a file whose params are not the evaluated ones."""
    from gg.nets.checkpoint import load_checkpoint, save_checkpoint
    from gg.nets.pretrained import PRETRAINED, pretrained_path
    from gg.rundir import tree_digest

    for m in cfg.models:
        if m not in PRETRAINED:
            continue
        path = Path(cfg.weights_dir) / f"{m}.msgpack" if cfg.weights_dir else pretrained_path(m)
        ck = load_checkpoint(path)
        if result["best"][m]["params"] != tree_digest(ck.params):
            raise GGError(f"{path} holds other params than the ones evaluated; rerun scale_select on it first")
        b = result["best"][m]
        settings = {"scale_reference_m": b["reference_m"] or None, "threshold": b["threshold"], "tta": b["tta"],
                    "chosen_by": result["command"], "date": result["date"]}
        save_checkpoint(path, arch=ck.arch, params=ck.params, config=ck.config,
                        meta={**(ck.meta or {}), "inference": settings})
        log(f"{path}: inference settings {settings}")


def markdown(result: dict) -> str:
    cfg = result["config"]
    lines = ["# Inference settings (scale, threshold, TTA), chosen on validation objects", "",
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
    chosen = ", ".join(f"{m}: {b['reference_m'] or 'none'}" for m, b in result["best"].items())
    lines += ["", "Chosen reference: " + chosen,
              "", "## Threshold and test-time augmentation, at each model's chosen reference", "",
              "| model | variant (threshold, tta) | " + " | ".join(f"{c} {d} m" for c, d in cfg["cameras"])
              + " | mean |",
              "|---|---|" + "---|" * (len(cfg["cameras"]) + 1)]
    for m in cfg["models"]:
        b = result["best"][m]
        for name, threshold, tta in cfg["variants"]:
            key = "" if name == cfg["variants"][0][0] else f"/{name}"
            vals = [result["cells"][f"{c}/{m}/{b['reference_m']}{key}"] for c, _ in cfg["cameras"]]
            cells = [f"{v['sim/success']:.1%} [{v['sim/wilson95'][0]:.1%}, {v['sim/wilson95'][1]:.1%}]" for v in vals]
            lines.append(f"| {m} | {name} ({threshold:g}, {'on' if tta else 'off'}) | " + " | ".join(cells)
                         + f" | {b['variant_mean_success'][name]:.1%} |")
    if any(k.endswith("/analytic") for k in result["cells"]):
        vals = [result["cells"][f"{c}/analytic"] for c, _ in cfg["cameras"]]
        cells = [f"{v['sim/success']:.1%} [{v['sim/wilson95'][0]:.1%}, {v['sim/wilson95'][1]:.1%}]" for v in vals]
        lines.append("| antipodal + analytic score (reference) | – | " + " | ".join(cells)
                     + f" | {np.mean([v['sim/success'] for v in vals]):.1%} |")
        for m in cfg.get("ranked", ()):
            vals = [result["cells"].get(f"{c}/{m}_ranked") for c, _ in cfg["cameras"]]
            if all(vals):
                cells = [f"{v['sim/success']:.1%} [{v['sim/wilson95'][0]:.1%}, {v['sim/wilson95'][1]:.1%}]"
                         for v in vals]
                lines.append(f"| antipodal + {m} score (same candidates) | – | " + " | ".join(cells)
                             + f" | {np.mean([v['sim/success'] for v in vals]):.1%} |")
    lines += ["", "Chosen: " + ", ".join(f"{m}: reference {b['reference_m'] or 'none'}, {b['variant']}"
                                          for m, b in result["best"].items()), ""]
    base = cfg.get("paired_with")
    if base:
        from gg.stats import paired_diff_ci

        lines += [f"## Paired against {base} (each at its chosen setting; the same scenes and trial key)", "",
                  "Δ = success of the model − success of " + base + ", percentage points, 95 % interval over "
                  "scene pairs (`gg.stats.paired_diff_ci`).", "",
                  "| model | " + " | ".join(f"{c} {d} m" for c, d in cfg["cameras"]) + " | both cameras |",
                  "|---|" + "---|" * (len(cfg["cameras"]) + 1)]
        for m in (m for m in cfg["models"] if m != base):
            a = [best_cell(result, m, c)["per_scene/success"] for c, _ in cfg["cameras"]]
            b = [best_cell(result, base, c)["per_scene/success"] for c, _ in cfg["cameras"]]
            fmt = lambda x, y: (f"{100 * (np.mean(x) - np.mean(y)):+.1f} "
                                "({:+.1f}, {:+.1f})".format(*(100 * v for v in paired_diff_ci(x, y))))
            lines.append(f"| {m} | " + " | ".join(fmt(x, y) for x, y in zip(a, b))
                         + f" | {fmt(sum(a, []), sum(b, []))} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
