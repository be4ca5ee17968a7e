"""The headline table (issue 18): top-down success on unseen objects, 1,000 trials a cell.

    python experiments/headline.py --preset full     # 100 test objects × 10 scenes, MuJoCo C
    python experiments/headline.py --preset ci       # a smoke run

Rows: the published RSS 2018 weights, the shipped GG-CNN and GG-CNN+, the antipodal sampler's
best candidate under an analytic score (`gg.sim.baselines`), and a random antipodal candidate.
Optional rows `<net>_ranked` (e.g. `ggcnn_plus_ranked`): the same antipodal candidates, ranked
by that network's quality at their centres (`gg.pipelines.scored_candidates`); rows
`<net>_fallback` (e.g. `ggcnn_plus_fallback`): that network's grasp, and the analytic row's where
the network has none (`gg.pipelines.with_fallback`).
Columns: a nadir camera at the thesis's 1.5 m (objects ~25 px) and a close one at 0.5 m
(~75 px), both 300 px, 40°. Every scene counts: a scene without a grasp is a failure.
The learned rows also simulate their 2nd–5th peaks, for the calibration of the quality
(success rate per predicted-quality bin) and the top-1 against the mean of the top-5.

Cells are stored per chunk of scenes in `<out>/cells/`, fingerprinted by the weights, the
scenes and the simulator, so a rerun (after kill -9 too) redoes nothing finished and a changed
input recomputes its cells. Writes `<out>/headline.json`, `headline.md` and
`calibration.png`.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gg.io import commit_tmp, unique_tmp
from gg.progress import emit, make_bar
from gg.stats import paired_diff_ci
from gg.types import GGError, exits_on_error
from configs.headline import PRESETS, Config


LEARNED = ("rss", "ggcnn", "ggcnn_plus")
LABELS = {"rss": "RSS 2018 weights (Cornell)", "ggcnn": "GG-CNN (ours)", "ggcnn_plus": "GG-CNN+ (ours)",
          "analytic": "antipodal + analytic score", "random": "random antipodal candidate"}
RANKED = {f"{m}_ranked": m for m in LEARNED}  # the sampler's candidates, ranked by the network
FALLBACK = {f"{m}_fallback": m for m in LEARNED}  # the network's grasp, the analytic one where it has none
NET_OF = {**RANKED, **FALLBACK}  # a derived row -> the network it runs
LABELS.update({r: f"antipodal + {LABELS[m].split(' (')[0]} score" for r, m in RANKED.items()})
LABELS.update({r: f"{LABELS[m].split(' (')[0]}, analytic where it finds none" for r, m in FALLBACK.items()})


def log(msg: str) -> None:
    emit(f"[{time.strftime('%H:%M:%S')}] {msg}")  # stdout, without tearing the progress bar


@exits_on_error("headline")
def main(argv=None) -> int:
    from gg.config import parse_config

    cfg, _ = parse_config(Config, PRESETS, argv, description=__doc__.split("\n\n")[0],
                          aliases={"weights-dir": "weights_dir", "rss-weights": "rss_weights",
                                   "backend": "backend", "out": "out"})
    run(cfg, "python experiments/headline.py " + " ".join(argv if argv is not None else sys.argv[1:]))
    return 0


def inference_from_validation(cfg: Config, nets: dict) -> Config:
    """`cfg` with scale_reference_m, threshold and tta read from `cfg.inference_from` (the
    `best` of `experiments/scale_select.py`'s JSON) for the loaded networks."""
    from gg.nets.pretrained import validated_settings

    if cfg.scale_reference_m or cfg.threshold or cfg.tta:
        raise GGError("give the inference settings either by inference_from or by scale_reference_m / threshold / "
                      "tta, not both (set inference_from= to use the fields)")
    chosen = validated_settings(cfg.inference_from, {m: params for m, (_, params) in nets.items()})
    refs = [(m, s.scale_reference_m) for m, s in chosen.items() if s.scale_reference_m]
    thresholds = [(m, s.threshold) for m, s in chosen.items() if s.threshold != 0.2]
    tta = [m for m, s in chosen.items() if s.tta]
    return dataclasses.replace(cfg, scale_reference_m=tuple(refs), threshold=tuple(thresholds), tta=tuple(tta))


def run(cfg: Config, command: str) -> dict:
    from gg.nets.weights import load_model
    from gg.provenance import simulator_digest
    from gg.rundir import RunDir, tree_digest
    from gg.sim.camera import Camera
    from gg.sim.datagen import render_nadir, spaced_indices, stored_scenes
    from gg.sim.objects import load_objects, random_urdfs_paths

    run_dir = RunDir(cfg.out, command=command)
    out = run_dir.path
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    objects = load_objects("test", indices=spaced_indices(cfg.objects, len(random_urdfs_paths("test"))))
    scenes = stored_scenes(out, objects, cfg.scenes_per_object, jax.random.fold_in(jax.random.key(cfg.seed), 1000),
                           log=log)
    n = len(scenes)
    log(f"{n} test scenes of {len(set(scenes.object_index.tolist()))} objects ready ({time.perf_counter() - t0:.0f} s)")
    sim_digest = simulator_digest()
    scenes_digest = tree_digest((scenes.position, scenes.quaternion))
    unknown = sorted(set(cfg.models) - set(LABELS))
    if unknown:
        raise GGError(f"unknown models {unknown}; use some of {sorted(LABELS)}")
    nets = {m: load_model(m, weights_dir=cfg.weights_dir, rss_path=cfg.rss_weights)
            for m in {NET_OF.get(m, m) for m in cfg.models} if m in LEARNED}
    if cfg.inference_from:
        cfg = inference_from_validation(cfg, nets)
    cells, calib, top1 = {}, {}, {}
    n_chunks = len(range(0, n, cfg.chunk))
    bar = make_bar(enabled=True, desc="headline chunks", unit="chunk",  # stderr, terminals only
                   total=len(cfg.cameras) * len(cfg.models) * n_chunks)
    for cam_name, distance in cfg.cameras:
        camera = Camera(distance_m=distance)
        depth, poses = render_nadir(scenes, distance, camera)
        log(f"{cam_name}: rendered {n} images")
        for model in cfg.models:
            ident, predict_kw = model_ident(cfg, model, nets, cam_name, distance, scenes_digest, sim_digest)
            rows = []  # per chunk: {"top1", "top1_stage", "choice", "success", "stage", "found", "quality"}
            for c0 in range(0, n, cfg.chunk):
                idx = np.arange(c0, min(c0 + cfg.chunk, n))
                name = f"cells/{cam_name}_{model}_{c0:05d}.json"
                chunk_id = {**ident, "rows": [int(idx[0]), int(idx[-1])]}
                cell = run_dir.cached(name, chunk_id)
                if cell is None:
                    if (out / name).is_file():
                        log(f"{out / name}: made with other weights, scenes, settings or simulator; recomputing")
                    cell = run_dir.store(name, chunk_id, chunk_trials(cfg, model, nets, scenes, idx, depth, poses,
                                                                      camera, distance, ident["peaks"], predict_kw))
                    log(f"{cam_name} {model} rows {idx[0]}-{idx[-1]}: top-1 {np.mean(cell['top1']):.3f}")
                rows.append(cell)
                bar.set_postfix_str(f"{cam_name} {model}", refresh=False)
                bar.update(1)
            cell, cal = summarise(rows, model, cam_name, distance, ident["peaks"])
            cells[f"{cam_name}/{model}"] = cell
            top1[f"{cam_name}/{model}"] = np.concatenate([np.asarray(r["top1"], float) for r in rows])
            if cal is not None:
                calib[f"{cam_name}/{model}"] = cal
            lo, hi = cell["wilson95"]
            log(f"{cam_name} {model}: {cell['successes']}/{n} = {cell['success']:.3f} [{lo:.3f}, {hi:.3f}]")
    bar.close()
    result = {**run_dir.provenance(), "config": dataclasses.asdict(cfg), "simulator": sim_digest,
              "n_scenes": n, "cells": cells, "differences": differences(top1, scenes.object_index, cfg),
              "seconds": time.perf_counter() - t0}
    run_dir.write_json("headline.json", result)
    run_dir.write_json("calibration.json", calib, indent=None)
    run_dir.write_text("headline.md", markdown(result, calib))
    plot_calibration(calib, out / "calibration.png")
    log(f"done in {time.perf_counter() - t0:.0f} s: {out / 'headline.md'}")
    return result


REFERENCES = ("rss", "analytic")  # the rows every network of ours is compared with, scene by scene


def differences(top1: dict, objects, cfg: Config) -> dict:
    """{"<camera>/<ours> - <reference>": Δ top-1 success, the scene-paired 95 % interval and the one that
    resamples objects (`gg.stats.clustered_diff_ci`)} for each network row of ours against each of
    `REFERENCES` that ran."""
    from gg.stats import paired_difference

    return {f"{cam_name}/{m} - {ref}": paired_difference(top1[f"{cam_name}/{m}"], top1[f"{cam_name}/{ref}"],
                                                         objects, seed=cfg.seed)
            for cam_name, _ in cfg.cameras
            for m in cfg.models if m not in REFERENCES and NET_OF.get(m, m) in LEARNED
            for ref in REFERENCES if ref in cfg.models}


def model_ident(cfg: Config, model: str, nets: dict, cam_name: str, distance: float, scenes_digest: str,
                sim_digest: str) -> tuple[dict, dict]:
    """(cache ident of a row's cells, predict_grasp keywords): every input that changes its trials."""
    from gg.rundir import tree_digest

    ident = {"model": model, "camera": [cam_name, distance], "scenes": scenes_digest, "simulator": sim_digest,
             "backend": cfg.backend, "seed": cfg.seed, "candidates": cfg.candidates,
             "peaks": cfg.peaks if model in LEARNED and model != "rss" else 1}
    net = NET_OF.get(model, model)
    if model in FALLBACK:  # the network's first usable peak among as many as its own row searches
        ident["network_peaks"] = cfg.peaks if net != "rss" else 1
    predict_kw = {}
    if net in nets:
        ident["params"] = tree_digest(nets[net][1])
        ref = dict(cfg.scale_reference_m).get(net, 0.0)
        if ref:
            ident["scale_reference_m"] = ref
        if net in dict(cfg.threshold) and model not in RANKED:  # ranked rows score candidates: no threshold
            predict_kw["threshold"] = ident["threshold"] = float(dict(cfg.threshold)[net])
        if net in cfg.tta:
            predict_kw["tta"] = ident["tta"] = True
    return ident, predict_kw


def chunk_trials(cfg: Config, model: str, nets: dict, scenes, idx: np.ndarray, depth: np.ndarray, poses: np.ndarray,
                 camera, distance: float, k_peaks: int, predict_kw: dict) -> dict:
    """One chunk of a row: the grasps of scenes `idx` and their MuJoCo trials.

    Every usable peak is simulated, all peaks in one call (one model build per object); the
    others are failures. Returns JSON lists: top1 (m,) bool, top1_stage (m,), choice (m,) (-1:
    none), success / stage / found / quality (m, k_peaks).
    """
    from gg.nets.scale import scale_for_distance
    from gg.pipelines import choose, planar_grasps, scored_candidates, sim_success, with_fallback
    from gg.sim.baselines import analytic_choice, random_choice, sample_image_candidates
    from gg.types import Grasp6D

    net = NET_OF.get(model, model)
    key = jax.random.fold_in(jax.random.key(cfg.seed), int(idx[0]))
    ref = dict(cfg.scale_reference_m).get(net, 0.0)
    scale = scale_for_distance(distance, ref) if ref else None
    batch = 16 if predict_kw.get("tta") else 64  # eight passes: a smaller batch bounds the memory
    if model in nets:
        res = planar_grasps(*nets[model], depth[idx], poses[idx], camera, k=k_peaks, scale=scale, batch=batch,
                            **predict_kw)
        grasp, found, choice = res.grasp, res.found, res.choice
        quality = np.asarray(res.pixels.quality, float)
    elif model in RANKED:  # the baselines' candidates (same key), ranked by the network
        grasp, found, quality = scored_candidates(*nets[net], depth[idx], poses[idx], camera,
                                                  jax.random.fold_in(key, 1), n=cfg.candidates, scale=scale,
                                                  batch=batch, **predict_kw)
        choice = np.where(found[:, 0], 0, -1)
    elif model in FALLBACK:  # the network's grasp; the analytic row's pick (same key) where it has none
        res = planar_grasps(*nets[net], depth[idx], poses[idx], camera, k=cfg.peaks if net != "rss" else 1,
                            scale=scale, batch=batch, **predict_kw)
        g_net, f_net, q_net = choose(res)
        cand = sample_image_candidates(depth[idx], poses[idx], camera, jax.random.fold_in(key, 1), n=cfg.candidates)
        g_an, f_an, q_an = analytic_choice(depth[idx], poses[idx], camera, cand)
        (g, q), f, used = with_fallback((g_net, q_net), f_net, (Grasp6D(*(np.asarray(x)[:, 0] for x in g_an)),
                                                                np.asarray(q_an)[:, 0]), np.asarray(f_an)[:, 0])
        grasp, found, quality = Grasp6D(*(np.asarray(x)[:, None] for x in g)), f[:, None], q[:, None]
        choice = np.where(f, 0, -1)
    else:
        cand = sample_image_candidates(depth[idx], poses[idx], camera, jax.random.fold_in(key, 1), n=cfg.candidates)
        pick = analytic_choice if model == "analytic" else random_choice
        grasp, found, quality = pick(depth[idx], poses[idx], camera, cand)
        choice = np.where(found[:, 0], 0, -1)
    m = sim_success(scenes.take(np.repeat(idx, k_peaks)),
                    Grasp6D(*(np.asarray(x).reshape((-1,) + np.asarray(x).shape[2:]) for x in grasp)),
                    np.asarray(found).reshape(-1), jax.random.fold_in(key, 10), backend=cfg.backend)
    succ = m["per_scene/success"].reshape(len(idx), k_peaks)
    stage = m["per_scene/stage"].astype(object).reshape(len(idx), k_peaks)
    rows_i = np.arange(len(idx))
    top1 = np.where(choice >= 0, succ[rows_i, np.maximum(choice, 0)], False)
    top1_stage = np.where(choice >= 0, stage[rows_i, np.maximum(choice, 0)], "no_grasp")
    cell = {"top1": top1.tolist(), "top1_stage": top1_stage.tolist(), "choice": np.asarray(choice).tolist(),
            "success": succ.tolist(), "stage": stage.tolist(), "found": np.asarray(found).tolist(),
            "quality": np.where(np.asarray(found), quality, 0.0).round(5).tolist()}
    if model in FALLBACK:
        cell["fallback"] = used.tolist()  # the scenes that took the analytic grasp
    return cell


def summarise(rows: list[dict], model: str, cam_name: str, distance: float, k_peaks: int) -> tuple[dict, dict | None]:
    """(table cell, calibration data or None) of a row's chunks: success, Wilson 95 %, failure stages,
    and for the learned rows the quality figures (top-1 against the mean of the top-5 peaks)."""
    from gg.stats import wilson_interval

    top1 = np.concatenate([np.asarray(r["top1"], bool) for r in rows])
    top1_stage = np.concatenate([np.asarray(r["top1_stage"], object) for r in rows])
    choice = np.concatenate([np.asarray(r["choice"], int) for r in rows])
    succ = np.concatenate([np.asarray(r["success"], bool) for r in rows])
    found = np.concatenate([np.asarray(r["found"], bool) for r in rows])
    quality = np.concatenate([np.asarray(r["quality"], float) for r in rows])
    n = len(top1)
    ok = int(top1.sum())
    lo, hi = wilson_interval(ok, n)
    stages = {s: int(np.sum(top1_stage == s)) for s in sorted(set(top1_stage.tolist()))}
    cell = {"model": model, "camera": cam_name, "distance_m": distance, "trials": n, "successes": ok,
            "success": ok / n, "wilson95": [lo, hi], "stages": stages}
    if model in FALLBACK:
        cell["fallback_scenes"] = int(sum(np.sum(r["fallback"]) for r in rows))
    calib = None
    q1 = np.where(choice >= 0, quality[np.arange(n), np.maximum(choice, 0)], 0.0)
    if k_peaks > 1:
        cell["top5_mean_success"] = float(succ.mean())
        cell["top5_found_mean_success"] = float(succ[found].mean()) if found.any() else None
        cell["peaks_found_mean"] = float(found.sum(1).mean())
        cell["top1_minus_top5_mean"] = float(top1.mean() - succ.mean())
        cell["top1_minus_top5_ci95"] = list(paired_diff_ci(top1, succ.mean(1)))
        cell["max_quality_median"] = float(np.median(q1))
        cell["max_quality_p90"] = float(np.quantile(q1, 0.9))
        cell["share_max_quality_ge_0.8"] = float(np.mean(q1 >= 0.8))
        calib = {"quality": quality[found].tolist(), "success": succ[found].tolist()}
    elif model in LEARNED:
        cell["max_quality_median"] = float(np.median(q1))
        cell["share_max_quality_ge_0.8"] = float(np.mean(q1 >= 0.8))
    return cell, calib


def calibration_bins(quality, success, edges=(-np.inf, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0, np.inf)):
    """[(lo, hi, n, success rate)] of grasps binned by predicted quality (the heads are unbounded:
    the first and last bins are open)."""
    q, s = np.asarray(quality, float), np.asarray(success, bool)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (q >= lo) & (q < hi)
        out.append((lo, hi, int(sel.sum()), float(s[sel].mean()) if sel.any() else None))
    return out


def bin_label(lo: float, hi: float) -> str:
    if not np.isfinite(lo):
        return f"< {hi:.1f}"
    if not np.isfinite(hi):
        return f"≥ {lo:.1f}"
    return f"[{lo:.1f}, {hi:.1f})"


def plot_calibration(calib: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.plot([0, 1], [0, 1], ":", color="grey", label="calibrated")
    for name, c in sorted(calib.items()):
        bins = [b for b in calibration_bins(c["quality"], c["success"]) if b[2] >= 10]
        q = np.asarray(c["quality"], float)
        mid = [float(q[(q >= b[0]) & (q < b[1])].mean()) for b in bins]
        ax.plot(mid, [b[3] for b in bins], "o-", label=name)
    ax.set_xlabel("predicted quality (smoothed peak; mean of the bin)")
    ax.set_ylabel("simulated success rate")
    ax.set_xlim(0, 1.5)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("Quality calibration, test objects (bins with ≥ 10 grasps)", fontsize=9)
    fig.tight_layout()
    tmp = unique_tmp(path)
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    commit_tmp(tmp, path)


def pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def markdown(result: dict, calib: dict) -> str:
    cfg = result["config"]
    cams = [c[0] for c in cfg["cameras"]]
    lines = [
        "# Headline: top-down grasp success on unseen objects",
        "",
        f"- command: `{result['command']}`",
        f"- machine: {result['machine']}; commit {result['commit']}; date: {result['date']}; wall time of this "
        f"invocation {result['seconds'] / 60:.0f} min (cells finished by earlier runs of the same settings are "
        "read back)",
        f"- scenes: {result['n_scenes']} ({cfg['objects']} test-split random_urdfs objects, folders ending in 0, "
        f"× {cfg['scenes_per_object']} resting poses); trials: MuJoCo C (`gg.sim.trials`, backend `{cfg['backend']}`)",
        "- cameras: nadir, 300 px, 40° vertical field of view, at " + ", ".join(
            f"{n} {d:g} m" for n, d in cfg["cameras"]) + "; simulator sha256 " + result["simulator"][:12],
        "- every scene counts; a scene without a grasp is a failure (`no_grasp`). Intervals: Wilson 95 %.",
        "- inference scale (`gg.nets.scale`, chosen on validation objects by `experiments/scale_select.py`"
        + (f", read from `{cfg['inference_from']}`" if cfg.get("inference_from") else "") + "): "
        + (", ".join(f"{LABELS[m]}: images resampled by distance / {r:g} m" for m, r in cfg["scale_reference_m"])
           if cfg["scale_reference_m"] else "none (every network sees the images as they are)"),
        "- quality threshold (chosen there too): " + ", ".join(
            [f"{LABELS[m]}: {t:g}" for m, t in cfg.get("threshold", [])] + ["others 0.2 (predict_grasp's default)"])
        + "; test-time augmentation (`gg.nets.tta`, 8 flips and turns): "
        + (", ".join(LABELS[m] for m in cfg.get("tta", [])) or "none"),
        "- `antipodal + <network> score` rows: the analytic row's candidates (same sampler, same key), the "
        "pick by the network's smoothed quality at each candidate's centre (`gg.pipelines.scored_candidates`)",
        "- `<network>, analytic where it finds none` rows: the network's grasp (as its own row), and the analytic "
        "row's where the network has none (`gg.pipelines.with_fallback`)"
        + "".join(f"; {LABELS[m]}, {c}: {result['cells'][f'{c}/{m}']['fallback_scenes']} scenes"
                  for m in cfg["models"] if m in FALLBACK for c in cams if f"{c}/{m}" in result["cells"]),
        "",
        "| model | " + " | ".join(f"{c}: success | 95 % CI" for c in cams) + " |",
        "|---|" + "---|---|" * len(cams),
    ]
    for m in cfg["models"]:
        row = [LABELS[m]]
        for c in cams:
            cell = result["cells"].get(f"{c}/{m}")
            row += [f"{cell['successes']}/{cell['trials']} = {pct(cell['success'])}",
                    f"{pct(cell['wilson95'][0])} – {pct(cell['wilson95'][1])}"] if cell else ["–", "–"]
        lines.append("| " + " | ".join(row) + " |")
    diffs = result.get("differences") or {}
    if diffs:
        lines += ["", "## Ours against the RSS weights and the analytic baseline, scene by scene", "",
                  "Δ = top-1 success of ours − the other row's, in points, on the same scenes. The scene-paired "
                  "interval treats the 1,000 scenes as independent; the object interval resamples the 100 "
                  "objects (`gg.stats.clustered_diff_ci`, percentile bootstrap), which is the one that says "
                  "whether the ordering would hold on another set of objects.", "",
                  "| ours | other | camera | Δ | scene-paired 95 % | objects 95 % |", "|---|---|---|---|---|---|"]
        for key, d in diffs.items():
            cam, pair = key.split("/", 1)
            m, ref = pair.split(" - ")
            lines.append(f"| {LABELS[m]} | {LABELS[ref]} | {cam} | {100 * d['diff']:+.1f} | "
                         f"{100 * d['paired95'][0]:+.1f} – {100 * d['paired95'][1]:+.1f} | "
                         f"{100 * d['objects95'][0]:+.1f} – {100 * d['objects95'][1]:+.1f} |")
    lines += ["", "## Failure stages (top-1)", "", "| model | camera | stages |", "|---|---|---|"]
    for m in cfg["models"]:
        for c in cams:
            cell = result["cells"].get(f"{c}/{m}")
            if cell:
                lines.append(f"| {LABELS[m]} | {c} | "
                             + ", ".join(f"{k} {v}" for k, v in cell["stages"].items()) + " |")
    lines += ["", "## Quality: does the score rank grasps?", "",
              "Top-1 is the pipeline's grasp (the best peak whose gripper clears the table); the top-5 mean",
              "counts every one of the 5 best peaks (a peak that is missing or unusable counts as a failure);",
              "the found-peaks mean averages only the peaks that exist and are usable (peaks are at least",
              "20 px apart, so a small object has fewer than 5).",
              "",
              "| model | camera | top-1 | mean of top-5 peaks | top-1 − top-5 mean (95 % CI) "
              "| mean of found peaks (peaks per image) | median top-1 quality | 90th pct | top-1 quality ≥ 0.8 |",
              "|---|---|---|---|---|---|---|---|---|"]
    for m in cfg["models"]:
        for c in cams:
            cell = result["cells"].get(f"{c}/{m}")
            if cell and "top5_mean_success" in cell:
                lines.append(f"| {LABELS[m]} | {c} | {pct(cell['success'])} | {pct(cell['top5_mean_success'])} | "
                             f"{100 * cell['top1_minus_top5_mean']:+.1f} pts "
                             f"({100 * cell['top1_minus_top5_ci95'][0]:+.1f}, "
                             f"{100 * cell['top1_minus_top5_ci95'][1]:+.1f}) | {pct(cell['top5_found_mean_success'])} "
                             f"({cell['peaks_found_mean']:.2f}) | {cell['max_quality_median']:.3f} | "
                             f"{cell['max_quality_p90']:.3f} | {pct(cell['share_max_quality_ge_0.8'])} |")
    lines += ["", "Calibration (success rate per predicted-quality bin, all simulated peaks; `calibration.png`):", "",
              "| model | camera | "
              + " | ".join(bin_label(lo, hi) for lo, hi, _, _ in calibration_bins([], [])) + " |",
              "|---|---|" + "---|" * len(calibration_bins([], []))]
    for name, c in sorted(calib.items()):
        cam, m = name.split("/")
        bins = calibration_bins(c["quality"], c["success"])
        lines.append(f"| {LABELS[m]} | {cam} | " + " | ".join(
            "–" if b[3] is None else f"{pct(b[3])} (n={b[2]})" for b in bins) + " |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
