"""The orthographic pipeline end to end: off-nadir depth -> canonical views -> 6-DoF grasp (thesis §4.3).

depth --depth_to_points--> cloud (camera frame) --fit_plane--> table --segment_object--> object
--object_to_plane--> object frame --view_geometry / synthesize_views--> three synthetic images and
their scores --select--> one view --network, smoothing, top-k peaks--> pixel grasps --first that
clears the table--> pose in the object frame --> plane -> camera -> world (points transformed,
directions only rotated).

Everything is written for one scene with static shapes; `predict_grasp_6dof` jits it once per
(arch, settings, image size) and `predict_grasp_6dof_batch` vmaps it over scenes. Failures are
status codes in the result (`STATUS_NAMES`); the Python entry points raise `GGError` naming the
status unless `raw_status=True`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from gg.checks import (MAX_SIDE_PX, as_array, as_float, as_int, check_float_dtype, check_image_size, check_key,
                       check_pinhole, check_values)
from gg.nets.arch import Arch, apply, check_arch, init
from gg.nets.ensemble import check_network, forward as network_forward
from gg.nets.postprocess import MAX_K, MAX_SIGMA_PX, grasps_from_maps, smooth_maps
from gg.geometry import depth_to_points, rotate_directions, transform_points
from gg.ortho.grasp import Jaws, endpoint_clearance, grasp_rotation, jaw_clearance, pixel_to_object
from gg.ortho.plane import CAMERA_AIM, fit_plane
from gg.ortho.segment import DEFAULT_ROI, object_to_plane, plane_to_camera, segment_object, to_frame
from gg.ortho.views import VIEW_NAMES, view_geometry, synthesize_views
from gg.types import GGError, Grasp6D, PixelGrasps, Params, PRNGKey

OK, NO_DEPTH, NO_PLANE, EMPTY_OBJECT, OUTSIDE_ROI, NO_GRASP = range(6)
STATUS_NAMES = ("ok", "no valid depth (all NaN, inf or <= 0)", "no table plane found",
                "no object points above the table", "object outside the ROI",
                "no grasp on the object that passes the table check")
VIEWS = ("entropy", "mass") + VIEW_NAMES
COLLISIONS = ("jaws", "endpoints")  # OrthoSettings.collision


@dataclasses.dataclass(frozen=True)
class OrthoSettings:
    """Constants of the pipeline (hashable: they are static under jit).

    size: synthetic image side, pixels (300: GG-CNN's input).
    plane_threshold: RANSAC inlier distance, metres (thesis 0.02).
    n_hypotheses, n_eval: RANSAC hypotheses and the sample they are scored on.
    min_plane_inliers, min_plane_fraction: fewer inliers (count, fraction of the valid points) ->
        status NO_PLANE.
    roi: (xmin, xmax, ymin, ymax, zmin, zmax) metres, plane frame (`gg.ortho.segment`).
    table_threshold: points at most this high above the plane are table, metres (thesis 1 mm).
    min_object_points: fewer object points -> EMPTY_OBJECT / OUTSIDE_ROI.
    radius: dilation radius, pixels (thesis 3). sigma: image smoothing σ, pixels (thesis 2).
    soft_temperature: None for the hard z-buffer; τ in metres for the differentiable one.
    table_background: fill the top view's background with the table height (default) instead
        of the lowest object point (the thesis's fill, `False`). With the thesis's fill a
        flat-topped object seen from above gives a constant top image and no grasp at all;
        the table-height fill is the height map a top-down network was trained on. See
        `gg.ortho.views.synthesize_views`.
    jaws: gripper jaw geometry for the table collision check.
    collision: the table collision check every view's candidates must pass (`COLLISIONS`):
        "endpoints" (default): the thesis's test, the grasp's two end points stay `jaws.margin`
        above the table (`gg.ortho.grasp.endpoint_clearance`); "jaws": both jaw boxes clear the
        table by `jaws.margin` (`gg.ortho.grasp.jaw_clearance`), which also rejects front and
        side grasps whose jaws would reach into the table. The default was chosen by ablation
        (docs/results.md §2c).
    sigma_quality, sigma_angle, sigma_width, min_distance, threshold: network post-processing
        (`gg.nets.postprocess`; the defaults are PyTorch GG-CNN's, the thesis used σ_q = 5, no
        angle smoothing).
    tta: average the network's maps over the eight flips and quarter turns of each view
        (`gg.nets.tta`) before smoothing: eight network passes a view.
    """

    size: int = 300
    plane_threshold: float = 0.02
    n_hypotheses: int = 256
    n_eval: int = 4096
    min_plane_inliers: int = 500
    min_plane_fraction: float = 0.1
    roi: tuple[float, float, float, float, float, float] = DEFAULT_ROI
    table_threshold: float = 0.001
    min_object_points: int = 50
    radius: int = 3
    sigma: float = 2.0
    soft_temperature: float | None = None
    table_background: bool = True
    jaws: Jaws = Jaws()
    collision: str = "endpoints"
    sigma_quality: float = 2.0
    sigma_angle: float = 2.0
    sigma_width: float = 1.0
    min_distance: int = 20
    threshold: float = 0.2
    tta: bool = False


# Fields added to OrthoSettings after runs had stored their settings, each with its "off" value.
LATER_FIELDS = {"tta": False}


def settings_record(settings: OrthoSettings) -> dict:
    """`dataclasses.asdict(settings)` as a run stores it in its identity: a `LATER_FIELDS` field at
    its off value is left out, so that a run made before the field existed still matches."""
    d = dataclasses.asdict(settings)
    for name, off in LATER_FIELDS.items():
        if d[name] == off:
            del d[name]
    return d


class OrthoScene(NamedTuple):
    """The geometry of one scene up to the three synthetic views (no network).

    points_obj: (N, 3) metres, object frame. object_mask: (N,) bool.
    plane_normal: (3,) camera frame. plane_to_camera, object_to_plane: (4, 4) transforms.
    axes, centre, pixel_size: the views' `ViewGeometry` fields.
    images: (3, l, l) network inputs (metres, distance from each virtual camera plane).
    surface: (3, l, l) unsmoothed images. known: (3, l, l) bool, object pixels. near: (3,).
    entropy, mass: (3,).
    n_object: () int32. status: () int32, OK or the first failure before the grasp.
    """

    points_obj: jax.Array
    object_mask: jax.Array
    plane_normal: jax.Array
    plane_to_camera: jax.Array
    object_to_plane: jax.Array
    axes: jax.Array
    centre: jax.Array
    pixel_size: jax.Array
    images: jax.Array
    surface: jax.Array
    known: jax.Array
    near: jax.Array
    entropy: jax.Array
    mass: jax.Array
    n_object: jax.Array
    status: jax.Array


class OrthoResult(NamedTuple):
    """A 6-DoF grasp from the orthographic pipeline (one scene; a leading S axis when batched).

    grasp: `gg.types.Grasp6D`, world frame: position (3,) metres, the visible surface point the
        gripper centre line aims at; rotation (3, 3) (column 0 the closing axis, column 2 the
        approach); width () metres, the predicted opening (width_px × pixel_size).
    view: () int32, the chosen view (0 front, 1 side, 2 top; `VIEW_NAMES`).
    images: (3, l, l) float32 metres, the three synthetic depth images.
    scores: (3,) the selection criterion per view (entropy for "entropy" and forced views, mass
        for "mass"). entropy, mass: (3,) both scores.
    grasps: `PixelGrasps` with fields (k,), the pixel grasps of the chosen view.
    choice: () int32, the index into `grasps` of the grasp taken.
    clearance: (k,) metres, each candidate's height above the table by `OrthoSettings.collision`'s
      rule (the lowest jaw point, or the lower grasp end point).
    pixel_size: () metres per pixel of the synthetic images.
    plane_normal: (3,) world frame, the table normal (up).
    object_to_world: (4, 4) the object frame (origin on the table under the object centroid).
    n_object: () int32, number of object points.
    status: () int32, OK (0) or the failure (`STATUS_NAMES`).
    """

    grasp: Grasp6D
    view: jax.Array
    images: jax.Array
    scores: jax.Array
    entropy: jax.Array
    mass: jax.Array
    grasps: PixelGrasps
    choice: jax.Array
    clearance: jax.Array
    pixel_size: jax.Array
    plane_normal: jax.Array
    object_to_world: jax.Array
    n_object: jax.Array
    status: jax.Array


def ortho_scene(depth_m: jax.Array, intrinsics: Any, key: PRNGKey, *, padding: int = 80,
                settings: OrthoSettings = OrthoSettings()) -> OrthoScene:
    """Point cloud, table, object frame and the three synthetic views of one scene (traceable).

    Args:
      depth_m: (H, W) float, z-depth in metres; NaN / inf / <= 0 are missing.
      intrinsics: pinhole fx, fy, cx, cy in pixels (`gg.geometry.Intrinsics` or equivalent).
      key: PRNG key for RANSAC.
      padding: synthetic image padding d, pixels (Eq. 4.4; thesis evaluation 80).
      settings: OrthoSettings.

    Returns:
      OrthoScene.
    """
    s = settings
    points, valid = depth_to_points(depth_m, intrinsics)
    n_valid = jnp.sum(valid)
    plane = fit_plane(key, points, valid, threshold=s.plane_threshold, n_hypotheses=s.n_hypotheses,
                      n_eval=s.n_eval, min_inliers=s.min_plane_inliers, min_fraction=s.min_plane_fraction)
    t_pc = plane_to_camera(plane)
    points_plane = to_frame(t_pc, points)
    seg = segment_object(points_plane, valid, roi=s.roi, table_threshold=s.table_threshold)
    aim_plane = t_pc[:3, :3].T @ jnp.asarray(CAMERA_AIM, jnp.float32)
    t_op = object_to_plane(points_plane, seg.object_mask, aim_plane)
    points_obj = to_frame(t_op, points_plane)
    aim_obj = t_op[:3, :3].T @ aim_plane
    geom = view_geometry(points_obj, seg.object_mask, aim_obj, size=s.size, padding=padding)
    views = synthesize_views(points_obj, seg.object_mask, geom, size=s.size, radius=s.radius, sigma=s.sigma,
                             temperature=s.soft_temperature, table_background=s.table_background)
    few = seg.n_object < s.min_object_points
    status = jnp.select([n_valid == 0, ~plane.found, few & (seg.n_outside >= s.min_object_points), few],
                        [NO_DEPTH, NO_PLANE, OUTSIDE_ROI, EMPTY_OBJECT], OK).astype(jnp.int32)
    return OrthoScene(points_obj, seg.object_mask, plane.normal, t_pc, t_op, geom.axes, geom.centre,
                      geom.pixel_size, views.depth, views.surface, views.known, views.near, views.entropy,
                      views.mass,
                      seg.n_object, status)


def select_view(entropy: jax.Array, mass: jax.Array, view: str) -> tuple[jax.Array, jax.Array]:
    """Chosen view index () int32 and the criterion's scores (3,).

    "entropy" / "mass": the view with the highest score (§4.3.3; the original code's selection
    ignored its scores, docs/original_code.md §9.2.2); "front" / "side" / "top": forced.
    """
    if view == "mass":
        return jnp.argmax(mass).astype(jnp.int32), mass
    if view == "entropy":
        return jnp.argmax(entropy).astype(jnp.int32), entropy
    return jnp.asarray(VIEW_NAMES.index(view), jnp.int32), entropy


def view_grasps(arch: Arch, params: Params, image: jax.Array, *, k: int, settings: OrthoSettings) -> PixelGrasps:
    """Top-k pixel grasps of one synthetic image (l, l) through a gg network.

    The synthetic image has no holes, so the original preprocessing reduces to
    clip(d - mean(d), -1, 1); then `gg.nets.postprocess` network, smoothing and peaks.
    """
    s = settings
    x = jnp.clip(image - jnp.mean(image), -1.0, 1.0)
    raw = network_forward(arch, params, x[None, :, :, None], tta=s.tta)
    maps = smooth_maps(jax.tree.map(lambda a: a[0], raw), sigma_quality=s.sigma_quality,
                       sigma_angle=s.sigma_angle, sigma_width=s.sigma_width)
    return grasps_from_maps(maps, k=k, min_distance=s.min_distance, threshold=s.threshold)


def grasp_6dof(arch: Arch, params: Params, depth_m: jax.Array, intrinsics: Any, extrinsics: jax.Array,
               key: PRNGKey, *, view: str = "entropy", k: int = 5, padding: int = 80,
               settings: OrthoSettings = OrthoSettings()) -> OrthoResult:
    """The whole pipeline for one scene, traceable (jit / vmap it; `predict_grasp_6dof` does).

    Args:
      arch, params: any gg network whose output maps have the input's size, or an ensemble of
        such networks (`gg.nets.ensemble`).
      depth_m: (H, W) float, z-depth in metres, OpenCV camera.
      intrinsics: fx, fy, cx, cy in pixels.
      extrinsics: (4, 4) camera-to-world transform.
      key: PRNG key (RANSAC).
      view: "entropy" | "mass" | "front" | "side" | "top" (static).
      k: peaks tried, best first; the first centred on the object that passes the table check is
        taken (static).
      padding: synthetic image padding, pixels (static).
      settings: OrthoSettings (static).

    Returns:
      OrthoResult.
    """
    s = settings
    sc = ortho_scene(depth_m, intrinsics, key, padding=padding, settings=s)
    v, scores = select_view(sc.entropy, sc.mass, view)
    return _assemble(sc, v, scores, _view_candidates(arch, params, sc, v, k, s), extrinsics, s)


def grasp_6dof_views(arch: Arch, params: Params, depth_m: jax.Array, intrinsics: Any, extrinsics: jax.Array,
                     key: PRNGKey, *, k: int = 5, padding: int = 80,
                     settings: OrthoSettings = OrthoSettings()) -> OrthoResult:
    """Every canonical view forced in turn, on one shared scene geometry (traceable).

    Element i of the result is the pipeline with `view=VIEW_NAMES[i]` forced (the same key gives
    the same table, object frame and synthetic images, so it equals `grasp_6dof(...,
    view=VIEW_NAMES[i])` to float tolerance): what a view-selection study needs, at the cost of
    one scene geometry and three network runs.

    Args: as `grasp_6dof` (no `view`).

    Returns:
      OrthoResult whose fields all have a leading (3,) view axis (front, side, top); `scores`
      holds the quality of each view's grasp taken, -inf where the view has no usable grasp.
    """
    s = settings
    sc = ortho_scene(depth_m, intrinsics, key, padding=padding, settings=s)
    views = jnp.arange(3, dtype=jnp.int32)
    every = jax.vmap(lambda v: _view_candidates(arch, params, sc, v, k, s))(views)
    quality, usable = _taken_quality(every)
    scores = jnp.where(usable & (sc.status == OK), quality, -jnp.inf)
    return jax.vmap(lambda v, c: _assemble(sc, v, scores, c, extrinsics, s))(views, every)


def select_view_by_quality(quality: jax.Array, usable: jax.Array, entropy: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The view whose grasp the network rates highest among those that pass the checks.

    Applied to `grasp_6dof_views`' output (its `scores`, `status == OK` as `usable`) by
    experiments/view_select.py; not a `view=` option of the pipeline, because on the test split it
    did worse than always taking the top view (results/view_select).

    Args:
      quality: (3,) the smoothed quality of the grasp each view would execute (its first peak
        that is on the object and passes the table check).
      usable: (3,) bool, the view has such a grasp.
      entropy: (3,) the views' entropy scores, the fallback when no view is usable.

    Returns:
      (view () int32, scores (3,)): scores are `quality` with -inf where not usable; the view is
      their argmax, exact ties going to the top view, then front, then side (the top view is the
      network's training view); the entropy view when no view is usable (the scene then has
      status NO_GRASP whichever view is named).
    """
    scores = jnp.where(usable, quality, -jnp.inf)
    order = jnp.asarray([2, 0, 1], jnp.int32)  # tie-break preference: top, front, side
    best = order[jnp.argmax(scores[order])]
    return jnp.where(jnp.any(usable), best, jnp.argmax(entropy)).astype(jnp.int32), scores


class _Candidates(NamedTuple):
    grasps: PixelGrasps
    position: jax.Array
    rotation: jax.Array
    width_m: jax.Array
    clearance: jax.Array
    ok: jax.Array
    choice: jax.Array


def _view_candidates(arch, params, sc: OrthoScene, v, k: int, s: OrthoSettings) -> _Candidates:
    g = view_grasps(arch, params, sc.images[v], k=k, settings=s)
    axes = sc.axes[v]

    def candidate(row, col, angle, width_px):
        p = pixel_to_object(row, col, axes, sc.centre, sc.pixel_size, sc.surface[v], sc.near[v], s.size)
        r = grasp_rotation(angle, axes)
        w = width_px * sc.pixel_size
        clearance = jaw_clearance(p, r, w, s.jaws) if s.collision == "jaws" else endpoint_clearance(p, r, w)
        return p, r, w, clearance, sc.known[v, row, col]

    p, r, w, clearance, on_object = jax.vmap(candidate)(g.row, g.col, g.angle, g.width_px)
    # a centre on the fill has no surface to aim at; a jaw below the table collides
    ok = g.valid & on_object & (clearance >= s.jaws.margin)
    choice = jnp.argmax(ok).astype(jnp.int32)  # first True, 0 when none
    return _Candidates(g, p, r, w, clearance, ok, choice)


def _taken_quality(every: _Candidates) -> tuple[jax.Array, jax.Array]:
    """(quality (V,), usable (V,)) of the grasp each of V views would take."""
    q = jnp.take_along_axis(every.grasps.quality, every.choice[:, None], axis=1)[:, 0]
    return q, jnp.any(every.ok, axis=1)


def _assemble(sc: OrthoScene, v, scores, c: _Candidates, extrinsics, s: OrthoSettings) -> OrthoResult:
    t_ow = jnp.asarray(extrinsics, jnp.float32) @ sc.plane_to_camera @ sc.object_to_plane
    status = jnp.where((sc.status == OK) & ~jnp.any(c.ok), NO_GRASP, sc.status).astype(jnp.int32)
    normal_world = rotate_directions(jnp.asarray(extrinsics, jnp.float32), sc.plane_normal)
    grasp = Grasp6D(position=transform_points(t_ow, c.position[c.choice]),
                    rotation=t_ow[:3, :3] @ c.rotation[c.choice], width=c.width_m[c.choice])
    return OrthoResult(grasp=grasp, view=v,
                       images=sc.images, scores=scores, entropy=sc.entropy, mass=sc.mass, grasps=c.grasps,
                       choice=c.choice, clearance=c.clearance, pixel_size=sc.pixel_size,
                       plane_normal=normal_world, object_to_world=t_ow, n_object=sc.n_object, status=status)


_STATIC = ("arch", "view", "k", "padding", "settings")


@functools.partial(jax.jit, static_argnames=_STATIC)
def _grasp_6dof_jit(arch, params, depth_m, intrinsics, extrinsics, key, *, view, k, padding, settings):
    return grasp_6dof(arch, params, depth_m, intrinsics, extrinsics, key, view=view, k=k, padding=padding,
                      settings=settings)


def _over_scenes(one, depth_m, extrinsics, key):
    # one(depth, extrinsics, key) over the leading scene axis: on the CPU scene by scene (a lax.map:
    # a vmapped batch of scatters and point-cloud passes costs more per scene there than one scene
    # alone), elsewhere vmapped.
    return lax.platform_dependent(depth_m, extrinsics, key, cpu=lambda *a: lax.map(lambda t: one(*t), a),
                                  default=jax.vmap(one))


@functools.partial(jax.jit, static_argnames=("arch", "k", "padding", "settings"))
def _grasp_6dof_views_batch_jit(arch, params, depth_m, intrinsics, extrinsics, key, *, k, padding, settings):
    one = functools.partial(grasp_6dof_views, arch, params, k=k, padding=padding, settings=settings)
    return _over_scenes(lambda d, e, kk: one(d, intrinsics, e, kk), depth_m, extrinsics, key)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _grasp_6dof_batch_jit(arch, params, depth_m, intrinsics, extrinsics, key, *, view, k, padding, settings):
    one = functools.partial(grasp_6dof, arch, params, view=view, k=k, padding=padding, settings=settings)
    return _over_scenes(lambda d, e, kk: one(d, intrinsics, e, kk), depth_m, extrinsics, key)


def _as_intrinsics(intrinsics: Any, shape: tuple[int, ...] | None = None):
    """fx, fy, cx, cy as floats, checked (finite, fx, fy > 0 and, given the depth's `shape`, a real
    camera's focal lengths: `gg.checks.check_pinhole`)."""
    try:
        vals = tuple(float(getattr(intrinsics, f)) for f in ("fx", "fy", "cx", "cy"))
    except (AttributeError, TypeError, ValueError):
        raise GGError("intrinsics must have float fields fx, fy, cx, cy (pixels), e.g. gg.geometry.Intrinsics; "
                      f"got {type(intrinsics).__name__}") from None
    if not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise GGError(f"intrinsics need finite fx, fy > 0 (pixels), got fx={vals[0]}, fy={vals[1]}")
    if shape is not None:
        check_pinhole(vals[0], vals[1], shape)
    return type(intrinsics)(*vals) if hasattr(intrinsics, "_fields") else _Pinhole(*vals)


class _Pinhole(NamedTuple):
    fx: float
    fy: float
    cx: float
    cy: float


def _check_extrinsics(extrinsics, batch: int | None) -> np.ndarray:
    try:
        e = np.asarray(extrinsics, np.float64)
    except (ValueError, TypeError):
        raise GGError(f"extrinsics must be a numeric (4, 4) camera-to-world array, got {type(extrinsics).__name__} "
                      "that numpy cannot convert to float") from None
    want = (4, 4) if batch is None else (batch, 4, 4)
    if e.shape != want:
        raise GGError(f"extrinsics must be a camera-to-world transform of shape {want}, got {e.shape}")
    if not np.all(np.isfinite(e)):
        raise GGError("extrinsics contain NaN or inf")
    r = e[..., :3, :3]
    if np.abs(r @ np.swapaxes(r, -1, -2) - np.eye(3)).max() > 1e-4 or np.any(np.linalg.det(r) < 0):
        raise GGError("extrinsics' rotation part is not a proper rotation (orthonormal, det +1)")
    return e.astype(np.float32)


def _check_roi(roi) -> None:
    if not isinstance(roi, tuple) or len(roi) != 6:
        raise GGError(f"settings.roi must be a tuple (xmin, xmax, ymin, ymax, zmin, zmax) in metres, got {roi!r}")
    v = [as_float("settings.roi entry", x) for x in roi]
    if not (v[0] < v[1] and v[2] < v[3] and v[4] < v[5]):
        raise GGError(f"settings.roi needs xmin < xmax, ymin < ymax, zmin < zmax (metres), got {roi}")


def check_settings(settings) -> None:
    """Raise GGError naming the first field of an OrthoSettings that is out of range.

    Counts are integers (size in [8, 4096]); distances, thresholds and σ are finite (σ in
    [0, gg.nets.postprocess.MAX_SIGMA_PX]); the ROI is ordered; jaws are a `Jaws` of finite
    metres; soft_temperature is None or > 0.
    """
    if not isinstance(settings, OrthoSettings):
        raise GGError(f"settings must be an OrthoSettings, got {type(settings).__name__}")
    s = settings
    as_int("settings.size", s.size, lo=8, hi=MAX_SIDE_PX)
    for name, lo, hi in (("n_hypotheses", 1, 1 << 16), ("n_eval", 1, 1 << 22), ("min_plane_inliers", 0, None),
                         ("min_object_points", 0, None), ("radius", 0, s.size // 4),
                         ("min_distance", 0, s.size)):
        as_int(f"settings.{name}", getattr(s, name), lo=lo, hi=hi)
    for name, lo, hi in (("plane_threshold", 1e-9, None), ("min_plane_fraction", 0.0, 1.0),
                         ("table_threshold", 0.0, None), ("sigma", 0.0, MAX_SIGMA_PX),
                         ("sigma_quality", 0.0, MAX_SIGMA_PX), ("sigma_angle", 0.0, MAX_SIGMA_PX),
                         ("sigma_width", 0.0, MAX_SIGMA_PX), ("threshold", None, None)):
        as_float(f"settings.{name}", getattr(s, name), lo=lo, hi=hi)
    if s.soft_temperature is not None:
        as_float("settings.soft_temperature", s.soft_temperature, lo=1e-9)
    if not isinstance(s.table_background, bool):
        raise GGError(f"settings.table_background must be True or False, got {s.table_background!r}")
    if s.collision not in COLLISIONS:
        raise GGError(f"settings.collision must be one of {', '.join(COLLISIONS)}, got {s.collision!r}")
    if not isinstance(s.jaws, Jaws):
        raise GGError(f"settings.jaws must be a gg.ortho.grasp.Jaws, got {type(s.jaws).__name__}")
    for name in Jaws._fields:
        as_float(f"settings.jaws.{name}", getattr(s.jaws, name))
    _check_roi(s.roi)


def check_padding(padding, settings: OrthoSettings) -> int:
    """`padding` as an int in [settings.radius, (settings.size - 2) // 2] pixels, else a GGError."""
    lo, hi = settings.radius, (settings.size - 2) // 2
    padding = as_int("padding", padding)
    if not lo <= padding <= hi:
        raise GGError(f"padding must be in [{lo}, {hi}] pixels (at least the dilation radius) for "
                      f"{settings.size}-pixel views, got {padding}")
    return padding


def _check_common(arch, params, depth_m, view, k, padding, settings, batched: bool) -> tuple:
    """Validate everything but the camera; return (depth, k, padding) with k and padding as ints."""
    check_arch(arch)
    if not isinstance(view, str) or view not in VIEWS:
        raise GGError(f"view must be one of {', '.join(VIEWS)}; got {view!r}")
    check_settings(settings)
    k = as_int("k", k, lo=1, hi=MAX_K)
    padding = check_padding(padding, settings)
    d = as_array("depth", depth_m)
    check_float_dtype("depth", d)
    want = 3 if batched else 2
    if d.ndim != want or 0 in d.shape:
        raise GGError(f"depth must be {'(S, H, W)' if batched else '(H, W)'} metres, got shape {tuple(d.shape)}")
    check_image_size(tuple(d.shape))
    _check_network(arch, params, settings.size)
    return d, k, padding


@functools.lru_cache(maxsize=64)
def _out_size(arch: Arch, size: int) -> tuple[int, ...]:
    p = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    x = jax.ShapeDtypeStruct((1, size, size, 1), jnp.float32)
    return tuple(jax.eval_shape(lambda p, x: apply(arch, p, x), p, x).quality.shape[1:])


def _check_network(arch: Arch, params: Params, size: int) -> None:
    if not isinstance(params, dict) or "layers" not in params or "head" not in params:
        raise GGError(f"params must be a gg param pytree {{'layers': [...], 'head': {{...}}}}, got "
                      f"{type(params).__name__}")
    check_network(arch, params)
    if _out_size(arch, size) != (size, size):
        raise GGError(f"{arch.name or 'this arch'} maps a {size}x{size} view to {_out_size(arch, size)}; the "
                      "orthographic pipeline needs maps of the input's size")


def check_status(result: OrthoResult) -> OrthoResult:
    """Raise GGError naming the status of a single-scene result unless it is OK; return it otherwise."""
    code = int(result.status)
    if code != OK:
        raise GGError(f"orthographic pipeline failed: {STATUS_NAMES[code]} (status {code})")
    return result


def predict_grasp_6dof(arch: Arch, params: Params, depth_m, intrinsics: Any, extrinsics, key: PRNGKey, *,
                       view: str = "entropy", k: int = 5, padding: int = 80,
                       settings: OrthoSettings = OrthoSettings(), raw_status: bool = False,
                       check_depth: bool = True) -> OrthoResult:
    """6-DoF grasp from one off-nadir depth image with any top-down gg network (thesis §4.3; jitted once).

    Args:
      arch: the network architecture (static).
      params: its params, or an ensemble's (`gg.nets.ensemble.stack`).
      depth_m: (H, W) float, z-depth in metres (OpenCV camera: x right, y down, z forward).
        NaN, inf and values <= 0 are missing pixels.
      intrinsics: fx, fy, cx, cy in pixels (`gg.geometry.Intrinsics`).
      extrinsics: (4, 4) camera-to-world transform (p_world = R p_cam + t).
      key: PRNG key for RANSAC; the same key gives the same result.
      view: "entropy" (default, Eq. 4.5) or "mass" selection, or "front" / "side" / "top" forced.
      k: peaks tried in order of quality; the first that passes the table check (`OrthoSettings.collision`) is taken.
      padding: synthetic image padding, pixels (thesis evaluation: 80).
      settings: OrthoSettings (thresholds, ROI, jaws, post-processing).
      raw_status: return failed results with their status instead of raising.
      check_depth: refuse a depth image whose median valid depth is above 20 m or below 0.05 m
        (wrong units; `gg.checks`); False skips this test.

    Returns:
      OrthoResult.

    Raises:
      GGError: bad input (shapes, dtype, size caps, intrinsics, extrinsics, key, view name, k,
        padding, params that do not fit or hold NaN / inf, implausible depth units) or, unless
        `raw_status`, a failed scene; the message names the status.
    """
    d, k, padding = _check_common(arch, params, depth_m, view, k, padding, settings, batched=False)
    e = _check_extrinsics(extrinsics, None)
    cam, key = _as_intrinsics(intrinsics, d.shape), check_key(key)
    d = jnp.asarray(d, jnp.float32)
    check_values(params, d, batched=False, check_depth=bool(check_depth))
    res = _grasp_6dof_jit(arch, params, d, cam, jnp.asarray(e), key, view=view, k=k, padding=padding,
                          settings=settings)
    return res if raw_status else check_status(res)


def predict_grasp_6dof_batch(arch: Arch, params: Params, depth_m, intrinsics: Any, extrinsics, key: PRNGKey, *,
                             view: str = "entropy", k: int = 5, padding: int = 80,
                             settings: OrthoSettings = OrthoSettings(), check_depth: bool = True) -> OrthoResult:
    """`predict_grasp_6dof` over S scenes of one camera model (vmapped, jitted once).

    Args:
      depth_m: (S, H, W) float metres.
      intrinsics: shared by all scenes.
      extrinsics: (S, 4, 4) camera-to-world transforms.
      key: one PRNG key, split into one per scene.
      check_depth: as `predict_grasp_6dof`, per scene (scenes without valid depth keep status
        NO_DEPTH).
      Others: as `predict_grasp_6dof`.

    Returns:
      OrthoResult with a leading S axis; failed scenes keep their status (never dropped or raised:
      the original silently excluded failing scenes from its accuracy, docs/original_code.md §9.2.5).

    Raises:
      GGError: bad input, as `predict_grasp_6dof`.
    """
    d, k, padding = _check_common(arch, params, depth_m, view, k, padding, settings, batched=True)
    e = _check_extrinsics(extrinsics, d.shape[0])
    cam, keys = _as_intrinsics(intrinsics, d.shape), jax.random.split(check_key(key), d.shape[0])
    d = jnp.asarray(d, jnp.float32)
    check_values(params, d, batched=True, check_depth=bool(check_depth))
    return _grasp_6dof_batch_jit(arch, params, d, cam, jnp.asarray(e), keys, view=view, k=k, padding=padding,
                                 settings=settings)


def predict_grasp_6dof_views_batch(arch: Arch, params: Params, depth_m, intrinsics: Any, extrinsics, key: PRNGKey, *,
                                   k: int = 5, padding: int = 80, settings: OrthoSettings = OrthoSettings(),
                                   check_depth: bool = True) -> OrthoResult:
    """`grasp_6dof_views` over S scenes: every view forced, per scene (vmapped, jitted once).

    Args: as `predict_grasp_6dof_batch` (no `view`); the key is split into one per scene the
      same way, so element [:, i] is `predict_grasp_6dof_batch(..., view=VIEW_NAMES[i])` to
      float tolerance.

    Returns:
      OrthoResult with leading (S, 3) axes (scene, view); `scores` [s, i] is the quality of view
      i's grasp taken, -inf where it has none. Failed scenes keep their status.

    Raises:
      GGError: bad input, as `predict_grasp_6dof`.
    """
    d, k, padding = _check_common(arch, params, depth_m, "top", k, padding, settings, batched=True)
    e = _check_extrinsics(extrinsics, d.shape[0])
    cam, keys = _as_intrinsics(intrinsics, d.shape), jax.random.split(check_key(key), d.shape[0])
    d = jnp.asarray(d, jnp.float32)
    check_values(params, d, batched=True, check_depth=bool(check_depth))
    return _grasp_6dof_views_batch_jit(arch, params, d, cam, jnp.asarray(e), keys, k=k, padding=padding,
                                       settings=settings)
