"""Off-nadir grasping: straight-in vs orthographic vs top-down, GG-CNN and GG-CNN+ (issue 6).

The shape of the thesis's Tables 5.2 (straight-in) and 5.4 (orthographic pipeline), §5.3: every
test-split object is dropped `scenes_per_object` times (gg.sim.make_scenes, stored in HDF5 and
reused), seen by a camera 1.5 m from the object at 30/60/90° elevation (40° vertical fov), and
grasped once per scene, model and pipeline in the MuJoCo grasp trial (gg.sim.run_trials):

- straight_in: the network on the oblique 300×300 depth image (gg.predict_grasp), the pixel
  grasp executed along the camera's optical axis (gg.sim.grasps_from_pixels, "straight_in").
- ortho: the orthographic pipeline on the 500×500 image (gg.ortho.predict_grasp_6dof_batch,
  entropy view selection, 80 px padding as the thesis's evaluation).
- top_down: the nadir baseline, 300×300, approach = world -z (only at 90°).

The planar pipelines execute the best valid peak, as the thesis describes its straight-in
baseline (and as its code effectively did: its table-collision check always passed,
ORIGINAL_CODE.md §9.2 item 4c). With `--clearance-check` they instead take the first of the k
best peaks whose gripper clears the table (gg.sim.hits_table), the check that code meant to
make; the orthographic pipeline always makes that choice with its own jaw check.

Every scene counts. A scene for which a pipeline gives no grasp (no peak above the quality
threshold, every peak's gripper in the table, or an orthographic status other than OK) is a
failure with its own stage "no_grasp", never dropped from the denominator (the thesis's
evaluation dropped such scenes, ORIGINAL_CODE.md §9.2 items 4e and 5).

Outputs: `<out>.md` (table with Wilson 95 % intervals and the failure-stage breakdown, headed by
the command, date, git commit, machine and weights), `<out>.json`, `<out>.png` (success vs
elevation with the intervals). Work files in `<out>_work/`: `scenes.h5`, one JSON of predicted
grasps per (model, pipeline, elevation) row (`pred/`, written as each row is predicted) and one
of its verdicts (`rows/`, after the batched trials), all written atomically; a rerun skips rows
and predictions whose fingerprint (scenes, camera, weights, settings, trial physics and
simulator code) is unchanged, so an interrupted run loses no finished step.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

# runnable as a script from the repository root
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gg.checkpoint import load_checkpoint  # noqa: E402
from gg.nets import load_keras  # noqa: E402
from gg.nets.postprocess import predict_grasp  # noqa: E402
from gg.ortho import OK, STATUS_NAMES, VIEW_NAMES, OrthoSettings, predict_grasp_6dof_batch  # noqa: E402
from gg.sim import (DEFAULT_GRIPPER, DEFAULT_WORLD, STAGE_NAMES, Camera, Grasp, Scenes, camera_poses, check_backend,  # noqa: E402
                    grasp_from_pose, grasps_from_pixels, hits_table, intrinsics, load_objects, load_scenes,
                    make_scenes, render_depth, run_trials, scene_settings, scene_targets)
from gg.sim.trials import DEFAULT_PROTOCOL  # noqa: E402
from gg.stats import wilson_interval  # noqa: E402
from gg.types import GGError  # noqa: E402
from gg.provenance import machine, simulator_digest

MODELS = ("ggcnn", "ggcnn_plus")
MODEL_LABELS = {"ggcnn": "GG-CNN", "ggcnn_plus": "GG-CNN+"}
PIPELINES = ("straight_in", "ortho", "top_down")
NO_GRASP = "no_grasp"
FAILURE_STAGES = (NO_GRASP,) + STAGE_NAMES[1:]
REASON_NO_PEAK = "no peak above the quality threshold"
REASON_TABLE = "every peak's gripper hits the table"
REASON_NONFINITE = "non-finite grasp"


@dataclasses.dataclass
class Config:
    """Settings of the off-nadir table. The full table (thesis protocol, GPU):

        python experiments/offnadir.py --objects 100 --scenes-per-object 5 --elevations 30 60 90 \\
            --models ggcnn ggcnn_plus --pipelines straight_in ortho top_down --backend mjx \\
            --out results/offnadir

    Weights: `gg.nets.load_pretrained(model)` when that module exists, unless --weights-ggcnn /
    --weights-ggcnn-plus give a Keras .hdf5 or a gg .msgpack checkpoint.
    """

    objects: int = 100  # first N test-split objects (random_urdfs folders ending in 0)
    scenes_per_object: int = 5
    elevations: tuple[float, ...] = (30.0, 60.0, 90.0)  # degrees above the ground
    models: tuple[str, ...] = MODELS
    pipelines: tuple[str, ...] = PIPELINES  # top_down runs only at 90°
    backend: str = "auto"  # trials: "c" (MuJoCo C), "mjx", or "auto" (mjx on a GPU, else c)
    weights_ggcnn: str = ""
    weights_ggcnn_plus: str = ""
    out: str = "results/offnadir"  # writes <out>.md/.json/.png and <out>_work/
    seed: int = 0
    distance_m: float = 1.5  # camera to object (thesis)
    fov_y_deg: float = 40.0
    size_planar: int = 300  # straight-in and top-down images (thesis)
    size_ortho: int = 500  # orthographic pipeline input (thesis)
    k: int = 5  # peaks tried per scene (thesis n_attempts)
    threshold: float = 0.2  # peak quality threshold (both pipelines)
    clearance_check: bool = False  # planar pipelines: skip peaks whose gripper hits the table
    view: str = "entropy"  # orthographic view selection
    padding: int = 80  # orthographic synthetic image padding, px (thesis evaluation)
    net_batch: int = 32  # images per predict_grasp call
    ortho_batch: int = 8  # scenes per predict_grasp_6dof_batch call
    trial_batch: int = 0  # trials per run_trials call, whole rows (0: all pending rows at once)
    mjx_max_batch: int = 0  # run_trials(max_batch=...) for mjx (0: whole buckets)


class Model(NamedTuple):
    arch: object
    params: object
    source: str  # where the weights came from
    digest: str  # sha256 of the param bytes


class RowGrasps(NamedTuple):
    """One (model, pipeline, elevation) row's grasps: fields (S, ...) over the scenes."""

    grasp: Grasp  # numpy, world frame; rows without a grasp hold zeros
    has_grasp: np.ndarray  # (S,) bool
    reason: list  # (S,) str, "" when there is a grasp
    view: np.ndarray  # (S,) int, orthographic view (-1 for the planar pipelines)


# ---------------------------------------------------------------------------------------------
# Small helpers


def _sha(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _log(msg: str) -> None:
    print(f"[offnadir {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _load_work_file(path: Path, fp: str) -> dict | None:
    """A work file (row or prediction) written for fingerprint `fp`, else None (missing, torn or stale)."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d if d.get("fingerprint") == fp else None


def _save_prediction(path: Path, fp: str, rg: RowGrasps, times: dict) -> None:
    """One row's grasps, so that an interrupted run does not predict them again."""
    _write_atomic(path, json.dumps(dict(
        fingerprint=fp, times=times, has_grasp=rg.has_grasp.tolist(), reason=list(rg.reason), view=rg.view.tolist(),
        grasp=[np.asarray(x, np.float32).tolist() for x in rg.grasp])))


def _load_prediction(path: Path, fp: str) -> tuple[RowGrasps, dict] | None:
    if (d := _load_work_file(path, fp)) is None:
        return None
    grasp = Grasp(*(np.asarray(x, np.float32) for x in d["grasp"]))
    return RowGrasps(grasp, np.asarray(d["has_grasp"], bool), d["reason"], np.asarray(d["view"], int)), d["times"]


def row_key(model: str, pipeline: str, elevation: float) -> str:
    return f"{model}_{pipeline}_e{elevation:g}"


def row_specs(cfg: Config) -> list[tuple[str, str, float]]:
    """(model, pipeline, elevation) of every row, top-down only at 90°."""
    return [(m, p, e) for e in cfg.elevations for m in cfg.models for p in cfg.pipelines
            if p != "top_down" or e == 90.0]


def cameras(cfg: Config, elevation: float) -> tuple[Camera, Camera]:
    """(planar camera, orthographic camera) at `elevation`, thesis placement."""
    kw = dict(elevation_deg=elevation, distance_m=cfg.distance_m, fov_y_deg=cfg.fov_y_deg)
    return (Camera(height=cfg.size_planar, width=cfg.size_planar, **kw),
            Camera(height=cfg.size_ortho, width=cfg.size_ortho, **kw))


def check_config(cfg: Config) -> Config:
    models = tuple(m.replace("-", "_").replace("+", "_plus") for m in cfg.models)
    pipelines = tuple(p.replace("-", "_") for p in cfg.pipelines)
    bad = [m for m in models if m not in MODELS] + [p for p in pipelines if p not in PIPELINES]
    if bad:
        raise GGError(f"unknown model/pipeline {bad}; models {MODELS}, pipelines {PIPELINES}")
    elevations = tuple(float(e) for e in cfg.elevations)
    if not elevations or any(not 0.0 < e <= 90.0 for e in elevations):
        raise GGError(f"elevations must be in (0, 90] degrees, got {cfg.elevations}")
    if cfg.backend != "auto":
        check_backend(cfg.backend)
    if cfg.objects < 1 or cfg.scenes_per_object < 1:
        raise GGError("objects and scenes_per_object must be >= 1")
    backend = cfg.backend
    if backend == "auto":
        backend = "mjx" if jax.default_backend() == "gpu" else "c"
    cfg = dataclasses.replace(cfg, models=models, pipelines=pipelines, elevations=elevations, backend=backend)
    if not row_specs(cfg):
        raise GGError("no rows to run (top_down runs only at elevation 90)")
    return cfg


def params_digest(params) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(params):
        h.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return h.hexdigest()


def load_model(name: str, path: str) -> Model:
    """Weights of model slot `name`: the file `path` (.hdf5 Keras or .msgpack gg checkpoint), or
    gg.nets.load_pretrained(name) when no path is given."""
    if path:
        p = Path(path)
        if not p.is_file():
            raise GGError(f"weights file {p} missing")
        if p.suffix in (".hdf5", ".h5"):
            arch, params = load_keras(str(p))
        elif p.suffix == ".msgpack":
            ck = load_checkpoint(p)
            arch, params = ck.arch, ck.params
        else:
            raise GGError(f"weights must be a Keras .hdf5 or a gg .msgpack checkpoint, got {p}")
        return Model(arch, params, f"{p.name} ({arch.name or 'arch'}), file sha256 "
                     f"{hashlib.sha256(p.read_bytes()).hexdigest()[:12]}", params_digest(params))
    try:
        from gg.nets import pretrained  # pylint: disable=import-outside-toplevel
    except ImportError:
        raise GGError(f"no weights for {name}: gg.nets.pretrained is not available; pass "
                      f"--weights-{name.replace('_', '-')} PATH (.hdf5 or .msgpack)") from None
    arch, params = pretrained.load_pretrained(name)
    return Model(arch, params, f"gg.nets.load_pretrained({name!r}) ({arch.name or 'arch'})", params_digest(params))


# ---------------------------------------------------------------------------------------------
# Scenes


def scene_set(cfg: Config, work: Path) -> Scenes:
    """The test scenes: loaded from `<work>/scenes.h5` when it holds exactly these, dropped under
    today's physics, else made (make_scenes resumes a partial file itself)."""
    objs = load_objects("test", max_objects=cfg.objects)
    path = work / "scenes.h5"
    key = jax.random.fold_in(jax.random.key(cfg.seed), 0)
    if path.exists():
        sc = load_scenes(str(path))
        counts = np.bincount(sc.object_index, minlength=len(sc.objects))
        if ([o.mesh_hash for o in sc.objects] == [o.mesh_hash for o in objs]
                and np.all(counts == cfg.scenes_per_object)
                and sc.settings == scene_settings(cfg.scenes_per_object, key)):
            return sc
    work.mkdir(parents=True, exist_ok=True)
    return make_scenes(objs, cfg.scenes_per_object, key, out=str(path))


def scenes_digest(sc: Scenes) -> str:
    h = hashlib.sha256()
    for o in sc.objects:
        h.update(o.mesh_hash.encode())
    for a in (sc.object_index, sc.position, sc.quaternion):
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Pipelines: depth -> one world-frame grasp per scene (or none)


def _chunks(n: int, size: int):
    size = max(1, size)
    for s in range(0, n, size):
        yield s, min(s + size, n)


def _padded(x: np.ndarray, size: int) -> np.ndarray:
    """x padded to `size` along axis 0 with copies of its last item (one compile per chunk size)."""
    if len(x) == size:
        return x
    return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])


def pick_first(ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(choice (S,), any (S,)): index of the first True of each row of ok (S, k), 0 if none."""
    return np.argmax(ok, axis=1), ok.any(axis=1)


def planar_grasps(model: Model, depth: np.ndarray, camera: Camera, targets: np.ndarray, *, mode: str,
                  cfg: Config) -> RowGrasps:
    """Straight-in / top-down: the top-k peaks of the network on each (S, H, W) image; the first
    valid one (whose gripper clears the table, with cfg.clearance_check) executed in `mode`."""
    n = len(depth)
    size = min(cfg.net_batch, n)
    parts = []
    for s, e in _chunks(n, size):
        g = predict_grasp(model.arch, model.params, _padded(depth[s:e], size), k=cfg.k, threshold=cfg.threshold)
        parts.append(jax.tree.map(lambda a: np.asarray(a)[: e - s], g))
    g = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    cands = [grasps_from_pixels(depth, g.row[:, j], g.col[:, j], g.angle[:, j], g.width_px[:, j], camera,
                                targets=targets, mode=mode) for j in range(cfg.k)]
    cands = [Grasp(*(np.asarray(x) for x in c)) for c in cands]
    finite = np.stack([np.isfinite(c.position).all(1) & np.isfinite(c.rotation).all((1, 2))
                       & np.isfinite(c.width) for c in cands], axis=1)
    valid = np.asarray(g.valid, bool)
    ok = valid & finite
    if cfg.clearance_check:
        clear = np.stack([~np.asarray(hits_table(c, gripper=DEFAULT_GRIPPER)) for c in cands], axis=1)
        ok &= clear
    choice, has = pick_first(ok)
    rows = np.arange(n)
    chosen = (np.stack([c[f] for c in cands], axis=1)[rows, choice] for f in range(3))  # (S, k, ...) -> (S, ...)
    grasp = Grasp(*(np.where(has.reshape((-1,) + (1,) * (x.ndim - 1)), x, 0).astype(np.float32) for x in chosen))
    reason = ["" if h else REASON_NO_PEAK if not v.any() else REASON_NONFINITE if not (v & f).any() else REASON_TABLE
              for h, v, f in zip(has, valid, finite)]
    return RowGrasps(grasp, has, reason, np.full(n, -1))


def ortho_grasps(model: Model, depth: np.ndarray, camera: Camera, poses: np.ndarray, key: jax.Array, *,
                 cfg: Config) -> RowGrasps:
    """Orthographic pipeline on each (S, H, W) image; failed statuses are kept as no-grasp."""
    n = len(depth)
    size = min(cfg.ortho_batch, n)
    settings = OrthoSettings(threshold=cfg.threshold)
    k_int = intrinsics(camera)
    parts = []
    for i, (s, e) in enumerate(_chunks(n, size)):
        r = predict_grasp_6dof_batch(model.arch, model.params, _padded(depth[s:e], size), k_int,
                                     _padded(poses[s:e], size), jax.random.fold_in(key, i), view=cfg.view,
                                     k=cfg.k, padding=cfg.padding, settings=settings)
        parts.append({f: np.asarray(getattr(r, f))[: e - s] for f in ("position", "rotation", "width_m", "status",
                                                                      "view")})
    r = {f: np.concatenate([p[f] for p in parts]) for f in parts[0]}
    status = r["status"].astype(int)
    finite = (np.isfinite(r["position"]).all(1) & np.isfinite(r["rotation"]).all((1, 2))
              & np.isfinite(r["width_m"]))
    has = (status == OK) & finite
    pos = np.where(has[:, None], r["position"], 0.0)
    approach = np.where(has[:, None], r["rotation"][..., 2], [0.0, 0.0, -1.0])
    closing = np.where(has[:, None], r["rotation"][..., 0], [1.0, 0.0, 0.0])
    width = np.where(has, np.maximum(r["width_m"], 0.0), 0.0)
    g = grasp_from_pose(pos, approach, closing, width)  # re-orthonormalised for run_trials' check
    reason = ["" if h else STATUS_NAMES[s] if s != OK else REASON_NONFINITE for h, s in zip(has, status)]
    return RowGrasps(Grasp(*(np.asarray(x, np.float32) for x in g)), has, reason, r["view"].astype(int))


# ---------------------------------------------------------------------------------------------
# Rows: verdicts -> success rate, interval, failure stages


def summarize_row(model: str, pipeline: str, elevation: float, sc: Scenes, rg: RowGrasps,
                  success: np.ndarray, stage: np.ndarray) -> dict:
    """Row record from per-scene verdicts (success/stage only read where rg.has_grasp).

    Scenes without a grasp are failures of stage "no_grasp": n is always the number of scenes.
    """
    n = len(sc)
    stages = [STAGE_NAMES[int(st)] if h else NO_GRASP for h, st in zip(rg.has_grasp, stage)]
    ok = np.asarray(rg.has_grasp, bool) & np.asarray(success, bool)
    k = int(ok.sum())
    lo, hi = wilson_interval(k, n)
    reasons: dict[str, int] = {}
    for r in rg.reason:
        if r:
            reasons[r] = reasons.get(r, 0) + 1
    views = {}
    if pipeline == "ortho":
        for v, name in enumerate(VIEW_NAMES):
            sel = np.asarray(rg.has_grasp, bool) & (rg.view == v)
            views[name] = {"n": int(sel.sum()), "success": int((ok & sel).sum())}
    return dict(
        key=row_key(model, pipeline, elevation), model=model, pipeline=pipeline, elevation=elevation,
        n=n, success=k, rate=k / n, ci95=[lo, hi],
        stages={s: stages.count(s) for s in FAILURE_STAGES}, no_grasp_reasons=reasons, views=views,
        scenes=[dict(scene=i, object=sc.objects[int(sc.object_index[i])].name, stage=stages[i],
                     success=bool(ok[i]), view=int(rg.view[i]), reason=rg.reason[i]) for i in range(n)],
    )


def fingerprint(cfg: Config, sc_digest: str, model: Model, pipeline: str, elevation: float) -> str:
    """What a row's result depends on; a rerun recomputes a row whose fingerprint changed."""
    planar, ortho = cameras(cfg, elevation)
    camera = ortho if pipeline == "ortho" else planar
    knobs = dict(k=cfg.k, threshold=cfg.threshold)
    if pipeline == "ortho":
        knobs.update(view=cfg.view, padding=cfg.padding, ortho_batch=cfg.ortho_batch, seed=cfg.seed,
                     settings=dataclasses.asdict(OrthoSettings(threshold=cfg.threshold)))
    else:
        knobs.update(clearance_check=cfg.clearance_check)
    return _sha(dict(scenes=sc_digest, camera=dataclasses.asdict(camera), model=model.digest, pipeline=pipeline,
                     knobs=knobs, backend=cfg.backend, protocol=DEFAULT_PROTOCOL.to_dict(),
                     gripper=dataclasses.asdict(DEFAULT_GRIPPER), world=DEFAULT_WORLD.to_dict(),
                     sim=simulator_digest()))


# ---------------------------------------------------------------------------------------------
# Report


def git_commit() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":(exclude)results"],  # code, not the outputs being rewritten
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no git checkout)"
    return head + (" (with uncommitted changes)" if dirty else "")


def _fmt_pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(rows: list[dict], meta: dict) -> str:
    lines = ["# Off-nadir grasping: straight-in vs orthographic vs top-down", ""]
    lines += [f"- command: `{meta['command']}`",
              f"- date: {meta['date']} (rows computed {meta['rows_computed'][0]} – {meta['rows_computed'][1]})",
              f"- git commit: {meta['commit']}",
              f"- machine: {meta['machine']}",
              f"- trials backend: {meta['backend']}; simulator code (gg/sim/gripper.py + mjcf.py + trials.py, mujoco) "
              f"sha256 {meta['sim_digest'][:12]}",
              f"- scenes: {meta['n_scenes']} ({meta['objects']} test-split random_urdfs objects × "
              f"{meta['scenes_per_object']} drops), camera {meta['distance_m']} m from the object, "
              f"{meta['fov_y_deg']}° vertical fov, {meta['size_planar']}² px (straight-in, top-down) / "
              f"{meta['size_ortho']}² px (orthographic)"]
    for m, w in meta["weights"].items():
        lines.append(f"- weights {MODEL_LABELS[m]}: {w['source']}, params sha256 {w['digest'][:12]}")
    for note in meta["notes"]:
        lines.append(f"- **{note}**")
    lines += ["", "Every scene counts: *no grasp* (the pipeline gave none) is a failure, not an exclusion. "
              "Intervals: Wilson 95 %. Failure stages (counts) from gg.sim.trials.", ""]
    head = ["model", "pipeline", "elev.", "n", "success", "rate", "95 % CI"] + [s.replace("_", " ")
                                                                              for s in FAILURE_STAGES]
    if any(r["views"] for r in rows):
        head.append("views top / front / side (ok)")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [MODEL_LABELS[r["model"]], r["pipeline"].replace("_", "-"), f"{r['elevation']:g}°", str(r["n"]),
                 str(r["success"]), _fmt_pct(r["rate"]), f"{_fmt_pct(r['ci95'][0])} – {_fmt_pct(r['ci95'][1])}"]
        cells += [str(r["stages"][s]) for s in FAILURE_STAGES]
        if len(head) > len(cells):
            v = r["views"]
            cells.append(" / ".join(f"{v[n]['n']} ({v[n]['success']})" for n in ("top", "front", "side"))
                         if v else "")
        lines.append("| " + " | ".join(cells) + " |")
    reasons: dict[str, int] = {}
    for r in rows:
        for k, c in r["no_grasp_reasons"].items():
            reasons[f"{r['pipeline'].replace('_', '-')}: {k}"] = reasons.get(f"{r['pipeline'].replace('_', '-')}: {k}",
                                                                             0) + c
    if reasons:
        lines += ["", "No-grasp reasons (all rows): " + "; ".join(f"{k} ({c})" for k, c in sorted(reasons.items()))]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib  # pylint: disable=import-outside-toplevel

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

    colors = {"straight_in": "tab:blue", "ortho": "tab:orange", "top_down": "tab:green"}
    styles = {"ggcnn": ("o", "-"), "ggcnn_plus": ("s", "--")}
    series: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        series.setdefault((r["model"], r["pipeline"]), []).append(r)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for i, ((m, p), rs) in enumerate(sorted(series.items())):
        rs = sorted(rs, key=lambda r: r["elevation"])
        x = np.array([r["elevation"] for r in rs]) + 1.2 * (i - (len(series) - 1) / 2)
        y = np.array([r["rate"] for r in rs])
        err = np.array([[r["rate"] - r["ci95"][0] for r in rs], [r["ci95"][1] - r["rate"] for r in rs]])
        marker, line = styles[m]
        ax.errorbar(x, 100 * y, yerr=100 * err, marker=marker, linestyle=line, color=colors[p], capsize=3,
                    label=f"{MODEL_LABELS[m]} {p.replace('_', '-')}")
    ax.set_xlabel("camera elevation (°)")
    ax.set_ylabel("grasp success (%, Wilson 95 % CI)")
    ax.set_ylim(0, 100)
    ax.set_xticks(sorted({r["elevation"] for r in rows}))
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# Main


def main(cfg: Config, *, command: str | None = None) -> dict:
    """Runs the pending rows of `cfg` and writes the report; returns the summary dict (with
    "computed": the row keys run now, the others were loaded from `<out>_work/rows`)."""
    cfg = check_config(cfg)
    out = Path(cfg.out)
    work = out.with_name(out.name + "_work")
    t_start = time.perf_counter()
    sc = scene_set(cfg, work)
    sc_digest = scenes_digest(sc)
    specs = row_specs(cfg)
    models = {m: load_model(m, getattr(cfg, f"weights_{m}")) for m in cfg.models}
    fps = {(m, p, e): fingerprint(cfg, sc_digest, models[m], p, e) for m, p, e in specs}
    rows = {s: _load_work_file(work / "rows" / f"{row_key(*s)}.json", fps[s]) for s in specs}
    pending = [s for s in specs if rows[s] is None]
    _log(f"{len(sc)} scenes; {len(specs)} rows, {len(specs) - len(pending)} done before, {len(pending)} to run")
    base = jax.random.key(cfg.seed)

    # grasps of every pending row, then their trials in as few run_trials calls as possible
    predicted: dict = {}  # predictions are stored as they are made (<work>/pred), trials at the end
    pred_path = {s: work / "pred" / f"{row_key(*s)}.json" for s in pending}
    for s in pending:
        if (got := _load_prediction(pred_path[s], fps[s])) is not None:
            predicted[s] = got
    if predicted:
        _log(f"{len(predicted)} rows' grasps loaded from an earlier, interrupted run")
    to_predict = [s for s in pending if s not in predicted]
    for e in sorted({e for _, _, e in to_predict}):
        planar, ortho = cameras(cfg, e)
        need = {p for _, p, e2 in to_predict if e2 == e}
        t0 = time.perf_counter()
        depth_p = render_depth(sc, planar) if need & {"straight_in", "top_down"} else None
        depth_o = render_depth(sc, ortho) if "ortho" in need else None
        t_render = time.perf_counter() - t0
        _log(f"elevation {e:g}: rendered {len(sc)} scenes in {t_render:.1f} s")
        for m, p, e2 in to_predict:
            if e2 != e:
                continue
            t0 = time.perf_counter()
            if p == "ortho":
                key = jax.random.fold_in(jax.random.fold_in(base, 1), int(round(e * 1000)))
                rg = ortho_grasps(models[m], depth_o, ortho, camera_poses(sc, ortho), key, cfg=cfg)
            else:
                rg = planar_grasps(models[m], depth_p, planar, scene_targets(sc, planar), mode=p, cfg=cfg)
            predicted[(m, p, e)] = (rg, dict(render_s=t_render, predict_s=time.perf_counter() - t0))
            _save_prediction(pred_path[(m, p, e)], fps[(m, p, e)], *predicted[(m, p, e)])
            _log(f"{row_key(m, p, e)}: {int(rg.has_grasp.sum())}/{len(sc)} scenes with a grasp "
                 f"({time.perf_counter() - t0:.1f} s)")

    groups, cur, size = [], [], 0
    for s in pending:
        t = int(predicted[s][0].has_grasp.sum())
        if cur and cfg.trial_batch and size + t > cfg.trial_batch:
            groups.append(cur)
            cur, size = [], 0
        cur.append(s)
        size += t
    if cur:
        groups.append(cur)
    for gi, group in enumerate(groups):
        idx = np.concatenate([np.nonzero(predicted[s][0].has_grasp)[0] for s in group])
        grasps = Grasp(*(np.concatenate([predicted[s][0].grasp[f][predicted[s][0].has_grasp] for s in group])
                         for f in range(3)))
        t0 = time.perf_counter()
        if len(idx):
            res = run_trials(sc.take(idx), grasps, jax.random.fold_in(jax.random.fold_in(base, 2), gi),
                             backend=cfg.backend, max_batch=cfg.mjx_max_batch or None)
            success, stage = np.asarray(res.success), np.asarray(res.stage)
        else:
            success, stage = np.zeros(0, bool), np.zeros(0, int)
        t_trials = time.perf_counter() - t0
        _log(f"trials call {gi + 1}/{len(groups)}: {len(idx)} trials ({cfg.backend}) in {t_trials:.1f} s")
        at = 0
        for s in group:
            rg, times = predicted[s]
            full_ok, full_stage = np.zeros(len(sc), bool), np.zeros(len(sc), int)
            t = int(rg.has_grasp.sum())
            full_ok[rg.has_grasp], full_stage[rg.has_grasp] = success[at:at + t], stage[at:at + t]
            at += t
            row = summarize_row(*s, sc, rg, full_ok, full_stage)
            row.update(fingerprint=fps[s], times=dict(times, trials_call_s=t_trials, trials_in_call=len(idx)),
                       date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
            _write_atomic(work / "rows" / f"{row_key(*s)}.json", json.dumps(row, indent=1))
            rows[s] = row

    ordered = [rows[s] for s in sorted(specs, key=lambda s: (cfg.models.index(s[0]), PIPELINES.index(s[1]), s[2]))]
    notes = []
    if len(models) == 2 and models["ggcnn"].digest == models["ggcnn_plus"].digest:
        notes.append("the GG-CNN+ rows use the same weights as the GG-CNN rows (no GG-CNN+ weights were given): "
                     "they repeat the GG-CNN result and say nothing about GG-CNN+")
    meta = dict(
        command=command or "python experiments/offnadir.py " + " ".join(_cli_args(cfg)),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        rows_computed=[min(r["date"] for r in ordered), max(r["date"] for r in ordered)], commit=git_commit(),
        machine=machine(), backend=cfg.backend, sim_digest=simulator_digest(), n_scenes=len(sc),
        objects=len(sc.objects),
        scenes_per_object=cfg.scenes_per_object, distance_m=cfg.distance_m, fov_y_deg=cfg.fov_y_deg,
        size_planar=cfg.size_planar, size_ortho=cfg.size_ortho,
        weights={m: dict(source=v.source, digest=v.digest) for m, v in models.items()}, notes=notes,
        config=dataclasses.asdict(cfg), wall_s=time.perf_counter() - t_start,
    )
    summary = dict(meta=meta, rows=[{k: v for k, v in r.items() if k != "scenes"} for r in ordered],
                   computed=[row_key(*s) for s in pending])
    _write_atomic(out.with_suffix(".md"), markdown(ordered, meta))
    _write_atomic(out.with_suffix(".json"), json.dumps(dict(summary, per_scene={r["key"]: r["scenes"]
                                                                               for r in ordered}), indent=1))
    plot(ordered, out.with_suffix(".png"), f"{len(sc)} scenes, {meta['date'][:10]}, trials {cfg.backend}")
    return summary


def _cli_args(cfg: Config) -> list[str]:
    args = []
    for f in dataclasses.fields(Config):
        v, d = getattr(cfg, f.name), f.default
        if v != d:
            flag = "--" + f.name.replace("_", "-")
            if isinstance(v, tuple):
                args += [flag] + [f"{x:g}" if isinstance(x, float) else str(x) for x in v]
            elif isinstance(v, bool):
                args += [flag if v else "--no-" + flag[2:]]
            else:
                args += [flag, str(v)]
    return args


def parse_args(argv: list[str] | None = None) -> Config:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "elevations":
            p.add_argument(flag, type=float, nargs="+", default=f.default)
        elif isinstance(f.default, tuple):
            p.add_argument(flag, nargs="+", default=f.default)
        elif isinstance(f.default, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default)
    ns = vars(p.parse_args(argv))
    return Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in ns.items()})


if __name__ == "__main__":
    summary = main(parse_args(), command=shlex.join(["python"] + sys.argv))
    print(Path(summary["meta"]["config"]["out"]).with_suffix(".md").read_text())
