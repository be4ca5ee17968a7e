"""Off-nadir grasping: straight-in vs orthographic vs top-down, GG-CNN and GG-CNN+ (issue 6).

The shape of the thesis's Tables 5.2 (straight-in) and 5.4 (orthographic pipeline), §5.3: every
test-split object is dropped `scenes_per_object` times (gg.sim.make_scenes, stored in HDF5 and
reused), seen by a camera 1.5 m from the object at 30/60/90° elevation (40° vertical fov), and
grasped once per scene, model and pipeline in the MuJoCo grasp trial (gg.sim.run_trials):

- straight_in: the network on the oblique 300×300 depth image (gg.predict_grasp), the pixel
  grasp executed along the camera's optical axis (gg.sim.grasps_from_pixels, "straight_in").
- ortho: the orthographic pipeline on the 500×500 image (gg.ortho.predict_grasp_6dof_batch;
  by default the thesis's entropy view rule, and 125 px padding, chosen on validation objects:
  the thesis's evaluation used 80).
- top_down: the nadir baseline, 300×300, approach = world -z (only at 90°).

Models: GG-CNN, GG-CNN+, the RSS 2018 weights, and "analytic", the non-learned baseline: the
antipodal sampler's candidates picked by the analytic score (`gg.sim.baselines`), on the image for
the planar pipelines and on the orthographic top view for "ortho"
(`gg.pipelines.ortho_analytic_grasps`). `--set ortho=<JSON>` overrides `gg.ortho.OrthoSettings`
fields of the orthographic rows; the `ablation_*` presets (experiments/configs/offnadir.py) put
each of our deviations from the thesis back, one at a time, on validation objects.

The pipelines are `gg.pipelines.planar_grasps` and `gg.pipelines.ortho_grasps`, and the trials
`gg.pipelines.sim_success`. The planar pipelines execute the best valid peak, as the thesis
describes its straight-in baseline (and as its code effectively did: its table-collision check
always passed, docs/original_code.md §9.2 item 4c). With `--clearance-check` they instead take the
first of the k best peaks whose gripper clears the table (gg.sim.hits_table), the check that code
meant to make; the orthographic pipeline always makes that choice with its own jaw check.

Every scene counts: a scene for which a pipeline gives no grasp is a failure of stage
"no_grasp" (`gg.pipelines.sim_success`; the thesis's evaluation dropped such scenes,
docs/original_code.md §9.2 items 4e and 5).

Outputs: `<out>.md` (table with Wilson 95 % intervals and the failure-stage breakdown, headed by
the command, date, git commit, machine and weights), `<out>.json`, `<out>.png` (success vs
elevation with the intervals). Work files in `<out>_work/`, each written atomically with the
settings it depends on and their fingerprint: `scenes.h5`, one JSON of predicted grasps per
(model, pipeline, elevation) row (`pred/`) and one JSON of trial verdicts per chunk of
`trial_chunk` scenes of a row (`trials/`). A rerun loads every finished file, so a run killed at
any point loses at most the chunk in flight; a file made with other settings is refused
(GGError naming the settings that differ), never silently reused or overwritten.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import io
import json
import math
import shlex
import sys
import time
import zlib
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

# runnable as a script from the repository root
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gg.io import write_bytes_atomic  # noqa: E402
from gg.progress import make_bar  # noqa: E402
from gg.nets.pretrained import InferenceSettings, validated_settings  # noqa: E402
from gg.nets.scale import scale_for_distance  # noqa: E402
from gg.nets.weights import load_weights, rss_weights_path  # noqa: E402
from gg.ortho import VIEW_NAMES, OrthoSettings, settings_record  # noqa: E402
from gg.pipelines import (NO_GRASP, SceneGrasps, ortho_analytic_grasps, ortho_grasps, planar_grasps,  # noqa: E402
                          scene_grasps, sim_success)
from gg.sim.baselines import analytic_choice, sample_image_candidates  # noqa: E402
from gg.sim.datagen import read_scenes  # noqa: E402
from gg.provenance import machine, simulator_digest  # noqa: E402
from gg.rundir import fingerprint, git_commit, settings_diff, write_json  # noqa: E402
from gg.sim import (DEFAULT_GRIPPER, DEFAULT_WORLD, STAGE_NAMES, Camera, Grasp6D, Scenes, camera_poses,  # noqa: E402
                    check_backend, load_objects, load_scenes, make_scenes, render_depth, run_trials, scene_settings)
from gg.sim.objects import is_validation_object, random_urdfs_paths  # noqa: E402
from gg.sim.trials import DEFAULT_PROTOCOL  # noqa: E402
from gg.stats import wilson_interval  # noqa: E402
from gg.types import GGError, exits_on_error  # noqa: E402
from configs.offnadir import MODELS, PIPELINES, PRESETS, Config  # noqa: E402

MODEL_LABELS = {"ggcnn": "GG-CNN", "ggcnn_plus": "GG-CNN+", "rss": "RSS 2018 weights",
                "analytic": "antipodal + analytic score"}
ANALYTIC_VERSION = 1  # bump when the baseline's rule changes: its stored rows are then refused
FAILURE_STAGES = (NO_GRASP,) + STAGE_NAMES[1:]
WORK_FORMAT = 2  # version of the work files' layout; files of another version are refused


class Model(NamedTuple):
    arch: object
    params: object
    source: str  # where the weights came from
    digest: str  # sha256 of the param bytes


# ---------------------------------------------------------------------------------------------
# Small helpers


def _log(msg: str) -> None:
    print(f"[offnadir {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def jsonable_settings(settings: dict) -> dict:
    """`settings` as it reads back from a work file: through JSON, non-JSON values as `str`."""
    return json.loads(json.dumps(settings, default=str))


def load_work_file(path: Path, settings: dict) -> dict | None:
    """The work file at `path` (`save_work_file`) if it was made with `settings`; None if there is none.

    Raises:
      GGError: the file exists but was made with other settings (naming them, `gg.rundir.settings_diff`),
        or is of another WORK_FORMAT, or unreadable: resuming from it would mix two configurations.
    """
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
        stored = d["settings"]
        ok = d["format"] == WORK_FORMAT and d["fingerprint"] == fingerprint(stored)
    except (OSError, ValueError, KeyError, TypeError):
        stored, ok = None, False
    if not ok:
        raise GGError(f"{path} is not a readable offnadir work file of format {WORK_FORMAT}; "
                      f"delete {path.parent.parent} to start over, or pass another --out")
    if differ := settings_diff(stored, jsonable_settings(settings)):
        raise GGError(f"{path} was made with other settings (differ: {', '.join(differ)}); "
                      f"rerun with the settings it was made with, delete {path.parent.parent} to start over, "
                      f"or pass another --out")
    return d


def save_work_file(path: Path, settings: dict, payload: dict) -> None:
    """Write {"format": WORK_FORMAT, "fingerprint": sha256 of the settings, "settings", **payload} to
    `path` atomically, as JSON indented by 1 with no final newline."""
    settings = jsonable_settings(settings)
    write_json(path, dict(format=WORK_FORMAT, fingerprint=fingerprint(settings), settings=settings, **payload),
               newline=False)


def save_prediction(path: Path, settings: dict, sg: SceneGrasps, times: dict) -> None:
    """One row's grasps (S scenes; grasp fields as float32) and timings (s) as a work file."""
    save_work_file(path, settings, dict(
        times=times, found=sg.found.tolist(), reason=[str(r) for r in sg.reason], view=sg.view.tolist(),
        grasp=[np.asarray(x, np.float32).tolist() for x in sg.grasp]))


def load_prediction(path: Path, settings: dict) -> tuple[SceneGrasps, dict] | None:
    """(grasps, timings) of the work file `save_prediction` wrote at `path` with `settings`; None if
    there is none. Raises GGError as `load_work_file`."""
    if (d := load_work_file(path, settings)) is None:
        return None
    grasp = Grasp6D(*(np.asarray(x, np.float32) for x in d["grasp"]))
    return SceneGrasps(grasp, np.asarray(d["found"], bool), np.asarray(d["reason"], str),
                       np.asarray(d["view"], int)), d["times"]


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
    if cfg.split not in ("test", "val"):
        raise GGError(f"split must be 'test' or 'val', got {cfg.split!r}")
    if cfg.objects < 1 or cfg.scenes_per_object < 1:
        raise GGError("objects and scenes_per_object must be >= 1")
    small = [f"{n}={getattr(cfg, n)}" for n in ("k", "net_batch", "ortho_batch", "trial_chunk") if getattr(cfg, n) < 1]
    if small:
        raise GGError(f"{', '.join(small)}: these must be >= 1")
    if not (math.isfinite(cfg.min_height_mm) and 0.0 <= cfg.min_height_mm <= 1000.0):
        raise GGError(f"min_height_mm must be in [0, 1000] mm (0: off), got {cfg.min_height_mm}")
    backend = cfg.backend
    if backend == "auto":
        backend = "mjx" if jax.default_backend() == "gpu" else "c"
    cfg = dataclasses.replace(cfg, models=models, pipelines=pipelines, elevations=elevations, backend=backend)
    ortho_settings(cfg)
    if not row_specs(cfg):
        raise GGError("no rows to run (top_down runs only at elevation 90)")
    return cfg


def ortho_settings(cfg: Config) -> OrthoSettings:
    """The orthographic rows' `OrthoSettings`: the defaults, cfg.threshold, and the fields of the
    JSON object cfg.ortho (lists become tuples, a "jaws" object a `Jaws`).

    Raises:
      GGError: cfg.ortho is not a JSON object of OrthoSettings fields, or a value is out of range.
    """
    from gg.ortho import Jaws  # pylint: disable=import-outside-toplevel
    from gg.ortho.pipeline import check_settings  # pylint: disable=import-outside-toplevel

    try:
        over = json.loads(cfg.ortho) if cfg.ortho.strip() else {}
    except json.JSONDecodeError as e:
        raise GGError(f"ortho must be a JSON object of OrthoSettings fields, got {cfg.ortho!r} ({e})") from None
    names = [f.name for f in dataclasses.fields(OrthoSettings) if f.name != "threshold"]
    if not isinstance(over, dict) or any(k not in names for k in over):
        bad = sorted(set(over) - set(names)) if isinstance(over, dict) else over
        raise GGError(f"ortho: {bad!r} are not OrthoSettings fields (the threshold is its own setting); "
                      f"fields: {', '.join(names)}")
    over = {k: (Jaws(**v) if k == "jaws" and isinstance(v, dict) else tuple(v) if isinstance(v, list) else v)
            for k, v in over.items()}
    try:
        s = OrthoSettings(**{**over, "threshold": cfg.threshold})
    except TypeError as e:
        raise GGError(f"ortho: {e}") from None
    check_settings(s)
    return s


def params_digest(params) -> str:
    """sha256 of the params' leaves as float32 bytes, in leaf order."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(params):
        h.update(np.ascontiguousarray(np.asarray(leaf, np.float32)).tobytes())
    return h.hexdigest()


def load_model(name: str, path: str) -> Model:
    """Weights of model slot `name`: the file `path` (.hdf5 Keras or .msgpack gg checkpoint), or
    gg.nets.load_pretrained(name) when no path is given; "analytic" has no weights (arch and
    params None, its digest names the rule)."""
    if name == "analytic":
        return Model(None, None, "none: the antipodal sampler's candidates picked by the analytic score "
                     "(gg.sim.baselines; orthographic rows: gg.pipelines.ortho_analytic_grasps)",
                     fingerprint({"model": "analytic", "version": ANALYTIC_VERSION}))
    if path:
        p = Path(path)
        arch, params = load_weights(p)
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


def scene_objects(cfg: Config) -> list:
    """The first cfg.objects objects of cfg.split: the test split, or for "val" the validation
    objects (train-split folders ending in 5: never trained on, never the test split)."""
    if cfg.split == "test":
        return load_objects("test", max_objects=cfg.objects)
    paths = [q for q in random_urdfs_paths("train") if is_validation_object(Path(q).parent.name)]
    return load_objects(paths[:cfg.objects])


def drop_key(cfg: Config) -> jax.Array:
    """The key of the scenes' drops (`make_scenes`)."""
    return jax.random.fold_in(jax.random.key(cfg.seed), 0)


def drop_settings(cfg: Config) -> dict:
    """The drop settings (`gg.sim.scene_settings`) a scene set of `cfg` is made and checked with."""
    return scene_settings(cfg.scenes_per_object, drop_key(cfg))


def scene_set(cfg: Config, work: Path) -> Scenes:
    """The scenes of `scene_objects(cfg)`, cfg.scenes_per_object drops each: loaded from
    `<work>/scenes.h5` when it holds exactly these, else made (make_scenes resumes a file that holds
    the first of these objects under `drop_settings(cfg)`).

    Raises:
      GGError: `<work>/scenes.h5` holds other scenes (other objects, drops or physics).
    """
    objs = scene_objects(cfg)
    path = work / "scenes.h5"
    settings = drop_settings(cfg)
    if path.exists():
        sc = load_scenes(str(path))
        counts = np.bincount(sc.object_index, minlength=len(sc.objects))
        stored = [o.mesh_hash for o in sc.objects]
        wanted = [o.mesh_hash for o in objs]
        if sc.settings != settings or stored != wanted[:len(stored)] or np.any(counts > cfg.scenes_per_object):
            raise GGError(f"{path} holds other scenes ({len(stored)} objects × up to {counts.max(initial=0)} drops "
                          f"or other drop settings) than --objects {cfg.objects} --scenes-per-object "
                          f"{cfg.scenes_per_object} --seed {cfg.seed}; delete {work} to start over, or pass "
                          f"another --out")
        if stored == wanted and np.all(counts == cfg.scenes_per_object):
            return sc
    work.mkdir(parents=True, exist_ok=True)
    return make_scenes(objs, cfg.scenes_per_object, drop_key(cfg), out=str(path))


def compact_scenes(cfg: Config, folder: Path) -> Scenes:
    """The scene set of `cfg` from its compact copy in `folder` (tools/store_scenes.py: `scenes.npz`
    read by `gg.sim.datagen.read_scenes`, and `objects.json`, each object's name and mesh hash), the
    objects reloaded as `scene_objects(cfg)`.

    Raises:
      GGError: the copy is absent, its objects (names, mesh hashes, order) are not those of
        `scene_objects(cfg)`, or its drops were made with other settings than `drop_settings(cfg)`.
    """
    folder = Path(folder)
    if not (folder / "objects.json").is_file():
        raise GGError(f"{folder}/objects.json is absent: not a compact scenes copy (tools/store_scenes.py)")
    stored = [(o["name"], o["mesh_hash"]) for o in json.loads((folder / "objects.json").read_text())["objects"]]
    objs = scene_objects(cfg)
    if [(o.name, o.mesh_hash) for o in objs] != stored:
        raise GGError(f"{folder} holds scenes of other objects (names or meshes) than --objects {cfg.objects} "
                      f"--split {cfg.split}")
    if (sc := read_scenes(folder, objs, drop_settings(cfg))) is None:
        raise GGError(f"{folder}/scenes.npz is absent or made with other drop settings than --scenes-per-object "
                      f"{cfg.scenes_per_object} --seed {cfg.seed}")
    return sc


def scenes_digest(sc: Scenes) -> str:
    """sha256 of the objects' mesh hashes, then object_index, position and quaternion as float64 bytes."""
    h = hashlib.sha256()
    for o in sc.objects:
        h.update(o.mesh_hash.encode())
    for a in (sc.object_index, sc.position, sc.quaternion):
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Pipelines: depth -> one world-frame grasp per scene (or none), all in gg.pipelines


def row_grasps(model: Model, pipeline: str, depth: np.ndarray, camera: Camera, poses: np.ndarray, key: jax.Array,
               cfg: Config, inference: InferenceSettings | None = None) -> SceneGrasps:
    """One row's grasps: `pipeline` with `model` on the (S, H, W) images seen from `poses` (S, 4, 4).

    inference: a planar row's validated settings (`cfg.inference_from`): the images resampled by
    cfg.distance_m / scale_reference_m, its threshold and TTA; None: predict_grasp's defaults
    with cfg.threshold."""
    if model.arch is None:  # the analytic baseline
        return analytic_grasps(pipeline, depth, camera, poses, key, cfg)
    if pipeline == "ortho":
        return ortho_grasps(model.arch, model.params, depth, poses, camera, key, k=cfg.k, view=cfg.view,
                            padding=cfg.padding, settings=ortho_settings(cfg), batch=cfg.ortho_batch)
    kw = dict(threshold=cfg.threshold)
    if inference is not None:
        ref = inference.scale_reference_m
        kw = dict(threshold=inference.threshold, tta=inference.tta,
                  scale=scale_for_distance(cfg.distance_m, ref) if ref else None)
    res = planar_grasps(model.arch, model.params, depth, poses, camera, k=cfg.k, mode=pipeline, batch=cfg.net_batch,
                        check_table=cfg.clearance_check, min_height_m=cfg.min_height_mm / 1000 or None, **kw)
    return scene_grasps(res)


REASON_NO_CANDIDATE_PLANAR = "no antipodal candidate whose gripper clears the table"


def analytic_grasps(pipeline: str, depth: np.ndarray, camera: Camera, poses: np.ndarray, key: jax.Array,
                    cfg: Config) -> SceneGrasps:
    """The analytic baseline's grasps: on the orthographic top view for "ortho", else the
    candidates on the image, executed top-down or straight in along the optical axis."""
    if pipeline == "ortho":
        return ortho_analytic_grasps(depth, poses, camera, key, n=cfg.candidates, padding=cfg.padding,
                                     settings=ortho_settings(cfg), batch=cfg.ortho_batch)
    cand = sample_image_candidates(depth, poses, camera, key, n=cfg.candidates)
    grasp, found, _ = analytic_choice(depth, poses, camera, cand, mode=pipeline)
    found = found[:, 0]
    reason = np.where(found, "", REASON_NO_CANDIDATE_PLANAR)
    return SceneGrasps(Grasp6D(*(np.asarray(x)[:, 0] for x in grasp)), found, reason, np.full(len(found), -1))


# ---------------------------------------------------------------------------------------------
# Rows: verdicts -> success rate, interval, failure stages


def summarize_row(model: str, pipeline: str, elevation: float, sc: Scenes, sg: SceneGrasps,
                  success: np.ndarray, stage: list[str]) -> dict:
    """Row record from the per-scene verdicts of `gg.pipelines.sim_success` (success (S,) bool,
    stage (S,) names, "no_grasp" for scenes without a grasp): n is always the number of scenes."""
    n = len(sc)
    stages = [str(st) for st in stage]
    ok = np.asarray(success, bool)
    k = int(ok.sum())
    lo, hi = wilson_interval(k, n)
    reasons: dict[str, int] = {}
    for r in sg.reason:
        if r:
            reasons[str(r)] = reasons.get(str(r), 0) + 1
    views = {}
    if pipeline == "ortho":
        for v, name in enumerate(VIEW_NAMES):
            sel = np.asarray(sg.found, bool) & (sg.view == v)
            views[name] = {"n": int(sel.sum()), "success": int((ok & sel).sum())}
    return dict(
        key=row_key(model, pipeline, elevation), model=model, pipeline=pipeline, elevation=elevation,
        n=n, success=k, rate=k / n, ci95=[lo, hi],
        stages={s: stages.count(s) for s in FAILURE_STAGES}, no_grasp_reasons=reasons, views=views,
        scenes=[dict(scene=i, object=sc.objects[int(sc.object_index[i])].name, stage=stages[i],
                     success=bool(ok[i]), view=int(sg.view[i]), reason=str(sg.reason[i])) for i in range(n)],
    )


def prediction_settings(cfg: Config, sc_digest: str, model: Model, pipeline: str, elevation: float,
                        inference: InferenceSettings | None = None) -> dict:
    """Everything a row's predicted grasps depend on (stored with them; a mismatch is refused)."""
    planar, ortho = cameras(cfg, elevation)
    camera = ortho if pipeline == "ortho" else planar
    knobs = dict(k=cfg.k, threshold=cfg.threshold)
    if model.arch is None:  # the analytic baseline: no peaks, no threshold
        knobs = dict(candidates=cfg.candidates)
        if pipeline == "ortho":
            knobs.update(padding=cfg.padding, ortho_batch=cfg.ortho_batch, seed=cfg.seed,
                         settings=settings_record(ortho_settings(cfg)))
    elif pipeline == "ortho":
        settings = settings_record(ortho_settings(cfg))
        if settings["collision"] == "jaws":  # absent for the rule of the rows made before this field
            del settings["collision"]  # existed, so that they still load
        knobs.update(view=cfg.view, padding=cfg.padding, ortho_batch=cfg.ortho_batch, seed=cfg.seed, settings=settings)
    else:
        knobs.update(clearance_check=cfg.clearance_check, net_batch=cfg.net_batch)
        if cfg.min_height_mm:  # absent when off, so that rows made before this knob still load
            knobs.update(min_height_mm=cfg.min_height_mm)
        if inference is not None:  # absent otherwise, so that rows made before this knob still load
            knobs.update(inference=inference._asdict())
    return dict(what="prediction", scenes=sc_digest, camera=dataclasses.asdict(camera), model=model.digest,
                pipeline=pipeline, elevation=elevation, knobs=knobs)


def trial_settings(cfg: Config, pred: dict, sg: SceneGrasps, start: int, stop: int) -> dict:
    """Everything the verdicts of scenes [start, stop) of a row depend on: its predictions (settings
    and the grasps themselves), the chunk, the trial key, the backend, the physics and simulator code."""
    sel = slice(start, stop)
    h = hashlib.sha256()
    for a in (sg.found[sel], *(np.asarray(x, np.float32)[sel] for x in sg.grasp)):
        h.update(np.ascontiguousarray(a).tobytes())
    return dict(what="trials", prediction=fingerprint(pred), grasps=h.hexdigest(), scenes=[start, stop],
                trial_chunk=cfg.trial_chunk, seed=cfg.seed, backend=cfg.backend, mjx_max_batch=cfg.mjx_max_batch,
                protocol=DEFAULT_PROTOCOL.to_dict(), gripper=dataclasses.asdict(DEFAULT_GRIPPER),
                world=DEFAULT_WORLD.to_dict(), sim=simulator_digest())


def trial_key(cfg: Config, row: str, start: int) -> jax.Array:
    """The trial key of the chunk of `row` starting at scene `start` (independent of the other rows)."""
    base = jax.random.fold_in(jax.random.key(cfg.seed), 2)
    return jax.random.fold_in(jax.random.fold_in(base, zlib.crc32(row.encode()) & 0x7FFFFFFF), start)


# ---------------------------------------------------------------------------------------------
# Report


def _fmt_pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(rows: list[dict], meta: dict) -> str:
    lines = ["# Off-nadir grasping: straight-in vs orthographic vs top-down", ""]
    lines += [f"- command: `{meta['command']}`",
              f"- date: {meta['date']} (rows computed {meta['rows_computed'][0]} – {meta['rows_computed'][1]})",
              f"- git commit: {meta['commit']}",
              f"- machine: {meta['machine']}",
              f"- trials backend: {meta['backend']}; simulator code (`gg.provenance.SIMULATOR_MODULES`, mujoco) "
              f"sha256 {meta['sim_digest'][:12]}",
              f"- scenes: {meta['n_scenes']} ({meta['objects']} "
              f"{'validation' if meta.get('split') == 'val' else 'test-split'} random_urdfs objects × "
              f"{meta['scenes_per_object']} drops), camera {meta['distance_m']} m from the object, "
              f"{meta['fov_y_deg']}° vertical fov, {meta['size_planar']}² px (straight-in, top-down) / "
              f"{meta['size_ortho']}² px (orthographic)"]
    for m, w in meta["weights"].items():
        lines.append(f"- weights {MODEL_LABELS[m]}: {w['source']}, params sha256 {w['digest'][:12]}")
    if meta.get("inference"):
        def how(v):
            ref = v["scale_reference_m"]
            scale = f"image resampled by {meta['distance_m']} m / {ref:g} m" if ref else "image as it is"
            return f"{scale}, threshold {v['threshold']:g}, TTA {'on' if v['tta'] else 'off'}"

        lines.append(f"- planar rows (straight-in, top-down) run with the settings chosen on validation objects "
                     f"(`{meta['inference_from']}`): "
                     + "; ".join(f"{MODEL_LABELS[m]} {how(v)}" for m, v in meta["inference"].items()))
    else:
        lines.append("- planar rows: predict_grasp's defaults (no scale resampling, no TTA)")
    if meta.get("ortho"):
        lines.append(f"- orthographic rows with these `gg.ortho.OrthoSettings` fields set (the others: the "
                     f"defaults): `{meta['ortho']}`")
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
    styles = {"ggcnn": ("o", "-"), "ggcnn_plus": ("s", "--"), "rss": ("^", ":"), "analytic": ("x", "-.")}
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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# Main


def run_row(cfg: Config, spec: tuple[str, str, float], sc: Scenes, sg: SceneGrasps, pred: dict, work: Path,
            times: dict) -> tuple[dict, bool]:
    """The verdicts of one row, chunk by chunk: a stored chunk is loaded, a missing one simulated
    (`gg.pipelines.sim_success`) and stored at once. Returns (row record, whether a chunk ran now)."""
    key = row_key(*spec)
    run_fn = functools.partial(run_trials, max_batch=cfg.mjx_max_batch or None)
    success, stage, dates, trials_s, ran = [], [], [], 0.0, False
    for start in range(0, len(sc), cfg.trial_chunk):
        stop = min(start + cfg.trial_chunk, len(sc))
        path = work / "trials" / f"{key}_s{start:05d}.json"
        settings = trial_settings(cfg, pred, sg, start, stop)
        if (d := load_work_file(path, settings)) is None:
            idx = np.arange(start, stop)
            t0 = time.perf_counter()
            m = sim_success(sc.take(idx), Grasp6D(*(np.asarray(x)[idx] for x in sg.grasp)), sg.found[idx],
                            trial_key(cfg, key, start), backend=cfg.backend, run_trials_fn=run_fn)
            d = dict(success=m["per_scene/success"].tolist(), stage=m["per_scene/stage"].tolist(),
                     trials_s=time.perf_counter() - t0,
                     date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
            save_work_file(path, settings, d)
            ran = True
            _log(f"{key}: scenes {start}-{stop - 1}, {int(sg.found[idx].sum())} trials ({cfg.backend}) "
                 f"in {d['trials_s']:.1f} s")
        success += d["success"]
        stage += d["stage"]
        dates.append(d["date"])
        trials_s += d["trials_s"]
    row = summarize_row(*spec, sc, sg, np.asarray(success, bool), stage)
    row.update(times=dict(times, trials_s=trials_s), date=max(dates))
    return row, ran


def main(cfg: Config, *, command: str | None = None) -> dict:
    """Runs the pending work of `cfg` and writes the report; returns the summary dict (with
    "computed": the row keys whose predictions or trials ran now, the others were loaded from
    `<out>_work/`).

    Raises:
      GGError: bad settings, or work files made with other settings (see the module docstring).
    """
    cfg = check_config(cfg)
    out = Path(cfg.out)
    work = out.with_name(out.name + "_work")
    t_start = time.perf_counter()
    sc = scene_set(cfg, work)
    sc_digest = scenes_digest(sc)
    specs = row_specs(cfg)
    models = {m: load_model(m, getattr(cfg, f"weights_{m}", "") or (str(rss_weights_path()) if m == "rss" else ""))
              for m in cfg.models}
    nets = {m: v.params for m, v in models.items() if v.arch is not None}
    inference = validated_settings(cfg.inference_from, nets) if cfg.inference_from and nets else {}
    planar_inf = {(m, p): inference.get(m) if p != "ortho" and m in nets else None for m, p, _ in specs}
    preds = {(m, p, e): prediction_settings(cfg, sc_digest, models[m], p, e, planar_inf[m, p]) for m, p, e in specs}
    base = jax.random.key(cfg.seed)

    predicted = {}
    for s in specs:
        if (got := load_prediction(work / "pred" / f"{row_key(*s)}.json", preds[s])) is not None:
            predicted[s] = got
    _log(f"{len(sc)} scenes; {len(specs)} rows, {len(predicted)} with stored grasps")
    rows, computed = {}, []
    bar = make_bar(enabled=True, desc="off-nadir rows", unit="row", total=len(specs))  # stderr, terminals only
    for e in cfg.elevations:
        at_e = [s for s in specs if s[2] == e]
        if not at_e:
            continue
        planar, ortho = cameras(cfg, e)
        need = {s[1] for s in at_e if s not in predicted}
        t0 = time.perf_counter()
        depth = {}
        if need & {"straight_in", "top_down"}:
            depth["planar"] = (render_depth(sc, planar), camera_poses(sc, planar))
        if "ortho" in need:
            depth["ortho"] = (render_depth(sc, ortho), camera_poses(sc, ortho))
        t_render = time.perf_counter() - t0
        if need:
            _log(f"elevation {e:g}: rendered {len(sc)} scenes in {t_render:.1f} s")
        for s in at_e:
            m, p, _ = s
            fresh = s not in predicted
            if fresh:
                t0 = time.perf_counter()
                camera = ortho if p == "ortho" else planar
                images, poses = depth["ortho" if p == "ortho" else "planar"]
                key = jax.random.fold_in(jax.random.fold_in(base, 1), int(round(e * 1000)))
                sg = row_grasps(models[m], p, images, camera, poses, key, cfg, planar_inf[m, p])
                predicted[s] = (sg, dict(render_s=t_render, predict_s=time.perf_counter() - t0))
                save_prediction(work / "pred" / f"{row_key(*s)}.json", preds[s], *predicted[s])
                _log(f"{row_key(*s)}: {int(sg.found.sum())}/{len(sc)} scenes with a grasp "
                     f"({time.perf_counter() - t0:.1f} s)")
            sg, times = predicted[s]
            rows[s], ran = run_row(cfg, s, sc, sg, preds[s], work, times)
            if fresh or ran:
                computed.append(row_key(*s))
            bar.set_postfix_str(row_key(*s), refresh=False)
            bar.update(1)
    bar.close()

    ordered = [rows[s] for s in sorted(specs, key=lambda s: (cfg.models.index(s[0]), PIPELINES.index(s[1]), s[2]))]
    notes = []
    if {"ggcnn", "ggcnn_plus"} <= models.keys() and models["ggcnn"].digest == models["ggcnn_plus"].digest:
        notes.append("the GG-CNN+ rows use the same weights as the GG-CNN rows (no GG-CNN+ weights were given): "
                     "they repeat the GG-CNN result and say nothing about GG-CNN+")
    meta = dict(
        command=command or "python experiments/offnadir.py " + " ".join(_cli_args(cfg)),
        date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        rows_computed=[min(r["date"] for r in ordered), max(r["date"] for r in ordered)],
        commit=git_commit(exclude=("results",)),  # the code's state, not that of the outputs being rewritten
        machine=machine(), backend=cfg.backend, sim_digest=simulator_digest(), n_scenes=len(sc),
        objects=len(sc.objects), split=cfg.split,
        scenes_per_object=cfg.scenes_per_object, distance_m=cfg.distance_m, fov_y_deg=cfg.fov_y_deg,
        size_planar=cfg.size_planar, size_ortho=cfg.size_ortho,
        weights={m: dict(source=v.source, digest=v.digest) for m, v in models.items()}, notes=notes,
        inference={m: v._asdict() for m, v in inference.items()}, inference_from=cfg.inference_from,
        ortho=cfg.ortho, config=dataclasses.asdict(cfg), wall_s=time.perf_counter() - t_start,
    )
    summary = dict(meta=meta, rows=[{k: v for k, v in r.items() if k != "scenes"} for r in ordered],
                   computed=computed)
    write_bytes_atomic(out.with_suffix(".md"), markdown(ordered, meta).encode())
    write_json(out.with_suffix(".json"), dict(summary, per_scene={r["key"]: r["scenes"] for r in ordered}),
               newline=False)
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
    """The config of a command line (`gg.config.parse_config`): `--preset full` (the defaults),
    `--set field=value`, and a `--field-name` flag for every field (tuples take several values)."""
    from gg.config import parse_config

    aliases = {f.name.replace("_", "-"): f.name for f in dataclasses.fields(Config)}
    return parse_config(Config, PRESETS, argv, description=__doc__.splitlines()[0], aliases=aliases)[0]


@exits_on_error("offnadir")
def cli(argv: list[str] | None = None) -> int:
    """The command line: runs `main` on `parse_args(argv)` and prints the report."""
    summary = main(parse_args(argv), command=shlex.join(["python"] + sys.argv))
    print(Path(summary["meta"]["config"]["out"]).with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(cli())
