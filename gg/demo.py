"""`gg demo`: eight unseen objects, a depth camera, the shipped network, the simulator's verdicts.

The README's first command, CPU only, about 30 s:

1. eight test-split objects of pybullet's random_urdfs (never seen in training; evenly spaced over
   the split, not picked) are each dropped on the ground and settle (seeded);
2. a depth camera renders each one: nadir at `distance_m` (default 0.5 m) for the "top-down"
   pipeline, or 1.5 m away at `elevation_deg` for "ortho" and "straight-in";
3. a pipeline turns each image into a world-frame grasp with the shipped network
   (`gg.nets.load_pretrained`) or `weights`:
   - "top-down": the network's best peak whose gripper clears the table, approach = world -z;
   - "straight-in": the same on the oblique image, executed along the optical axis;
   - "ortho": the orthographic pipeline (`gg.ortho.predict_grasp_6dof`, thesis §4.3: table plane,
     object frame, three synthetic views scored by entropy, the network on the best one);
4. all grasps run together in the MuJoCo grasp trial (`gg.pipelines.sim_success` over
   `gg.sim.run_trials`: approach, close, lift, carry to the bin); each verdict, its failure stage
   and the success rate are reported, and an object without a grasp counts as a failure;
5. a picture grid (each object's depth image with its grasp and verdict) is written to `out`, and,
   for a single object where offscreen OpenGL works, a frame strip of its trial.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from gg.io import commit_tmp, unique_tmp
from gg.types import GGError

PIPELINES = ("top-down", "ortho", "straight-in")
MODELS = ("ggcnn", "ggcnn_plus")
# Test-split positions (0..99) of the default objects: eight evenly spaced over the 100.
DEFAULT_OBJECTS = (0, 12, 25, 37, 50, 62, 75, 87)


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Settings of one demo run (`gg demo`, `gg demo --objects 1 --pipeline ortho --elevation 60`).

    objects: positions in the test split (0..99; random_urdfs folders ending in 0, sorted).
    mesh: a user mesh or URDF file to grasp instead of the test objects ("" = none).
    distance_m: camera distance for "top-down", metres (the ortho and straight-in cameras are at 1.5 m).
    elevation_deg: camera elevation for "ortho" and "straight-in", degrees (90 = nadir).
    model: shipped network, "ggcnn" or "ggcnn_plus"; weights: a checkpoint (.msgpack) or Keras
        (.hdf5) file to use instead ("" = the shipped one).
    pipeline: "top-down", "ortho" or "straight-in".
    seed: seeds the scenes (drop poses), RANSAC and the trials.
    out: folder for the pictures.
    backend: trial backend, "c" (MuJoCo C, fast on a CPU), "mjx" or "warp".
    size: camera image side, pixels; None = 500 for "ortho" (thesis), 300 otherwise.
    view_size, padding: synthetic view side and padding, pixels, of the orthographic pipeline
        (`gg.ortho.OrthoSettings.size`, Eq. 4.4); thesis 300 and 80; padding None = the shipped weights'
        (`gg.ortho.SHIPPED_PADDING`).
    k: peaks tried per image, best first.
    scale_reference_m: "top-down" only: run the network on the image resampled by distance /
        this (`gg.nets.scale`); 0 = the image as it is.
    tta: "top-down" only: average the network over the eight flips and turns (`gg.nets.tta`).
    threshold: "top-down" only: the peaks' quality threshold.
        For each of these None means the setting stored with the shipped `model`
        (`gg.nets.inference_settings`, chosen on validation objects), or `predict_grasp`'s own
        default for `weights`.
    frames: write the trial frame strip when there is one object (needs offscreen OpenGL).
    """

    objects: tuple[int, ...] = DEFAULT_OBJECTS
    mesh: str = ""
    distance_m: float = 0.5
    elevation_deg: float = 60.0
    model: str = "ggcnn_plus"
    weights: str = ""
    pipeline: str = "top-down"
    seed: int = 0
    out: str = "gg_demo"
    backend: str = "c"
    size: int | None = None
    view_size: int = 300
    padding: int | None = None
    k: int = 5
    scale_reference_m: float | None = None
    tta: bool | None = None
    threshold: float | None = None
    frames: bool = True

    def inference(self):
        """The `gg.nets.InferenceSettings` of the top-down pipeline: the stored ones, then the overrides."""
        from gg.nets.pretrained import InferenceSettings, inference_settings

        base = InferenceSettings() if self.weights else inference_settings(self.model)
        ref = base.scale_reference_m if self.scale_reference_m is None else (self.scale_reference_m or None)
        return InferenceSettings(ref, base.threshold if self.threshold is None else float(self.threshold),
                                 base.tta if self.tta is None else bool(self.tta))

    def image_size(self) -> int:
        return self.size if self.size is not None else (500 if self.pipeline == "ortho" else 300)


class ObjectResult(NamedTuple):
    """One object's run (world frame, metres).

    object_name: e.g. "random_urdfs/010". view: chosen synthetic view for "ortho", else None.
    scores: {"front", "side", "top"} -> entropy score for "ortho", else {}.
    quality: network quality of the executed grasp (None when there is none).
    has_grasp: False when the pipeline produced no executable grasp (then nothing is simulated).
    reason: why there is no grasp ("" otherwise).
    position: (3,) grasp point. approach, closing: (3,) unit vectors. width_m: opening.
    success: the trial's verdict. stage: failure stage name ("ok" on success, "no_grasp").
    """

    object_name: str
    view: str | None
    scores: dict
    quality: float | None
    has_grasp: bool
    reason: str
    position: np.ndarray
    approach: np.ndarray
    closing: np.ndarray
    width_m: float
    success: bool
    stage: str


class DemoResult(NamedTuple):
    """What one demo run produced.

    objects: an `ObjectResult` per object. camera: the `gg.sim.Camera` used.
    successes, rate, wilson95: the verdicts' count, rate and Wilson 95 % interval.
    picture: the picture grid written. strip: the frame strip, or None. strip_note: why not, or "".
    seconds: wall time per step ({"scene", "render", "pipeline", "trial", "pictures", "total"}).
    """

    objects: list
    camera: object
    successes: int
    rate: float
    wilson95: tuple[float, float]
    picture: Path
    strip: Path | None
    strip_note: str
    seconds: dict


def check_config(cfg: DemoConfig) -> DemoConfig:
    """Raise GGError naming the first bad setting."""
    if cfg.pipeline not in PIPELINES:
        raise GGError(f"pipeline must be one of {', '.join(PIPELINES)}, got {cfg.pipeline!r}")
    if cfg.scale_reference_m is not None and not (cfg.scale_reference_m == 0 or 0.05 <= cfg.scale_reference_m <= 10):
        raise GGError(f"scale reference must be 0 (off) or a distance in [0.05, 10] m, got {cfg.scale_reference_m}")
    if cfg.model not in MODELS:
        raise GGError(f"model must be one of {', '.join(MODELS)}, got {cfg.model!r}")
    if not cfg.mesh:
        if not cfg.objects:
            raise GGError("objects must name at least one test-split position 0..99")
        for o in cfg.objects:
            if not 0 <= o < 100:
                raise GGError(f"objects must be test-split positions 0..99, got {o}")
    elif not Path(cfg.mesh).is_file():
        raise GGError(f"mesh file {cfg.mesh} not found")
    if cfg.weights and not Path(cfg.weights).is_file():
        raise GGError(f"weights file {cfg.weights} not found")
    if not 0.0 < cfg.elevation_deg <= 90.0:
        raise GGError(f"elevation must be in (0, 90] degrees, got {cfg.elevation_deg}")
    if not 0.2 <= cfg.distance_m <= 4.0:
        raise GGError(f"distance must be in [0.2, 4] metres, got {cfg.distance_m}")
    from gg.sim import check_backend  # pylint: disable=import-outside-toplevel

    check_backend(cfg.backend)
    if cfg.image_size() < 32 or cfg.image_size() % 12 and cfg.pipeline != "ortho":
        raise GGError(f"image size must be >= 32 and, for the planar pipelines, a multiple of 12 "
                      f"(the networks' stride); got {cfg.image_size()}")
    if cfg.view_size % 12:
        raise GGError(f"view_size must be a multiple of 12 (the networks' stride), got {cfg.view_size}")
    if cfg.k < 1:
        raise GGError(f"k must be >= 1, got {cfg.k}")
    return cfg


def _camera(cfg: DemoConfig):
    """The thesis's 40° camera: nadir at `distance_m` for "top-down", 1.5 m at the elevation otherwise."""
    from gg.sim import Camera

    size = cfg.image_size()
    if cfg.pipeline == "top-down":
        return Camera(elevation_deg=90.0, distance_m=cfg.distance_m, height=size, width=size)
    return Camera(elevation_deg=cfg.elevation_deg, height=size, width=size)


def _network(cfg: DemoConfig):
    """(arch, params) of `cfg.weights` (.msgpack checkpoint or Keras .hdf5) or the shipped `cfg.model`."""
    from gg.nets.pretrained import load_pretrained

    if not cfg.weights:
        return load_pretrained(cfg.model)
    if cfg.weights.endswith((".h5", ".hdf5")):
        from gg.nets import load_keras

        return load_keras(cfg.weights)
    if cfg.weights.endswith(".msgpack"):
        from gg.nets.checkpoint import load_checkpoint

        ck = load_checkpoint(cfg.weights)
        return ck.arch, ck.params
    raise GGError(f"weights must be a .msgpack checkpoint or a Keras .h5/.hdf5 file, got {cfg.weights}")


def _ortho(arch, params, depth, camera, pose, key, cfg: DemoConfig):
    """Orthographic pipeline -> (grasp (1,) or None, info dict)."""
    from gg.ortho import SHIPPED_PADDING, VIEW_NAMES, OrthoSettings, predict_grasp_6dof
    from gg.pipelines import ortho_to_grasp
    from gg.sim import intrinsics

    settings = OrthoSettings(size=cfg.view_size)
    r = predict_grasp_6dof(arch, params, depth, intrinsics(camera), pose, key, k=cfg.k,
                           padding=SHIPPED_PADDING if cfg.padding is None else cfg.padding,
                           settings=settings, raw_status=True)
    r = jax.tree.map(np.asarray, r)
    view = VIEW_NAMES[int(r.view)]
    info = {"view": view, "scores": {n: float(s) for n, s in zip(VIEW_NAMES, r.scores)}, "images": r.images,
            "grasps": r.grasps, "choice": int(r.choice), "quality": float(r.grasps.quality[int(r.choice)])}
    grasp, found, reason = ortho_to_grasp(r)
    if not found:
        info["reason"] = str(reason)
        return None, info
    return type(grasp)(*(x[None] for x in grasp)), info


def _planar(arch, params, depth, camera, poses, cfg: DemoConfig):
    """Straight-in / top-down on (S, H, W) images -> [(grasp (1,) or None, info dict)] per image,
    `gg.pipelines.planar_grasps`' choice (the best of `k` peaks whose gripper clears the table)."""
    from gg.nets.scale import scale_for_distance
    from gg.pipelines import choose, planar_grasps
    from gg.sim import Grasp6D

    mode = "top_down" if cfg.pipeline == "top-down" else "straight_in"
    kw = {}
    if mode == "top_down":
        inf = cfg.inference()
        kw = dict(scale=scale_for_distance(camera.distance_m, inf.scale_reference_m) if inf.scale_reference_m else None,
                  threshold=inf.threshold, tta=inf.tta)
    res = planar_grasps(arch, params, depth, poses, camera, k=cfg.k, mode=mode, **kw)
    grasp, found, quality = choose(res)
    out = []
    for i in range(len(depth)):
        info = {"view": None, "scores": {}, "quality": float(quality[i]) if found[i] else None}
        if not found[i]:
            info["reason"] = str(res.reason[i])
            out.append((None, info))
        else:
            out.append((Grasp6D(*(np.asarray(x, np.float32)[i:i + 1] for x in grasp)), info))
    return out


def _draw_grasp_3d(ax, grasp, camera, pose) -> None:
    """The 6-DoF grasp projected into the camera image: jaws (red), centre line of the approach (cyan)."""
    from gg.geometry import project_points
    from gg.sim import intrinsics

    p, rot, w = grasp.position[0], grasp.rotation[0], float(grasp.width[0])
    closing, approach = rot[:, 0], rot[:, 2]
    pts = np.stack([p - closing * w / 2, p + closing * w / 2, p - approach * 0.10, p])
    row, col, _ = (np.asarray(x) for x in project_points(pts, intrinsics(camera), pose))
    ax.plot(col[:2], row[:2], "-", color="red", lw=2.5)
    ax.plot(col[2:], row[2:], "-", color="cyan", lw=1.5)
    ax.plot(col[3], row[3], "o", color="yellow", ms=4)


def _draw_rect(ax, grasps, j: int, color: str) -> None:
    from gg.data.rect import grasps_to_corners

    rc = np.asarray(grasps_to_corners(jax.tree.map(lambda a: np.asarray(a)[j:j + 1], grasps)))[0]
    closed = np.vstack([rc, rc[:1]])
    ax.plot(closed[:, 1], closed[:, 0], "-", color=color, lw=1.2)
    for j0, j1 in ((1, 2), (3, 0)):  # the jaws
        ax.plot(rc[[j0, j1], 1], rc[[j0, j1], 0], "-", color="red", lw=2.5)


def _object_window(camera, pose, target, half_m: float = 0.2) -> tuple[tuple[int, int], int]:
    """Pixel (row, col) of the object's position and the half size in pixels of a `half_m` window there."""
    from gg.geometry import project_points
    from gg.sim import intrinsics

    k = intrinsics(camera)
    row, col, z = (float(np.asarray(x)[0]) for x in project_points(np.asarray(target, np.float32)[None], k, pose))
    return (int(round(row)), int(round(col))), max(8, int(round(half_m * k.fx / max(z, 1e-3))))


def write_grid(path: Path, panels: list[dict], camera, title: str) -> Path:
    """The demo picture: one panel per object, its depth image zoomed on the object with the executed
    grasp (jaws red, approach cyan), titled with its verdict (green success, red failure).

    panels: dicts with "depth" (H, W) metres, "pose" (4, 4), "target" (3,) world position of the
    object, "grasp" (`gg.types.Grasp6D` of one grasp, or None) and "label" (the panel title).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(panels)
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.2 * rows), constrained_layout=True, squeeze=False)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_frame_on(False)
    for ax, panel in zip(axes.ravel(), panels):
        depth = panel["depth"]
        shown = np.where(depth < camera.far, depth, np.nan)
        (r0, c0), half = _object_window(camera, panel["pose"], panel["target"], half_m=0.12)
        h, w = depth.shape
        rr = (max(0, r0 - half), min(h, r0 + half))
        cc = (max(0, c0 - half), min(w, c0 + half))
        window = shown[rr[0]:rr[1], cc[0]:cc[1]]
        ok = np.isfinite(window).any()
        ax.imshow(shown, cmap="gray", vmin=np.nanmin(window) if ok else None, vmax=np.nanmax(window) if ok else None)
        ax.set_xlim(cc[0] - 0.5, cc[1] - 0.5)
        ax.set_ylim(rr[1] - 0.5, rr[0] - 0.5)
        if panel["grasp"] is not None:
            _draw_grasp_3d(ax, panel["grasp"], camera, panel["pose"])
        ax.set_title(panel["label"], fontsize=8, color="green" if panel["success"] else "red")
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_tmp(path)
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    commit_tmp(tmp, path)
    return path


def _frame_strip(scenes, grasp, key, path: Path, title: str) -> tuple[Path | None, str]:
    try:
        from gg.sim.pictures import save_frame_strip, trial_frames
    except ImportError as e:
        return None, f"frame strip skipped: gg.sim.pictures unavailable ({e})"
    try:
        tf = trial_frames(scenes, grasp, 0, key)
    except GGError as e:  # GLUnavailable: no offscreen OpenGL on this machine
        return None, f"frame strip skipped: {' '.join(str(e).split())[:160]}"
    save_frame_strip(tf.frames, str(path), labels=tf.labels, title=title, columns=4)
    return path, ""


def run_demo(cfg: DemoConfig) -> DemoResult:
    """Run the demo (see the module docstring); writes `<out>/demo.png` (and `<out>/demo_trial.png`).

    Raises:
      GGError: bad settings, or the weights are missing (`gg.nets.load_pretrained`).
    """
    from gg.pipelines import sim_success
    from gg.sim import Grasp6D, camera_pose, load_objects, make_scenes, render_depth
    from gg.stats import wilson_interval

    check_config(cfg)
    t_start = time.perf_counter()
    seconds = {}
    arch, params = _network(cfg)  # first: no simulation before a missing-weights error
    k_scene, k_ransac, k_trial = jax.random.split(jax.random.key(cfg.seed), 3)

    t = time.perf_counter()
    objects = load_objects([cfg.mesh]) if cfg.mesh else load_objects("test", indices=list(cfg.objects))
    if not objects:
        raise GGError(f"no usable object in {cfg.mesh or cfg.objects}")
    scenes = make_scenes(objects, 1, k_scene, backend="c")
    seconds["scene"] = time.perf_counter() - t

    t = time.perf_counter()
    camera = _camera(cfg)
    depth = np.asarray(render_depth(scenes, camera))
    poses = [np.asarray(camera_pose(camera, p)) for p in scenes.position]
    seconds["render"] = time.perf_counter() - t

    t = time.perf_counter()
    if cfg.pipeline == "ortho":
        found = [_ortho(arch, params, depth[i], camera, poses[i], jax.random.fold_in(k_ransac, i), cfg)
                 for i in range(len(scenes))]
    else:
        found = _planar(arch, params, depth, camera, np.stack(poses), cfg)
    seconds["pipeline"] = time.perf_counter() - t

    t = time.perf_counter()
    if cfg.backend == "warp":  # Warp logs every kernel module it loads; the demo prints its own lines
        import warp  # pylint: disable=import-outside-toplevel

        warp.config.log_level = warp.LOG_WARNING
    placeholder = Grasp6D(np.zeros((1, 3), np.float32), np.eye(3, dtype=np.float32)[None], np.zeros(1, np.float32))
    grasps = Grasp6D(*(np.concatenate([np.asarray(getattr(placeholder if g is None else g, f)) for g, _ in found])
                     for f in Grasp6D._fields))
    metrics = sim_success(scenes, grasps, [g is not None for g, _ in found], k_trial, backend=cfg.backend)
    success, stage = metrics["per_scene/success"], [str(x) for x in metrics["per_scene/stage"]]
    seconds["trial"] = time.perf_counter() - t

    t = time.perf_counter()
    nan3 = np.full(3, np.nan)
    results, panels = [], []
    for i, (grasp, info) in enumerate(found):
        g = grasp
        results.append(ObjectResult(
            object_name=objects[i].name, view=info["view"], scores=info["scores"], quality=info["quality"],
            has_grasp=g is not None, reason=info.get("reason", ""),
            position=g.position[0] if g is not None else nan3, approach=g.rotation[0][:, 2] if g is not None else nan3,
            closing=g.rotation[0][:, 0] if g is not None else nan3,
            width_m=float(g.width[0]) if g is not None else float("nan"), success=bool(success[i]), stage=stage[i]))
        panels.append({"depth": depth[i], "pose": poses[i], "target": scenes.position[i], "grasp": g,
                       "success": bool(success[i]),
                       "label": f"{objects[i].name.split('/')[-1]}: {'SUCCESS' if success[i] else 'FAILURE'}"
                                + ("" if success[i] else f" ({stage[i]})")})
    ok = int(success.sum())
    lo, hi = wilson_interval(ok, len(scenes))
    out = Path(cfg.out)
    name = Path(cfg.weights).name if cfg.weights else cfg.model
    where = (f"nadir camera {camera.distance_m:g} m" if cfg.pipeline == "top-down"
             else f"camera {camera.elevation_deg:.0f}° elevation")
    title = f"{name}, {cfg.pipeline}, {where}: {ok}/{len(scenes)} grasps succeed"
    picture = write_grid(out / "demo.png", panels, camera, title)
    strip, note = None, "frame strip: only for a single object (--objects N)"
    if len(scenes) == 1 and found[0][0] is not None and cfg.frames:
        strip, note = _frame_strip(scenes, found[0][0], k_trial, out / "demo_trial.png", title)
    elif len(scenes) == 1 and found[0][0] is None:
        note = "no grasp, no trial to show"
    elif len(scenes) == 1:
        note = "frame strip not requested"
    seconds["pictures"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start
    return DemoResult(objects=results, camera=camera, successes=ok, rate=ok / len(scenes), wilson95=(lo, hi),
                      picture=picture, strip=strip, strip_note=note, seconds=seconds)


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in np.asarray(v, float)) + "]"


def report_lines(cfg: DemoConfig, r: DemoResult) -> list[str]:
    """The lines `gg demo` prints: the setting, one line per object, the rate."""
    cam = r.camera
    where = (f"nadir, {cam.distance_m:g} m" if cfg.pipeline == "top-down"
             else f"{cam.elevation_deg:.0f}° elevation, {cam.distance_m:g} m")
    lines = [f"camera: {where}, {cam.height}x{cam.width} px, {cam.fov_y_deg:g}° fov; "
             f"model {Path(cfg.weights).name if cfg.weights else cfg.model}; pipeline {cfg.pipeline}; seed {cfg.seed}"]
    if cfg.pipeline == "top-down":
        inf = cfg.inference()
        lines.append("inference: " + (f"image resampled to a {inf.scale_reference_m:g} m view" if inf.scale_reference_m
                                      else "image as it is") + f", threshold {inf.threshold:g}, test-time "
                     f"augmentation {'on' if inf.tta else 'off'}")
    for o in r.objects:
        verdict = "SUCCESS" if o.success else "FAILURE"
        if o.has_grasp:
            q = f"{o.quality:.3f}" if o.quality is not None else "n/a"
            view = f", view {o.view}" if o.view is not None else ""
            lines.append(f"{o.object_name}: {verdict} (stage {o.stage}); quality {q}, width {100 * o.width_m:.1f} cm"
                         f"{view}; position {_vec(o.position)} m, approach {_vec(o.approach)}")
        else:
            lines.append(f"{o.object_name}: {verdict} (no grasp: {o.reason})")
    n = len(r.objects)
    lines.append(f"success: {r.successes}/{n} = {100 * r.rate:.0f} % (Wilson 95 % {100 * r.wilson95[0]:.0f}–"
                 f"{100 * r.wilson95[1]:.0f} %)")
    lines.append(f"picture: {r.picture}")
    lines.append(f"trial frames: {r.strip}" if r.strip is not None else r.strip_note)
    lines.append("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items()))
    return lines


# ----------------------------------------------------------------------------- command line (gg demo)

def add_demo_args(p) -> None:
    """`gg demo` options (argparse)."""
    d = DemoConfig()
    p.add_argument("--objects", type=int, nargs="+", default=list(d.objects),
                   help="test-split object positions 0..99 (default: eight evenly spaced)")
    p.add_argument("--mesh", default="", help="grasp this mesh or URDF file (metres) instead of test objects")
    p.add_argument("--distance", type=float, default=d.distance_m, help="top-down camera distance, m (default 0.5)")
    p.add_argument("--elevation", type=float, default=d.elevation_deg,
                   help="ortho / straight-in camera elevation, degrees (default 60)")
    p.add_argument("--model", choices=MODELS, default=d.model, help="shipped network (default ggcnn_plus)")
    p.add_argument("--weights", default="", help="a .msgpack checkpoint or Keras .hdf5 file instead of --model")
    p.add_argument("--pipeline", choices=PIPELINES, default=d.pipeline, help="default top-down")
    p.add_argument("--seed", type=int, default=d.seed, help="scene, RANSAC and trial seed")
    p.add_argument("--out", default=d.out, help=f"output folder (default {d.out})")
    p.add_argument("--backend", default=d.backend,
                   help="trial backend: c (MuJoCo C, default), mjx (MJX in JAX) or warp (MJX's Warp implementation)")
    p.add_argument("--size", type=int, help="camera image side, px (default 500 ortho, 300 otherwise)")
    p.add_argument("--scale-reference", type=float, default=d.scale_reference_m, metavar="M",
                   help="top-down: resample the image by distance / M before the network (0 = as it is; default: "
                        "the shipped model's setting, chosen on validation objects)")
    p.add_argument("--tta", action=argparse.BooleanOptionalAction, default=d.tta,
                   help="top-down: average the network over 8 flips and turns (default: the shipped model's setting)")
    p.add_argument("--threshold", type=float, default=d.threshold,
                   help="top-down: quality threshold of the peaks (default: the shipped model's setting)")
    p.add_argument("--no-frames", action="store_true", help="skip the trial frame strip")


def run_demo_cli(args) -> int:
    """Run `gg demo` from parsed arguments and print its report."""
    cfg = DemoConfig(objects=tuple(args.objects), mesh=args.mesh, distance_m=args.distance,
                     elevation_deg=args.elevation, model=args.model, weights=args.weights, pipeline=args.pipeline,
                     seed=args.seed, out=args.out, backend=args.backend, size=args.size,
                     scale_reference_m=args.scale_reference, tta=args.tta, threshold=args.threshold,
                     frames=not args.no_frames)
    result = run_demo(cfg)
    for line in report_lines(cfg, result):
        print(line, flush=True)
    return 0
