"""Pictures of the simulator: a grasp trial as frames, and a contact sheet of scenes with depth.

Trial frames. `trial_frames` replays one trial in MuJoCo C (`mj_step` in a Python loop) with the
very control table that `run_trials` uses (gg.sim.trials: same teleport, approach, close, lift,
carry, release, settle; same record and the same `summarize`, so the verdict shown is computed
exactly as the benchmark computes it) and renders frames with MuJoCo's offscreen renderer
(`mujoco.Renderer`). The view is a free camera that follows the midpoint of the tool point and
the object's centre of mass, backing off as they separate, so the grasp and the drop into the
bin stay in the picture. `save_frame_strip` writes a labelled strip PNG (matplotlib);
`save_gif` an animated GIF (imageio).

GL. MuJoCo picks its OpenGL backend from the MUJOCO_GL environment variable when `mujoco` is
first imported (glfw by default, which needs a display). On a headless machine set
MUJOCO_GL=egl (GPU or Mesa EGL: `libegl1`, present here) or MUJOCO_GL=osmesa (`libosmesa6`)
before importing gg. If MUJOCO_GL is unset on a headless Linux machine, `make_renderer` uses
EGL, then OSMesa, directly, and raises `GLUnavailable` when neither works (tests skip on it).

Contact sheet. `contact_sheet` draws one row per scene: a colour render of the object resting
on the ground (MuJoCo, camera aimed at the object) and each of the scene's depth images
(`Scenes.depth`, or rendered with gg.sim.render_depth for the cameras passed), with the depth
range of the object's neighbourhood as colour scale.
"""

from __future__ import annotations

import io
import os
import sys
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from gg.io import write_bytes_atomic
from gg.sim import mjcf, trials
from gg.sim.camera import Camera
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.sim.mjcf import DEFAULT_WORLD, WorldSpec
from gg.sim.protocol import check_trial_inputs
from gg.sim.trials import DEFAULT_PROTOCOL, Protocol
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D

PHASES = ("approach", "close", "lift", "carry", "release", "settle")


class GLUnavailable(GGError):
    """No OpenGL backend could make an offscreen context (set MUJOCO_GL=egl or osmesa)."""


def _with_context(model: mujoco.MjModel, height: int, width: int, context_cls):
    from mujoco.rendering.classic import gl_context  # pylint: disable=import-outside-toplevel

    saved = gl_context.GLContext
    gl_context.GLContext = context_cls
    try:
        return mujoco.Renderer(model, height, width)
    finally:
        gl_context.GLContext = saved


def _headless_contexts():
    """GLContext classes to try when MUJOCO_GL is unset and there is no display (Linux)."""
    import ctypes.util  # pylint: disable=import-outside-toplevel

    out = []
    for name, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            try:
                out.append((name, __import__(f"mujoco.{name}", fromlist=["GLContext"]).GLContext))
            except Exception:  # pylint: disable=broad-except
                pass
    return out


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """An offscreen `mujoco.Renderer` for `model`.

    With MUJOCO_GL set, or a display present, MuJoCo's own choice is used. Otherwise (a
    headless Linux machine and MUJOCO_GL unset, where MuJoCo's default glfw cannot work) EGL,
    then OSMesa, are used directly; a failed glfw attempt is never made first, because after
    one MuJoCo's next context creation can abort the process.

    Args:
        model: the MjModel to draw (its offscreen buffer is enlarged to fit).
        height, width: image size, pixels.

    Raises:
        GLUnavailable: when no OpenGL backend works.
    """
    # the trial models carry no lights: a brighter headlight instead of MuJoCo's dim default
    model.vis.headlight.ambient[:] = 0.35
    model.vis.headlight.diffuse[:] = 0.65
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    headless = not os.environ.get("MUJOCO_GL") and sys.platform.startswith("linux") and not os.environ.get("DISPLAY")
    if not headless:
        try:
            return mujoco.Renderer(model, height, width)
        except Exception as e:  # pylint: disable=broad-except
            raise GLUnavailable(
                f"no OpenGL context for offscreen rendering with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} "
                f"(try MUJOCO_GL=egl or osmesa): {' '.join(str(e).split())[:200]}"
            ) from e
    errors = []
    for name, context_cls in _headless_contexts():
        try:
            return _with_context(model, height, width, context_cls)
        except Exception as e:  # pylint: disable=broad-except
            errors.append(f"{name}: {' '.join(str(e).split())[:160]}")
    raise GLUnavailable(
        "no headless OpenGL backend (MUJOCO_GL unset, no DISPLAY; neither libEGL nor libOSMesa worked"
        + (": " + "; ".join(errors) if errors else "") + "); install libegl1 or libosmesa6 and set MUJOCO_GL"
    )


class TrialFrames(NamedTuple):
    """One rendered trial.

    frames: (K, H, W, 3) uint8 RGB images.
    steps: (K,) int, simulation step after which each frame was taken (0 = before the first).
    labels: K strings, "<phase> <time> s".
    success: bool, the trial's verdict. stage: int, trials.STAGE_*.
    record: (N, 8) float32 per-step record (see gg.sim.trials.summarize).
    """

    frames: np.ndarray
    steps: np.ndarray
    labels: list
    success: bool
    stage: int
    record: np.ndarray


def _look(cam: mujoco.MjvCamera, tool: np.ndarray, com: np.ndarray, azimuth: float, elevation: float):
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = 0.5 * (tool + com)
    cam.distance = 0.45 + 1.2 * float(np.linalg.norm(tool - com))
    cam.azimuth, cam.elevation = azimuth, elevation


def trial_frames(
    scenes: Scenes,
    grasps: Grasp6D,
    index: int,
    key: jax.Array,
    *,
    n_frames: int | None = None,
    height: int = 240,
    width: int = 320,
    azimuth: float = 135.0,
    elevation: float = -25.0,
    protocol: Protocol = DEFAULT_PROTOCOL,
    gripper: GripperSpec = DEFAULT_GRIPPER,
    world: WorldSpec = DEFAULT_WORLD,
) -> TrialFrames:
    """Replays trial `index` of (scenes, grasps) in MuJoCo C and renders `n_frames` frames.

    Args:
        scenes, grasps, key: as for gg.sim.run_trials (the controls are computed for all
            trials exactly as there, and trial `index` is replayed).
        index: which trial.
        n_frames: frames evenly spaced in time from the first state to the last (>= 2);
            None: the first state, the end of every phase and the middle of the carry (8).
        height, width: frame size, pixels.
        azimuth, elevation: view direction of the following camera, degrees (MuJoCo's free
            camera convention: elevation < 0 looks down).
        protocol, gripper, world: trial constants.

    Returns:
        TrialFrames.

    Raises:
        GLUnavailable: no offscreen OpenGL. GGError: bad index or inputs.
    """
    check_trial_inputs(scenes, grasps, gripper)
    if not 0 <= index < len(scenes):
        raise GGError(f"trial index {index} out of range of {len(scenes)} trials")
    if n_frames is not None and n_frames < 2:
        raise GGError(f"n_frames must be >= 2, got {n_frames}")
    prep = trials.prepare(grasps, key, protocol=protocol, gripper=gripper, world=world)
    controls = prep.controls[index]
    n_steps = len(controls)
    m = mjcf.build_model(scenes.objects[int(scenes.object_index[index])], gripper=gripper, world=world)
    d = mujoco.MjData(m)
    d.qpos[:] = trials.initial_qpos(
        m, scenes.position[index], scenes.quaternion[index], prep.pre[index], prep.quat[index],
        prep.q_open[index],
    )
    d.mocap_pos[0], d.mocap_quat[0], d.ctrl[:] = controls[0, 2:5], controls[0, 5:9], controls[0, :2]
    rec_idx = trials.record_index(m)
    record = np.zeros((n_steps, 8), np.float32)
    bounds = np.cumsum(trials.phase_steps(protocol, world.timestep))
    if n_frames is None:
        shoot = {0, *bounds.tolist(), int(bounds[2] + bounds[3]) // 2}
    else:
        shoot = set(np.linspace(0, n_steps, n_frames).round().astype(int).tolist())
    renderer = make_renderer(m, height, width)
    cam = mujoco.MjvCamera()
    frames, steps = [], []
    obj_body = m.body("object").id
    grip_adr = m.joint("gripper").qposadr[0]

    def shot(step):
        if step == 0:
            mujoco.mj_forward(m, d)  # derived positions (xipos) of the first state
        _look(cam, d.qpos[grip_adr:grip_adr + 3].copy(), d.xipos[obj_body].copy(), azimuth, elevation)
        renderer.update_scene(d, camera=cam)
        frames.append(renderer.render().copy())
        steps.append(step)

    try:
        if 0 in shoot:
            shot(0)
        for k in range(n_steps):
            d.ctrl[:], d.mocap_pos[0], d.mocap_quat[0] = controls[k, :2], controls[k, 2:5], controls[k, 5:9]
            mujoco.mj_step(m, d)
            record[k] = d.qpos[rec_idx]
            if k + 1 in shoot:
                shot(k + 1)
    finally:
        renderer.close()
    res = trials.summarize_records(record[None], np.asarray(scenes.position[index:index + 1], np.float32),
                                   prep.tool[index:index + 1], protocol=protocol, world=world)
    labels = []
    for s in steps:
        phase = PHASES[min(int(np.searchsorted(bounds, s, side="left")), len(PHASES) - 1)] if s else "start"
        labels.append(f"{phase} {s * world.timestep:.2f} s")
    return TrialFrames(np.stack(frames), np.asarray(steps), labels, bool(res.success[0]), int(res.stage[0]), record)


def save_frame_strip(frames: np.ndarray, path: str, *, labels: Sequence[str] = (), title: str = "",
                     columns: int | None = None) -> str:
    """Writes frames (K, H, W, 3) uint8 as one labelled strip (or grid of `columns`) PNG; returns path."""
    import matplotlib  # pylint: disable=import-outside-toplevel

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

    k = len(frames)
    cols = columns or k
    rows = -(-k // cols)
    h, w = frames.shape[1:3]
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 2.2 * w / h, rows * 2.2 + (0.4 if title else 0)),
                             squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i < k:
            ax.imshow(frames[i])
            if i < len(labels):
                ax.set_title(labels[i], fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)
    return path


def save_gif(frames: np.ndarray, path: str, *, fps: float = 10.0) -> str:
    """Writes frames (K, H, W, 3) uint8 as an animated GIF (imageio); returns path."""
    import imageio.v3 as iio  # pylint: disable=import-outside-toplevel

    data = iio.imwrite("<bytes>", np.asarray(frames, np.uint8), extension=".gif", duration=1000.0 / fps, loop=0)
    write_bytes_atomic(path, data)  # a unique temporary file, then os.replace
    return path


def _savefig(fig, path: str) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    write_bytes_atomic(path, buf.getvalue())


def scene_images(scenes: Scenes, *, height: int = 200, width: int = 200, distance: float = 0.35,
                 azimuth: float = 135.0, elevation: float = -35.0) -> np.ndarray:
    """(S, H, W, 3) uint8 colour renders of each scene's object resting on the ground (MuJoCo).

    Raises:
        GLUnavailable: no offscreen OpenGL.
    """
    out = np.zeros((len(scenes), height, width, 3), np.uint8)
    cache: dict[int, tuple] = {}
    try:
        for i in range(len(scenes)):
            o = int(scenes.object_index[i])
            if o not in cache:
                m = mjcf.build_model(scenes.objects[o], with_gripper=False)
                cache[o] = (m, mujoco.MjData(m), make_renderer(m, height, width))
            m, d, r = cache[o]
            d.qpos[:3], d.qpos[3:7] = scenes.position[i], scenes.quaternion[i]
            mujoco.mj_forward(m, d)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = scenes.position[i]
            cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
            r.update_scene(d, camera=cam)
            out[i] = r.render()
    finally:
        for _, _, r in cache.values():
            r.close()
    return out


def contact_sheet(
    scenes: Scenes,
    path: str,
    *,
    depth: Mapping[str, np.ndarray] | None = None,
    cameras: Mapping[str, Camera] | None = None,
    max_scenes: int = 12,
    rgb: bool = True,
) -> str:
    """Writes a contact sheet PNG: one row per scene, a colour render and its depth images.

    Args:
        scenes: the scenes (the first `max_scenes` are drawn).
        path: output PNG path (written atomically).
        depth: {camera name: (S, H, W) float32 metres}; default `scenes.depth`.
        cameras: {name: Camera} to render depth for (gg.sim.render_depth) when neither
            `depth` nor `scenes.depth` has images.
        max_scenes: rows at most.
        rgb: include the MuJoCo colour render (needs OpenGL; False draws depth only).

    Returns:
        path.
    """
    import matplotlib  # pylint: disable=import-outside-toplevel

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

    n = min(len(scenes), max_scenes)
    if n == 0:
        raise GGError("contact_sheet needs at least one scene")
    sub = Scenes(scenes.objects, scenes.object_index[:n], scenes.position[:n], scenes.quaternion[:n],
                 scenes.seed[:n], scenes.settings)
    depth = dict(depth if depth is not None else scenes.depth)
    if not depth and cameras:
        from gg.sim.render import render_depth  # pylint: disable=import-outside-toplevel

        depth = {name: render_depth(sub, cam) for name, cam in cameras.items()}
    depth = {k: np.asarray(v)[:n] for k, v in depth.items()}
    for k, v in depth.items():
        if v.ndim != 3 or len(v) != n:
            raise GGError(f"depth[{k!r}] must be (S, H, W) with S >= {n}, got {v.shape}")
    if not depth and not rgb:
        raise GGError("contact_sheet has nothing to draw: no depth images and rgb=False")
    colour = scene_images(sub) if rgb else None
    cols = (1 if rgb else 0) + len(depth)
    fig, axes = plt.subplots(n, cols, figsize=(2.4 * cols, 2.4 * n), squeeze=False)
    for i in range(n):
        j = 0
        name = scenes.objects[int(sub.object_index[i])].name
        if rgb:
            axes[i, 0].imshow(colour[i])
            axes[i, 0].set_title(f"{name} #{i}", fontsize=8)
            j = 1
        for cam_name, img in depth.items():
            im = img[i]
            lo = float(np.min(im))
            hi = float(np.percentile(im, 95))
            hi = hi if hi > lo else lo + 1e-3
            h = axes[i, j].imshow(im, cmap="viridis", vmin=lo, vmax=hi)
            axes[i, j].set_title(f"{cam_name} depth (m)", fontsize=8)
            fig.colorbar(h, ax=axes[i, j], fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)
            j += 1
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    _savefig(fig, path)
    plt.close(fig)
    return path
