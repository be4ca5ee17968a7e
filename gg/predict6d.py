"""`gg predict6d`: the orthographic 6-DoF pipeline (`gg.ortho`, thesis §4.3) on one real depth frame.

One library function per step the command needs:

* `table_to_camera`: the table plane of a frame (the pipeline's own RANSAC fit, same key, so the
  same plane), as the (4, 4) transform of the *table frame* into the camera frame;
* `table_extrinsics` (`--table-auto`) and `elevation_extrinsics` (`--camera-elevation`): the
  camera-to-table transform, from the fitted plane or from a known tilt;
* `predict_6dof_frame`: `gg.ortho.predict_grasp_6dof` on the frame, its grasp in the standard pose
  form of `docs/predict_json.md` (4×4 matrix, quaternion x y z w, opening, frame);
* `write_views_overlay`: the picture of the input with the grasp and the three canonical views.

The table frame (right-handed, metres): z = the table normal, up (towards the camera); x = the
camera's x axis (image right) projected on the table; y = z × x, the horizontal viewing direction
(away from the camera); origin = where the optical axis meets the table. It is `gg.ortho`'s plane
frame (`gg.ortho.segment.plane_to_camera`). Camera frame: OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.types import GGError


@functools.partial(jax.jit, static_argnames=("settings",))
def _table_to_camera_jit(depth_m, intrinsics, key, *, settings):
    from gg.geometry import depth_to_points
    from gg.ortho.plane import fit_plane
    from gg.ortho.segment import plane_to_camera

    s = settings
    points, valid = depth_to_points(depth_m, intrinsics)
    plane = fit_plane(key, points, valid, threshold=s.plane_threshold, n_hypotheses=s.n_hypotheses,
                      n_eval=s.n_eval, min_inliers=s.min_plane_inliers, min_fraction=s.min_plane_fraction)
    return plane_to_camera(plane), plane.found, plane.n_inliers


def table_to_camera(depth_m: np.ndarray, intrinsics: Any, key: jax.Array, settings=None) -> np.ndarray:
    """(4, 4) float64 transform from the table frame (module docstring) to the camera frame.

    The plane is fitted exactly as `gg.ortho.ortho_scene` fits it (`fit_plane` with the
    settings' thresholds and the same `key`), so the frame is the pipeline's own plane frame.

    Args:
      depth_m: (H, W) float32 z-depth, metres, NaN holes.
      intrinsics: fx, fy, cx, cy in pixels (`gg.geometry.Intrinsics`).
      key: the RANSAC key (pass the pipeline's key).
      settings: `gg.ortho.OrthoSettings` (default: its defaults).

    Raises:
      GGError: no table plane found (too few inliers: no table in view, or depth in wrong units).
    """
    from gg.geometry import Intrinsics
    from gg.ortho import OrthoSettings

    settings = OrthoSettings() if settings is None else settings
    k = Intrinsics(*(float(getattr(intrinsics, f)) for f in ("fx", "fy", "cx", "cy")))
    t, found, n_in = _table_to_camera_jit(jnp.asarray(depth_m, jnp.float32), k, key, settings=settings)
    if not bool(found):
        raise GGError(f"no table plane found in the depth frame ({int(n_in)} inlier points within "
                      f"{settings.plane_threshold:g} m of the best plane); --table-auto needs the supporting surface "
                      "in view: give the camera pose with --extrinsics FILE or --camera-elevation DEG instead")
    return np.asarray(t, np.float64)


def _invert(t: np.ndarray) -> np.ndarray:
    r, p = t[:3, :3], t[:3, 3]
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r.T, -r.T @ p
    return out


def table_extrinsics(depth_m: np.ndarray, intrinsics: Any, key: jax.Array, settings=None) -> np.ndarray:
    """(4, 4) float64 camera-to-table transform recovered from the table plane (`--table-auto`).

    The inverse of `table_to_camera`: p_table = T[:3, :3] @ p_cam + T[:3, 3]. Raises GGError as it.
    """
    t = table_to_camera(depth_m, intrinsics, key, settings)
    u, _, vt = np.linalg.svd(t[:3, :3])  # float32 fit: make it exactly rigid
    t[:3, :3] = u @ vt
    return _invert(t)


def camera_height_m(depth_m: np.ndarray, intrinsics: Any, key: jax.Array, settings=None) -> float:
    """Distance of the camera centre above the fitted table plane, metres (raises GGError as
    `table_to_camera`)."""
    return float(table_extrinsics(depth_m, intrinsics, key, settings)[2, 3])


def elevation_extrinsics(elevation_deg: float, height_m: float) -> np.ndarray:
    """(4, 4) float64 camera-to-table transform of a camera tilted `elevation_deg` below the
    horizon (90 = looking straight down) at `height_m` above the table, with no roll.

    The table frame is that of the module docstring (so it agrees with `table_extrinsics` for a
    camera without roll): camera x = table x; the optical axis is (0, cos e, -sin e) in the
    table frame and meets the table at the origin; the camera centre is at
    (0, -h cos e / sin e, h). This is `gg.sim.camera.camera_pose` for azimuth 90°, seen from the
    table frame (whose x, y are the simulator's -x, -y).

    Raises:
      GGError: elevation outside (0, 90] degrees or a height that is not a positive number of metres.
    """
    if not (math.isfinite(elevation_deg) and 0.0 < elevation_deg <= 90.0):
        raise GGError(f"--camera-elevation must be in (0, 90] degrees (90 = looking straight down), "
                      f"got {elevation_deg:g}")
    if not (math.isfinite(height_m) and 0.0 < height_m <= 100.0):
        raise GGError(f"camera height must be a positive number of metres (at most 100), got {height_m:g}")
    e = math.radians(elevation_deg)
    ce, se = (0.0 if elevation_deg == 90.0 else math.cos(e)), math.sin(e)
    forward = np.array([0.0, ce, -se])
    right = np.array([1.0, 0.0, 0.0])
    down = np.cross(forward, right)
    t = np.eye(4)
    t[:3, :3] = np.stack([right, down, forward], axis=1)
    t[:3, 3] = -height_m / se * forward
    return t


class Prediction6D(NamedTuple):
    """A `gg predict6d` result (numpy; metres, radians).

    result: the `gg.ortho.OrthoResult` (numpy leaves), in `frame`.
    ok: status OK and a finite pose. status: the status name ("ok" or the reason there is no grasp).
    pose: {"pose_matrix" (4, 4), "position" (3,), "quaternion_xyzw" (4,), "opening_m", "approach"
      (3,), "closing" (3,)} in `frame` (None unless ok); the gripper frame of `docs/predict_json.md`.
    """

    result: Any
    ok: bool
    status: str
    pose: dict | None


def predict_6dof_frame(arch, params, depth_m: np.ndarray, intrinsics: Any, extrinsics: np.ndarray, key: jax.Array,
                       *, view: str = "entropy", k: int = 5, padding: int | None = None,
                       view_size: int = 300) -> Prediction6D:
    """The orthographic pipeline on one frame of any size, with its grasp in standard pose form.

    Args:
      arch, params: a gg network whose maps have its input's size (GG-CNN, GG-CNN+, RSS Keras).
      depth_m: (H, W) float32 z-depth, metres, NaN holes.
      intrinsics: fx, fy, cx, cy, pixels. extrinsics: (4, 4) camera-to-frame transform (identity
        for the camera frame).
      key: RANSAC key (same key, same result).
      view: "entropy" / "mass" selection or a forced "front" / "side" / "top" view.
      k: candidates tried, best first; padding, view_size: synthetic views (`gg.ortho.OrthoSettings`);
        padding None = `gg.ortho.SHIPPED_PADDING`, the shipped weights' padding.

    Returns:
      Prediction6D; a scene without a grasp has ok False and its status, never an exception.

    Raises:
      GGError: bad input (as `gg.ortho.predict_grasp_6dof`).
    """
    from gg.geometry import Intrinsics
    from gg.nets.pose import matrix_to_quaternion_xyzw
    from gg.ortho import OK, SHIPPED_PADDING, STATUS_NAMES, OrthoSettings, predict_grasp_6dof

    padding = SHIPPED_PADDING if padding is None else padding

    cam = Intrinsics(*(float(getattr(intrinsics, f)) for f in ("fx", "fy", "cx", "cy")))
    r = predict_grasp_6dof(arch, params, np.asarray(depth_m, np.float32), cam, np.asarray(extrinsics, np.float32), key,
                           view=view, k=k, padding=padding, settings=OrthoSettings(size=view_size), raw_status=True)
    r = jax.tree.map(np.asarray, r)
    code = int(r.status)
    g = r.grasp
    finite = bool(np.isfinite(g.position).all() and np.isfinite(g.rotation).all() and np.isfinite(g.width))
    ok = code == OK and finite
    status = STATUS_NAMES[code] if code != OK else ("ok" if finite else "non-finite grasp pose")
    pose = None
    if ok:
        rot = np.asarray(g.rotation, np.float64)
        u, _, vt = np.linalg.svd(rot)  # float32 pipeline: report an exactly rigid rotation
        rot = u @ vt
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rot, g.position
        pose = {"pose_matrix": m, "position": np.asarray(g.position, np.float64),
                "quaternion_xyzw": np.asarray(matrix_to_quaternion_xyzw(m), np.float64),
                "opening_m": float(max(float(g.width), 0.0)), "approach": rot[:, 2], "closing": rot[:, 0]}
    return Prediction6D(r, ok, status, pose)


def _project(points: np.ndarray, intrinsics: Any, extrinsics: np.ndarray) -> np.ndarray:
    """(N, 2) [row, col] pixels of (N, 3) frame points seen by the camera (NaN behind it)."""
    inv = _invert(np.asarray(extrinsics, np.float64))
    p = points @ inv[:3, :3].T + inv[:3, 3]
    z = np.where(p[:, 2] > 1e-6, p[:, 2], np.nan)
    return np.stack([intrinsics.fy * p[:, 1] / z + intrinsics.cy, intrinsics.fx * p[:, 0] / z + intrinsics.cx], 1)


def write_views_overlay(path: str | Path, depth_m: np.ndarray, pred: Prediction6D, intrinsics: Any,
                        extrinsics: np.ndarray) -> Path:
    """Save a four-panel picture: the input depth with the grasp projected into it (jaws red,
    approach cyan), and the three canonical views (front, side, top) titled with their scores,
    the chosen one framed, its grasp rectangle drawn.

    Args:
      depth_m: (H, W) metres. pred: `predict_6dof_frame`'s result. intrinsics: fx, fy, cx, cy.
      extrinsics: the (4, 4) camera-to-frame transform the pipeline ran with.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gg.data.rect import grasps_to_corners
    from gg.ortho import VIEW_NAMES

    r = pred.result
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.0), constrained_layout=True)
    ax = axes[0]
    ax.imshow(depth_m, cmap="gray")
    if pred.ok:
        p, w = pred.pose["position"], pred.pose["opening_m"]
        c, a = pred.pose["closing"], pred.pose["approach"]
        rc = _project(np.stack([p - c * w / 2, p + c * w / 2, p - a * 0.10, p]), intrinsics, extrinsics)
        ax.plot(rc[:2, 1], rc[:2, 0], "-", color="red", lw=2.5)
        ax.plot(rc[2:, 1], rc[2:, 0], "-", color="cyan", lw=1.5)
        ax.plot(rc[3, 1], rc[3, 0], "o", color="yellow", ms=4)
        ax.set_title(f"depth + grasp ({100 * w:.1f} cm opening)", fontsize=9)
    else:
        ax.set_title(f"no grasp: {pred.status}", fontsize=9, color="red")
    view, choice = int(r.view), int(r.choice)
    for i, name in enumerate(VIEW_NAMES):
        ax = axes[i + 1]
        ax.imshow(r.images[i], cmap="viridis")
        chosen = i == view
        ax.set_title(f"{name}: score {float(r.scores[i]):.3f}" + (" (chosen)" if chosen else ""), fontsize=9,
                     color="green" if chosen else "black")
        if chosen:
            for spine in ax.spines.values():
                spine.set_edgecolor("lime")
                spine.set_linewidth(3)
            if pred.ok:
                one = jax.tree.map(lambda x: np.asarray(x)[choice:choice + 1], r.grasps)
                corners = np.asarray(grasps_to_corners(one))[0]
                closed = np.vstack([corners, corners[:1]])
                ax.plot(closed[:, 1], closed[:, 0], "-", color="white", lw=1.2)
                for j0, j1 in ((1, 2), (3, 0)):
                    ax.plot(corners[[j0, j1], 1], corners[[j0, j1], 0], "-", color="red", lw=2.5)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
