"""`gg demo`: one unseen object, an off-nadir depth camera, a 6-DoF grasp, executed in the simulator.

The README's first command, CPU only:

1. a test-split object of pybullet's random_urdfs (never seen in training) is dropped on the ground
   and settles (`gg.sim.make_scenes`, seeded);
2. a depth camera 1.5 m away at `elevation_deg` (default 60°) renders it (`gg.sim.render_depth`);
3. a pipeline turns the image into a world-frame grasp with a packaged network
   (`gg.nets.load_pretrained`):
   - "ortho": the orthographic pipeline (`gg.ortho.predict_grasp_6dof`, thesis §4.3: table plane,
     object frame, three synthetic views scored by entropy, the network on the best one);
   - "straight-in": the network on the oblique image, executed along the optical axis;
   - "top-down": a nadir camera instead (the elevation is ignored), approach = world -z;
   (the planar pipelines use a narrower 13.8° field of view, the training scale of the packaged
   weights; "ortho" the thesis's 40° camera, its synthetic views set their own scale);
   the planar pipelines try the `k` best peaks and take the first whose gripper clears the table;
4. the grasp runs in the MuJoCo grasp trial (`gg.sim.run_trials`: approach, close, lift, carry to
   the bin) and the verdict and failure stage are reported;
5. a picture (depth image with the grasp, the synthetic views with their scores, or the quality
   map) and, where offscreen OpenGL works, a frame strip of the trial are written to `out`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from gg.types import GGError

PIPELINES = ("ortho", "straight-in", "top-down")
MODELS = ("ggcnn", "ggcnn_plus")
# Test-split position (0..99) of the default object: random_urdfs/010, a graspable mid-sized part.
DEFAULT_OBJECT = 1
# The packaged weights were trained on 300 px nadir images with 3× the focal length of the thesis's
# 40° camera (experiments/make_weights.py, `zoom`; MODEL_CARD.md); the planar pipelines use that scale.
PLANAR_FOV_DEG = 2.0 * math.degrees(math.atan(math.tan(math.radians(20.0)) / 3.0))  # 13.8°


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Settings of one demo run (`gg demo --object 1 --elevation 60 --model ggcnn_plus --pipeline ortho`).

    object: position in the test split (0..99; random_urdfs folders ending in 0, sorted).
    elevation_deg: camera elevation above the ground, degrees (90 = nadir).
    model: packaged network, "ggcnn" or "ggcnn_plus".
    pipeline: "ortho", "straight-in" or "top-down".
    seed: seeds the scene (drop pose), RANSAC and the trial.
    out: folder for the picture and frame strip.
    backend: trial backend, "c" (MuJoCo C, fast on a CPU) or "mjx".
    size: camera image side, pixels; None = 500 for "ortho" (thesis), 300 otherwise.
    view_size, padding: synthetic view side and padding, pixels, of the orthographic pipeline
        (`gg.ortho.OrthoSettings.size`, Eq. 4.4); thesis 300 and 80.
    k: peaks tried per pipeline, best first.
    frames: write the trial frame strip (needs offscreen OpenGL).
    """

    object: int = DEFAULT_OBJECT
    elevation_deg: float = 60.0
    model: str = "ggcnn_plus"
    pipeline: str = "ortho"
    seed: int = 0
    out: str = "gg_demo"
    backend: str = "c"
    size: int | None = None
    view_size: int = 300
    padding: int = 80
    k: int = 5
    frames: bool = True

    def image_size(self) -> int:
        return self.size if self.size is not None else (500 if self.pipeline == "ortho" else 300)


class DemoResult(NamedTuple):
    """What one demo run produced (world frame, metres).

    object_name: e.g. "random_urdfs/010". camera: the `gg.sim.Camera` used.
    view: chosen synthetic view ("front", "side", "top") for "ortho", else None.
    scores: {"front", "side", "top"} -> entropy score for "ortho", else {}.
    quality: network quality of the executed grasp (None when there is none).
    has_grasp: False when the pipeline produced no executable grasp (then nothing is simulated).
    reason: why there is no grasp ("" otherwise).
    position: (3,) grasp point. approach, closing: (3,) unit vectors. width_m: opening.
    success: the trial's verdict. stage: failure stage name ("ok" on success, "no_grasp").
    picture: the picture written. strip: the frame strip, or None. strip_note: why not, or "".
    seconds: wall time per step ({"scene", "render", "pipeline", "trial", "pictures", "total"}).
    """

    object_name: str
    camera: object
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
    picture: Path
    strip: Path | None
    strip_note: str
    seconds: dict


def check_config(cfg: DemoConfig) -> DemoConfig:
    """Raise GGError naming the first bad setting."""
    if cfg.pipeline not in PIPELINES:
        raise GGError(f"pipeline must be one of {', '.join(PIPELINES)}, got {cfg.pipeline!r}")
    if cfg.model not in MODELS:
        raise GGError(f"model must be one of {', '.join(MODELS)}, got {cfg.model!r}")
    if not 0 <= cfg.object < 100:
        raise GGError(f"object must be a test-split position 0..99, got {cfg.object}")
    if not 0.0 < cfg.elevation_deg <= 90.0:
        raise GGError(f"elevation must be in (0, 90] degrees, got {cfg.elevation_deg}")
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
    """The thesis camera (1.5 m, 40° vertical fov) for "ortho"; the packaged weights' training zoom
    (`PLANAR_FOV_DEG` at 300 px) for the planar pipelines, which see the object at the camera's scale."""
    from gg.sim import Camera

    elevation = 90.0 if cfg.pipeline == "top-down" else cfg.elevation_deg
    size = cfg.image_size()
    fov = 40.0
    if cfg.pipeline != "ortho":
        fov = 2.0 * math.degrees(math.atan(math.tan(math.radians(PLANAR_FOV_DEG / 2)) * size / 300))
    return Camera(elevation_deg=elevation, height=size, width=size, fov_y_deg=fov)


def _ortho(arch, params, depth, camera, pose, key, cfg: DemoConfig):
    """Orthographic pipeline -> (grasp (1,) or None, info dict)."""
    from gg.ortho import OK, STATUS_NAMES, VIEW_NAMES, OrthoSettings, predict_grasp_6dof
    from gg.sim import Grasp, grasp_from_pose, intrinsics

    settings = OrthoSettings(size=cfg.view_size)
    r = predict_grasp_6dof(arch, params, depth, intrinsics(camera), pose, key, k=cfg.k, padding=cfg.padding,
                           settings=settings, raw_status=True)
    r = jax.tree.map(np.asarray, r)
    view = VIEW_NAMES[int(r.view)]
    info = {"view": view, "scores": {n: float(s) for n, s in zip(VIEW_NAMES, r.scores)}, "images": r.images,
            "grasps": r.grasps, "choice": int(r.choice), "quality": float(r.grasps.quality[int(r.choice)])}
    status = int(r.status)
    finite = bool(np.all(np.isfinite(r.position)) and np.all(np.isfinite(r.rotation)))
    if status != OK or not finite:
        info["reason"] = STATUS_NAMES[status] if status != OK else "non-finite grasp pose"
        return None, info
    g = grasp_from_pose(r.position, r.rotation[:, 2], r.rotation[:, 0], max(float(r.width_m), 0.0))
    return Grasp(*(np.asarray(x, np.float32)[None] for x in g)), info


def _planar(arch, params, depth, camera, target, cfg: DemoConfig):
    """Straight-in / top-down -> (grasp (1,) or None, info dict): first of the k peaks clearing the table."""
    from gg.nets.postprocess import find_grasps, predict_maps
    from gg.sim import Grasp, grasps_from_pixels, hits_table

    maps = predict_maps(arch, params, depth)
    g = jax.tree.map(np.asarray, find_grasps(maps, k=cfg.k))
    mode = "top_down" if cfg.pipeline == "top-down" else "straight_in"
    k = g.row.shape[0]
    cands = grasps_from_pixels(np.repeat(depth[None], k, 0), g.row, g.col, g.angle, g.width_px, camera,
                               targets=np.repeat(np.asarray(target, np.float32)[None], k, 0), mode=mode)
    cands = Grasp(*(np.asarray(x) for x in cands))
    finite = np.isfinite(cands.position).all(1) & np.isfinite(cands.rotation).all((1, 2)) & np.isfinite(cands.width)
    ok = np.asarray(g.valid, bool) & finite & ~np.asarray(hits_table(cands))
    info = {"view": None, "scores": {}, "quality_map": np.asarray(maps.quality), "grasps": g}
    if not ok.any():
        info["reason"] = ("no quality peak above the threshold" if not g.valid.any()
                          else "every peak's gripper would hit the table")
        info["choice"], info["quality"] = 0, None
        return None, info
    j = int(np.argmax(ok))
    info["choice"], info["quality"] = j, float(g.quality[j])
    return Grasp(*(x[j:j + 1].astype(np.float32) for x in cands)), info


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


def write_picture(path: Path, depth: np.ndarray, camera, pose, target, grasp, info: dict, title: str) -> Path:
    """The demo picture: the depth image (zoomed on `target`, the object's (3,) world position) with the executed grasp, plus the synthetic views (ortho) with their
    scores and the grasp on the chosen view, or the quality map with the pixel grasp (planar pipelines)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gg.ortho import VIEW_NAMES

    ortho = info.get("images") is not None
    n = 4 if ortho else 2
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 4.0), constrained_layout=True)
    shown = np.where(depth < camera.far, depth, np.nan)
    # Zoom on a 0.4 m window around the object (it covers a few percent of the frame).
    (r0, c0), half = _object_window(camera, pose, target)
    h, w = depth.shape
    rows = (max(0, r0 - half), min(h, r0 + half))
    cols = (max(0, c0 - half), min(w, c0 + half))
    window = shown[rows[0]:rows[1], cols[0]:cols[1]]
    ok = np.isfinite(window).any()
    axes[0].imshow(shown, cmap="gray", vmin=np.nanmin(window) if ok else None, vmax=np.nanmax(window) if ok else None)
    axes[0].set_xlim(cols[0] - 0.5, cols[1] - 0.5)
    axes[0].set_ylim(rows[1] - 0.5, rows[0] - 0.5)
    axes[0].set_title(f"depth (zoomed), {camera.elevation_deg:.0f}° camera")
    if grasp is not None:
        _draw_grasp_3d(axes[0], grasp, camera, pose)
    if ortho:
        for v, ax in enumerate(axes[1:]):
            name = VIEW_NAMES[v]
            ax.imshow(info["images"][v], cmap="viridis")
            chosen = name == info["view"]
            ax.set_title(f"{name}: entropy {info['scores'][name]:.2f}" + ("  [chosen]" if chosen else ""),
                         fontweight="bold" if chosen else "normal")
            if chosen and bool(np.asarray(info["grasps"].valid)[info["choice"]]):
                _draw_rect(ax, info["grasps"], info["choice"], "lime")
    else:
        q = info["quality_map"]
        axes[1].imshow(q, cmap="jet", vmin=0.0, vmax=max(1.0, float(np.nanmax(q))))
        axes[1].set_title("grasp quality")
        if grasp is not None:
            _draw_rect(axes[1], info["grasps"], info["choice"], "white")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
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
    """Run the demo (see the module docstring); writes `<out>/demo.png` and `<out>/demo_trial.png`.

    Raises:
      GGError: bad settings, or the packaged weights are missing (`gg.nets.load_pretrained`).
    """
    from gg.nets.pretrained import load_pretrained
    from gg.sim import STAGE_NAMES, camera_pose, load_objects, make_scenes, render_depth, run_trials

    check_config(cfg)
    t_start = time.perf_counter()
    seconds = {}
    arch, params = load_pretrained(cfg.model)  # first: no simulation before a missing-weights error
    k_scene, k_ransac, k_trial = jax.random.split(jax.random.key(cfg.seed), 3)

    t = time.perf_counter()
    obj = load_objects("test", indices=[cfg.object])[0]
    scenes = make_scenes([obj], 1, k_scene, backend="c", nthread=1)
    seconds["scene"] = time.perf_counter() - t

    t = time.perf_counter()
    camera = _camera(cfg)
    depth = np.asarray(render_depth(scenes, camera))[0]
    pose = np.asarray(camera_pose(camera, scenes.position[0]))
    seconds["render"] = time.perf_counter() - t

    t = time.perf_counter()
    if cfg.pipeline == "ortho":
        grasp, info = _ortho(arch, params, depth, camera, pose, k_ransac, cfg)
    else:
        grasp, info = _planar(arch, params, depth, camera, scenes.position[0], cfg)
    seconds["pipeline"] = time.perf_counter() - t

    t = time.perf_counter()
    if grasp is not None:
        if cfg.backend == "warp":  # Warp logs every kernel module it loads; the demo prints its own lines
            import warp  # pylint: disable=import-outside-toplevel

            warp.config.log_level = warp.LOG_WARNING
        res = run_trials(scenes, grasp, k_trial, backend=cfg.backend)
        success, stage = bool(res.success[0]), STAGE_NAMES[int(res.stage[0])]
    else:
        success, stage = False, "no_grasp"
    seconds["trial"] = time.perf_counter() - t

    t = time.perf_counter()
    out = Path(cfg.out)
    title = (f"{obj.name}, {cfg.model}, {cfg.pipeline}, elevation {camera.elevation_deg:.0f}°: "
             f"{'SUCCESS' if success else 'FAILURE'} ({stage})")
    picture = write_picture(out / "demo.png", depth, camera, pose, scenes.position[0], grasp, info, title)
    strip, note = None, "frame strip not requested"
    if grasp is not None and cfg.frames:
        strip, note = _frame_strip(scenes, grasp, k_trial, out / "demo_trial.png", title)
    elif grasp is None:
        note = "no grasp, no trial to show"
    seconds["pictures"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t_start

    nan3 = np.full(3, np.nan)
    return DemoResult(
        object_name=obj.name, camera=camera, view=info["view"], scores=info["scores"], quality=info["quality"],
        has_grasp=grasp is not None, reason=info.get("reason", ""),
        position=grasp.position[0] if grasp is not None else nan3,
        approach=grasp.rotation[0][:, 2] if grasp is not None else nan3,
        closing=grasp.rotation[0][:, 0] if grasp is not None else nan3,
        width_m=float(grasp.width[0]) if grasp is not None else float("nan"),
        success=success, stage=stage, picture=picture, strip=strip, strip_note=note, seconds=seconds)


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:+.3f}" for x in np.asarray(v, float)) + "]"


def report_lines(cfg: DemoConfig, r: DemoResult) -> list[str]:
    """The lines `gg demo` prints."""
    cam = r.camera
    lines = [f"object: {r.object_name} (test split #{cfg.object}), scene seed {cfg.seed}",
             f"camera: {cam.elevation_deg:.0f}° elevation, {cam.distance_m:.1f} m, {cam.height}x{cam.width} px; "
             f"model {cfg.model}; pipeline {cfg.pipeline}"]
    if r.view is not None:
        scores = ", ".join(f"{k} {v:.3f}" for k, v in r.scores.items())
        lines.append(f"view: {r.view} (entropy scores: {scores})")
    if r.has_grasp:
        q = f"{r.quality:.3f}" if r.quality is not None else "n/a"
        lines += [f"grasp: quality {q}, width {100 * r.width_m:.1f} cm",
                  f"pose (world, m): position {_vec(r.position)}, approach {_vec(r.approach)}, "
                  f"closing {_vec(r.closing)}"]
    else:
        lines.append(f"grasp: none ({r.reason})")
    lines.append(f"verdict: {'SUCCESS' if r.success else 'FAILURE'} (stage {r.stage})")
    lines.append(f"picture: {r.picture}")
    lines.append(f"trial frames: {r.strip}" if r.strip is not None else r.strip_note)
    lines.append("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items()))
    return lines


# ----------------------------------------------------------------------------- command line (gg demo)

def add_demo_args(p) -> None:
    """`gg demo` options (argparse)."""
    d = DemoConfig()
    p.add_argument("--object", type=int, default=d.object,
                   help=f"test-split object position 0..99 (default {d.object}: random_urdfs/010)")
    p.add_argument("--elevation", type=float, default=d.elevation_deg, help="camera elevation, degrees (default 60)")
    p.add_argument("--model", choices=MODELS, default=d.model, help="packaged network (default ggcnn_plus)")
    p.add_argument("--pipeline", choices=PIPELINES, default=d.pipeline, help="default ortho")
    p.add_argument("--seed", type=int, default=d.seed, help="scene, RANSAC and trial seed")
    p.add_argument("--out", default=d.out, help=f"output folder (default {d.out})")
    p.add_argument("--backend", default=d.backend, help="trial backend: c (MuJoCo C, default), mjx (MJX in JAX) or warp (MJX's Warp implementation)")
    p.add_argument("--size", type=int, help="camera image side, px (default 500 ortho, 300 otherwise)")
    p.add_argument("--no-frames", action="store_true", help="skip the trial frame strip")


def run_demo_cli(args) -> int:
    """Run `gg demo` from parsed arguments and print its report."""
    cfg = DemoConfig(object=args.object, elevation_deg=args.elevation, model=args.model, pipeline=args.pipeline,
                     seed=args.seed, out=args.out, backend=args.backend, size=args.size, frames=not args.no_frames)
    result = run_demo(cfg)
    for line in report_lines(cfg, result):
        print(line, flush=True)
    return 0
