"""One place for depth -> world grasp -> first usable grasp or a reason -> simulated verdict.

- `planar_grasps`: a planar network's top-k peaks on depth images, executed top-down (approach
  = world -z) or straight-in (approach = the optical axis) into world-frame 6-DoF grasps. The
  pipeline's grasp of an image is its best peak whose pose is finite and (unless the caller turns
  the check off) whose gripper clears the table; an image where none does has no grasp, and its
  reason says why (`REASON_NO_PEAK`, `REASON_NONFINITE`, `REASON_TABLE`, `REASON_LOW`). `scene_grasps` gives
  that choice as one `SceneGrasps` per image.
- `ortho_grasps`: the orthographic 6-DoF pipeline (`gg.ortho.predict_grasp_6dof_batch`) on
  depth images, one `SceneGrasps` per image; a scene whose status is not OK (or whose pose is not
  finite) has no grasp, with the status name as its reason. `ortho_to_grasp` is its adapter from
  `gg.ortho.OrthoResult` to `gg.types.Grasp6D`.
- `ortho_analytic_grasps`: the non-learned baseline off nadir: the orthographic pipeline's
  geometry up to its top view, then the antipodal sampler's candidates on that height map, picked
  by the analytic score (`gg.sim.baselines`), with the pipeline's table check.
- `scored_candidates`: the data engine's antipodal candidates (`gg.sim.baselines`), ranked by a
  planar network's smoothed quality at their centres (`candidate_quality`), optionally plus a
  weight times their analytic score (`ranking_scores`): the sampler proposes, the network picks.
- `with_fallback`: one pipeline's grasp per image, and another's where the first has none (e.g.
  the network's, and the analytic baseline's where the network finds no grasp).
- `sim_success`: runs the found grasps as trials and returns namespaced metrics. **A scene
  without a grasp counts as a failure** (stage `no_grasp`): it is never dropped, never simulated.

A pipeline's grasp is one the gripper can execute: its opening is clipped to
[0, gripper.max_opening] (the planar width head is linear and can go below 0; a wider prediction
is executed fully open, which is what the trial's finger cap did with it), and `run_trials`
refuses widths outside that range.

Frames and units: depth is camera z-depth in metres; poses are (4, 4) camera-to-world
transforms (OpenCV camera frame); grasps are `gg.types.Grasp6D` in the world frame, metres.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.checks import as_float
from gg.sim.camera import Camera, intrinsics
from gg.sim.executors import execute_pixels, grasp_from_pose, usable
from gg.sim.gripper import DEFAULT_GRIPPER, GripperSpec
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D, PixelGrasps

__all__ = ["PlanarResult", "SceneGrasps", "planar_grasps", "scene_grasps", "ortho_grasps", "ortho_to_grasp", "jaws_of",
           "execute_pixels", "usable", "first_usable", "choose", "with_fallback", "candidate_quality",
           "scored_candidates", "ranking_scores", "ortho_analytic_grasps", "sim_success", "NO_GRASP", "REASON_NO_PEAK",
           "REASON_TABLE", "REASON_NONFINITE", "REASON_NO_CANDIDATE", "REASON_LOW"]

NO_GRASP = "no_grasp"
REASON_NO_PEAK = "no peak above the quality threshold"
REASON_TABLE = "every peak's gripper hits the table"
REASON_NONFINITE = "non-finite grasp"
REASON_LOW = "every peak lies below min_height_m (on the bare table)"
REASON_NO_CANDIDATE = "no antipodal candidate on the top view that clears the table"


class PlanarResult(NamedTuple):
    """Planar pipeline output for S images and k peaks.

    pixels: `gg.types.PixelGrasps` with (S, k) fields (image frame).
    grasp: `gg.types.Grasp6D` with position (S, k, 3) m, rotation (S, k, 3, 3), width (S, k) m, world.
    found: (S, k) bool, usable slots: a peak above the threshold, a finite pose, and a gripper
      that clears the table (`gg.sim.executors.hits_table`).
    choice: (S,) int, the first usable slot (peaks are in quality order), -1 where none is.
    reason: (S,) str, why an image has no usable slot ("" where it has one).
    """

    pixels: PixelGrasps
    grasp: Grasp6D
    found: np.ndarray
    choice: np.ndarray
    reason: np.ndarray


class SceneGrasps(NamedTuple):
    """One grasp, or none, per scene: what a pipeline hands to `sim_success`.

    grasp: `gg.types.Grasp6D` with position (S, 3) m, rotation (S, 3, 3), width (S,) m, world frame;
      where `found` is False it is a placeholder that is never simulated.
    found: (S,) bool, the scene has a grasp.
    reason: (S,) str, why a scene has none ("" where it has one).
    view: (S,) int, the orthographic view taken (`gg.ortho.VIEW_NAMES`), -1 for planar pipelines.
    """

    grasp: Grasp6D
    found: np.ndarray
    reason: np.ndarray
    view: np.ndarray


def first_usable(found) -> np.ndarray:
    """(S,) index of the first True slot of (S, k) `found`, -1 where there is none."""
    found = np.asarray(found, bool)
    return np.where(found.any(1), np.argmax(found, 1), -1)


def choose(result: PlanarResult) -> tuple[Grasp6D, np.ndarray, np.ndarray]:
    """The pipeline's grasp of each image: (Grasp6D with (S,) fields, found (S,), quality (S,))."""
    s = np.arange(len(result.choice))
    j = np.maximum(result.choice, 0)
    grasp = Grasp6D(*(np.asarray(x)[s, j] for x in result.grasp))
    found = result.choice >= 0
    return grasp, found, np.where(found, np.asarray(result.pixels.quality)[s, j], 0.0)


def with_fallback(primary, found, fallback, fallback_found):
    """(grasps, found (S,), used (S,)): `primary`'s entry of each image, `fallback`'s where `found` is False.

    primary, fallback: pytrees of arrays with a leading (S,) axis and equal shapes (e.g. `Grasp6D` with
    (S,) fields, or per-image verdicts). found, fallback_found: (S,) bool, the images each has an entry
    for. used: (S,) bool, the images that take the fallback's entry (primary has none, fallback has one).
    A scene neither has stays without a grasp: found is their union.
    """
    found = np.asarray(found, bool)
    fallback_found = np.asarray(fallback_found, bool)
    if found.ndim != 1 or fallback_found.shape != found.shape:
        raise GGError(f"with_fallback needs found and fallback_found of one shape (S,), got {found.shape} and "
                      f"{fallback_found.shape}")
    used = ~found & fallback_found

    def pick(a, b):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.shape[:1] != found.shape:
            raise GGError(f"with_fallback needs entries of equal shape (S, ...) with S = {len(found)}, got "
                          f"{a.shape} and {b.shape}")
        return np.where(used.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)

    return jax.tree.map(pick, primary, fallback), found | fallback_found, used


def _scale_groups(arch, shape, scale) -> list[tuple[np.ndarray, float | None]]:
    """[(image indices, their scale)]: one group for None or a float; for (S,) factors, one per
    resampled size (`gg.nets.scale.resample_size`: equal sizes give equal exact factors)."""
    from gg.nets.scale import resample_size, stride_multiple  # pylint: disable=import-outside-toplevel

    s, h, w = shape
    if scale is None or np.ndim(scale) == 0:
        return [(np.arange(s), scale)]
    scale = np.asarray(scale, np.float64)
    if scale.shape != (s,):
        raise GGError(f"scale must be None, a float or one factor per image ({s},), got shape {scale.shape}")
    m = stride_multiple(arch)
    sizes = [resample_size(h, w, float(f), m) if np.isfinite(f) and f > 0 else (-1, -1) for f in scale]
    groups: dict[tuple[int, int], list[int]] = {}
    for i, size in enumerate(sizes):
        groups.setdefault(size, []).append(i)
    return [(np.asarray(idx), float(scale[idx[0]])) for _, idx in sorted(groups.items())]


def planar_grasps(arch, params, depth_m, poses, camera: Camera, *, k: int = 1, mode: str = "top_down",
                  batch: int = 64, check_table: bool = True, gripper: GripperSpec = DEFAULT_GRIPPER,
                  scale: float | np.ndarray | None = None, min_height_m: float | None = None,
                  **predict_kw) -> PlanarResult:
    """Top-k planar grasps of a network on S images, as world-frame grasps.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (S, H, W) float32 z-depth, metres (holes filled by `predict_grasp`).
      poses: (S, 4, 4) camera-to-world transforms of the images.
      camera: the camera's intrinsics (`Camera`; its placement is not used).
      k: peaks per image. mode: "top_down" or "straight_in".
      batch: images per `predict_grasp` call (bounds memory; one compile per size: the last
        batch is padded with copies of its last image).
      check_table: a usable slot's gripper must clear the table (`usable`); False keeps every
        finite peak above the threshold, as the thesis's own evaluation effectively did.
      gripper: the gripper that executes the grasps (its maximum opening and, for the table
        check, its boxes).
      scale: None, or run the network on the images resampled by this factor
        (`gg.nets.scale.predict_grasp_scaled`; e.g. `scale_for_distance(distance, reference)`):
        one float for every image, or (S,) factors, one an image (images whose resampled sizes
        agree run together); pixel grasps are returned in the input images' pixels either way.
      min_height_m: None, or a usable slot's grasp point must also lie at least this high above the
        table plane (world z = 0), metres: a peak on the bare table is not a grasp of an object (an
        oblique view shows the table to a planar network that saw it only from above).
      predict_kw: passed to `gg.nets.predict_grasp` (threshold, min_distance, sigmas...).

    Returns:
      `PlanarResult`; grasp widths are clipped to [0, gripper.max_opening] metres.
    """
    from gg.nets.postprocess import predict_grasp  # pylint: disable=import-outside-toplevel
    from gg.nets.scale import predict_grasp_scaled  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim != 3 or depth_m.shape[0] == 0:
        raise GGError(f"planar_grasps needs (S, H, W) depth with S >= 1, got shape {depth_m.shape}")
    if int(k) != k or k < 1 or int(batch) != batch or batch < 1:
        raise GGError(f"planar_grasps needs integers k >= 1 and batch >= 1, got k={k!r}, batch={batch!r}")
    parts, order = [], []
    for group, group_scale in _scale_groups(arch, depth_m.shape, scale):
        n = len(group)
        for start in range(0, n, batch):
            idx = group[start:start + batch]
            pad = np.concatenate([idx, np.full(min(batch, n) - len(idx), idx[-1])]) if n > batch else idx
            g = (predict_grasp(arch, params, depth_m[pad], k=k, **predict_kw) if group_scale is None else
                 predict_grasp_scaled(arch, params, depth_m[pad], scale=group_scale, k=k, **predict_kw))
            parts.append(PixelGrasps(*(np.asarray(x)[:len(idx)] for x in g)))
            order.append(idx)
    inverse = np.argsort(np.concatenate(order), kind="stable")
    pixels = PixelGrasps(*(np.concatenate([p[i] for p in parts])[inverse] for i in range(len(PixelGrasps._fields))))
    grasp = execute_pixels(depth_m, poses, pixels.row, pixels.col, pixels.angle, pixels.width_px, camera, mode=mode)
    pos, rot, width = (np.asarray(x) for x in grasp)
    grasp = Grasp6D(pos, rot, np.clip(width, 0.0, gripper.max_opening).astype(np.float32))
    valid = np.asarray(pixels.valid, bool)
    found = usable(grasp, valid, check_table=check_table, gripper=gripper)
    finite = usable(grasp, valid, check_table=False)
    high = np.ones_like(finite)
    if min_height_m is not None:
        high = finite & (pos[..., 2] >= as_float("min_height_m", min_height_m))
        found &= high
    choice = first_usable(found)
    reason = np.array(["" if c >= 0 else REASON_NO_PEAK if not v.any() else REASON_NONFINITE if not f.any()
                       else REASON_LOW if not h.any() else REASON_TABLE
                       for c, v, f, h in zip(choice, valid, finite, high)], dtype=object).astype(str)
    return PlanarResult(pixels=pixels, grasp=grasp, found=found, choice=choice, reason=reason)


def candidate_quality(arch, params, depth_m, cand, *, scale: float | np.ndarray | None = None, batch: int = 64,
                      **maps_kw) -> np.ndarray:
    """(S, n) a planar network's smoothed quality at the centres of candidate grasps.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (S, H, W) float32 z-depth, metres. cand: `gg.sim.dataset.Candidates` with (S, n)
        fields, pixels of depth_m.
      scale: as `planar_grasps` (None, a float, or (S,) factors): the network sees each image
        resampled by its factor, and a centre is looked up at its resampled pixel.
      batch: images per network call. maps_kw: passed to `predict_maps` (sigmas, tta...).

    Returns:
      float64 scores; -inf for empty slots and non-finite quality.
    """
    from gg.nets.postprocess import predict_maps  # pylint: disable=import-outside-toplevel
    from gg.nets.scale import predict_maps_scaled  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    rows, cols, valid = (np.asarray(x) for x in (cand.row, cand.col, cand.valid))
    if depth_m.ndim != 3 or rows.shape[:1] != depth_m.shape[:1] or rows.shape != valid.shape:
        raise GGError(f"candidate_quality needs (S, H, W) depth and (S, n) candidates, got {depth_m.shape} and "
                      f"{rows.shape}")
    scores = np.full(rows.shape, -np.inf)
    for group, group_scale in _scale_groups(arch, depth_m.shape, scale):
        for start in range(0, len(group), batch):
            idx = group[start:start + batch]
            if group_scale is None:
                maps, (s_row, s_col) = predict_maps(arch, params, depth_m[idx], **maps_kw), (1.0, 1.0)
            else:
                maps, (s_row, s_col) = predict_maps_scaled(arch, params, depth_m[idx], scale=group_scale, **maps_kw)
            q = np.asarray(maps.quality)
            for j, i in enumerate(idx):
                r = np.clip(np.rint((rows[i] + 0.5) * s_row - 0.5).astype(int), 0, q.shape[1] - 1)
                c = np.clip(np.rint((cols[i] + 0.5) * s_col - 0.5).astype(int), 0, q.shape[2] - 1)
                scores[i] = np.where(valid[i] & np.isfinite(q[j, r, c]), q[j, r, c], -np.inf)
    return scores


def scored_candidates(arch, params, depth_m, poses, camera: Camera, key: jax.Array, *, n: int = 64,
                      scale: float | np.ndarray | None = None, batch: int = 64, analytic_weight: float = 0.0,
                      **maps_kw) -> tuple[Grasp6D, np.ndarray, np.ndarray]:
    """The antipodal candidate of each image that a planar network scores best, top-down.

    The candidates are `gg.sim.baselines.sample_image_candidates(depth_m, poses, camera, key, n=n)`
    (the sampler that labelled the training data); a candidate's score is the network's smoothed
    quality at the pixel of its centre (`candidate_quality`), plus `analytic_weight` times its
    analytic score (`gg.sim.baselines.analytic_scores`; 0: the network alone; taken as 0 in an image
    with no object silhouette, where it is -inf), and the pick is
    `gg.sim.baselines.best_candidate` (usable candidates only). The quality head was trained to
    predict the success rate of candidates centred at a pixel, so this asks it the question it was
    trained on, among grasps the sampler already found antipodal.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (S, H, W) float32 z-depth, metres. poses: (S, 4, 4) camera-to-world.
      camera: the images' camera. key: the sampler's key (scene s uses fold_in(key, s)).
      n: candidates per image. scale: as `planar_grasps`. batch: images per network call.
      analytic_weight: the analytic score's weight (>= 0, finite).
      maps_kw: passed to `predict_maps` (sigmas, tta...).

    Returns:
      (Grasp6D with (S, 1) fields, world frame; found (S, 1) bool; score (S, 1), 0 where not found).
    """
    from gg.sim.baselines import analytic_scores, best_candidate, sample_image_candidates  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim != 3 or depth_m.shape[0] == 0:
        raise GGError(f"scored_candidates needs (S, H, W) depth with S >= 1, got shape {depth_m.shape}")
    weight = as_float("analytic_weight", analytic_weight, lo=0.0)
    cand = sample_image_candidates(depth_m, poses, camera, key, n=n)
    scores = candidate_quality(arch, params, depth_m, cand, scale=scale, batch=batch, **maps_kw)
    if weight:
        scores = ranking_scores(scores, analytic_scores(depth_m, poses, camera, cand), weight)
    return best_candidate(depth_m, poses, camera, cand, scores)


def ranking_scores(quality, analytic, weight: float) -> np.ndarray:
    """(S, n) quality + weight × analytic: the score `scored_candidates` ranks candidates by.

    quality: (S, n) the network's (`candidate_quality`; -inf for empty slots). analytic: (S, n)
    `gg.sim.baselines.analytic_scores`, taken as 0 where it is not finite (an image without an object
    silhouette is ranked by the network alone). weight: >= 0.
    """
    analytic = np.asarray(analytic, float)
    return np.asarray(quality, float) + weight * np.where(np.isfinite(analytic), analytic, 0.0)


def scene_grasps(result: PlanarResult) -> SceneGrasps:
    """The planar pipeline's one grasp per image (its first usable slot) as `SceneGrasps` (view -1)."""
    grasp, found, _ = choose(result)
    return SceneGrasps(grasp, found, np.asarray(result.reason), np.full(len(found), -1))


def ortho_to_grasp(result, *, gripper: GripperSpec = DEFAULT_GRIPPER) -> tuple[Grasp6D, np.ndarray, np.ndarray]:
    """`gg.ortho.OrthoResult` (one scene, or a leading (S,) axis) -> (Grasp6D, found, reason).

    A scene has a grasp when its status is OK and its position, rotation and width are finite.
    The pose is re-orthonormalised (`gg.sim.grasp_from_pose`, as `run_trials` checks it) and the
    opening clipped to [0, gripper.max_opening]; scenes without a grasp get a placeholder top-down pose at the
    origin, width 0.

    Args:
      result: reads `grasp` (a world-frame `Grasp6D` with (...)-leading fields) and `status`
        (...) int.

    Returns:
      `Grasp6D` with float32 (...)-leading fields, found (...) bool, reason (...) str: "" where
      found, else the status name (`gg.ortho.STATUS_NAMES`) or `REASON_NONFINITE`.
    """
    from gg.ortho import OK, STATUS_NAMES  # pylint: disable=import-outside-toplevel

    pos, rot, width = (np.asarray(x) for x in result.grasp)
    status = np.asarray(result.status).astype(int)
    finite = np.isfinite(pos).all(-1) & np.isfinite(rot).all((-2, -1)) & np.isfinite(width)
    found = (status == OK) & finite
    g = grasp_from_pose(np.where(found[..., None], pos, 0.0),
                        np.where(found[..., None], rot[..., 2], [0.0, 0.0, -1.0]),
                        np.where(found[..., None], rot[..., 0], [1.0, 0.0, 0.0]),
                        np.where(found, np.clip(width, 0.0, gripper.max_opening), 0.0))
    reason = np.array(["" if f else STATUS_NAMES[st] if st != OK else REASON_NONFINITE
                       for f, st in zip(found.reshape(-1), status.reshape(-1))], dtype=object)
    return (Grasp6D(*(np.asarray(x, np.float32) for x in g)), found, reason.astype(str).reshape(found.shape))


def jaws_of(gripper: GripperSpec = DEFAULT_GRIPPER):
    """The orthographic pipeline's table-collision jaws (`gg.ortho.Jaws`) of a simulated gripper."""
    from gg.ortho import Jaws  # pylint: disable=import-outside-toplevel

    return Jaws(finger_length=gripper.finger_length, finger_thickness=gripper.finger_thickness,
                finger_width=gripper.finger_width)


def ortho_grasps(arch, params, depth_m, poses, camera: Camera, key: jax.Array, *, k: int = 5,
                 view: str = "entropy", padding: int = 80, settings=None, batch: int = 8,
                 gripper: GripperSpec = DEFAULT_GRIPPER) -> SceneGrasps:
    """The orthographic 6-DoF pipeline on S images, one world-frame grasp (or a reason) per image.

    Args:
      arch, params: a GG-CNN-family network.
      depth_m: (S, H, W) float32 z-depth of `camera`, metres.
      poses: (S, 4, 4) camera-to-world transforms of the images.
      camera: the camera's intrinsics (`Camera`; its placement is not used).
      key: PRNG key; batch i (scenes i·batch ...) runs `predict_grasp_6dof_batch` with
        `fold_in(key, i)`, so the result depends on `batch`.
      k, view, padding, settings: as `gg.ortho.predict_grasp_6dof_batch` (settings None: the
        default `OrthoSettings` with `gripper`'s jaws for the table check).
      batch: scenes per `predict_grasp_6dof_batch` call (one compile: the last batch is padded
        with copies of its last scene).
      gripper: the gripper that executes the grasps (its maximum opening and, when `settings` is
        None, its jaw sizes).

    Returns:
      `SceneGrasps` (see `ortho_to_grasp` for when a scene has a grasp; `view` is the chosen view).
    """
    from gg.ortho import OrthoSettings, predict_grasp_6dof_batch  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    poses = np.asarray(poses, np.float32)
    if depth_m.ndim != 3 or depth_m.shape[0] == 0 or poses.shape != (depth_m.shape[0], 4, 4):
        raise GGError(f"ortho_grasps needs depth (S, H, W) with S >= 1 and poses (S, 4, 4), got "
                      f"{depth_m.shape} and {poses.shape}")
    if int(batch) != batch or batch < 1:
        raise GGError(f"ortho_grasps needs an integer batch >= 1, got {batch!r}")
    if settings is None:
        settings = OrthoSettings(jaws=jaws_of(gripper))
    n = depth_m.shape[0]
    size = min(int(batch), n)
    k_int = intrinsics(camera)
    parts = []
    for i, start in enumerate(range(0, n, size)):
        idx = np.minimum(np.arange(start, start + size), n - 1)
        r = predict_grasp_6dof_batch(arch, params, depth_m[idx], k_int, poses[idx], jax.random.fold_in(key, i),
                                     view=view, k=k, padding=padding, settings=settings)
        m = min(size, n - start)
        grasp, found, reason = ortho_to_grasp(jax.tree.map(lambda a, m=m: np.asarray(a)[:m], r), gripper=gripper)
        parts.append((grasp, found, reason, np.asarray(r.view)[:m].astype(int)))
    grasp = Grasp6D(*(np.concatenate([p[0][f] for p in parts]) for f in range(3)))
    return SceneGrasps(grasp, *(np.concatenate([p[i] for p in parts]) for i in (1, 2, 3)))


@functools.partial(jax.jit, static_argnames=("n", "padding", "settings", "max_steps", "max_width_m", "friction"))
def _ortho_top_candidates(depth, intr, extrinsics, keys, *, n, padding, settings, max_steps, max_width_m, friction):
    """Per scene (vmapped): the top view's height map, the sampler's n candidates on it, their
    world poses and whether each passes the pipeline's checks (`ortho_analytic_grasps`)."""
    from gg.geometry import transform_points  # pylint: disable=import-outside-toplevel
    from gg.ortho import OK, VIEW_NAMES, ortho_scene  # pylint: disable=import-outside-toplevel
    from gg.ortho.grasp import endpoint_clearance, grasp_rotation, jaw_clearance, pixel_to_object  # noqa
    from gg.sim.dataset import sample_candidates  # pylint: disable=import-outside-toplevel

    top, size, min_height = VIEW_NAMES.index("top"), settings.size, 0.005

    def one(d, ext, key):
        sc = ortho_scene(d, intr, key, padding=padding, settings=settings)
        axes, surface, near, known = sc.axes[top], sc.surface[top], sc.near[top], sc.known[top]
        to_obj = lambda r, c: pixel_to_object(r, c, axes, sc.centre, sc.pixel_size, surface, near, size)
        grid = jnp.arange(size)
        points = jax.vmap(lambda r: jax.vmap(lambda c: to_obj(r, c))(grid))(grid)  # (l, l, 3) object frame
        height = jnp.where(known, points[..., 2], 0.0)
        # orthographic: a pixel is pixel_size metres at any depth (w_m = w_px · depth / focal, focal 1)
        cand = sample_candidates(jax.random.fold_in(key, 1), height, jnp.full((size, size), sc.pixel_size),
                                 n=n, focal_px=1.0, max_width_m=max_width_m, max_steps=max_steps, friction=friction,
                                 min_height_m=min_height, margin_px=2.0, oversample=4)
        ri = jnp.clip(jnp.round(cand.row).astype(jnp.int32), 0, size - 1)
        ci = jnp.clip(jnp.round(cand.col).astype(jnp.int32), 0, size - 1)
        p = points[ri, ci]
        rot = jax.vmap(lambda a: grasp_rotation(a, axes))(cand.angle)
        w = cand.width_px * sc.pixel_size
        clearance = jaw_clearance(p, rot, w, settings.jaws) if settings.collision == "jaws" else \
            endpoint_clearance(p, rot, w)
        ok = cand.valid & known[ri, ci] & (clearance >= settings.jaws.margin) & (sc.status == OK)
        t_ow = jnp.asarray(ext, jnp.float32) @ sc.plane_to_camera @ sc.object_to_plane
        return dict(row=cand.row, col=cand.col, width_m=w, ok=ok, mask=known & (height > min_height),
                    position=transform_points(t_ow, p), rotation=t_ow[:3, :3] @ rot, status=sc.status)

    return jax.vmap(one)(depth, extrinsics, keys)


def ortho_analytic_grasps(depth_m, poses, camera: Camera, key: jax.Array, *, n: int = 64, padding: int = 125,
                          settings=None, batch: int = 8, gripper: GripperSpec = DEFAULT_GRIPPER) -> SceneGrasps:
    """The non-learned baseline off nadir, one world-frame grasp (or a reason) per image.

    The orthographic pipeline's geometry (`gg.ortho.ortho_scene`: table plane, object frame,
    synthetic views) up to its top view, which is an orthographic height map of the object above
    the table; on it, `gg.sim.dataset.sample_candidates` draws n antipodal candidates as on a nadir
    image (openings: pixels × the view's pixel size; the views' dilation, `OrthoSettings.radius`,
    widens them by up to that many pixels at each end, which leaves the jaws room), the pipeline's
    table check (`OrthoSettings.collision`) and its "centre on the object" rule drop some, and the
    analytic score (`gg.sim.baselines.silhouette_scores`) picks one. The grasp approaches along
    the top view's axis, as the orthographic pipeline's top-view grasps do.

    Args:
      depth_m: (S, H, W) float32 z-depth of `camera`, metres. poses: (S, 4, 4) camera-to-world.
      camera: the images' intrinsics (`Camera`; its placement is not used).
      key: scene s of batch b uses fold_in(key, b) split S ways, as `ortho_grasps` (RANSAC), and
        fold_in(that, 1) for the sampler.
      n: candidates per image. padding, settings: as `ortho_grasps` (settings None: the default
        `OrthoSettings` with `gripper`'s jaws). batch: scenes per jitted call.
      gripper: its maximum opening bounds the candidates; its pad friction sets the cone.

    Returns:
      `SceneGrasps` with view 2 (top) wherever a grasp is found.
    """
    from gg.ortho import OK, STATUS_NAMES, OrthoSettings, VIEW_NAMES  # pylint: disable=import-outside-toplevel
    from gg.ortho.pipeline import check_padding, check_settings  # pylint: disable=import-outside-toplevel
    from gg.sim.baselines import silhouette_scores  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    poses = np.asarray(poses, np.float32)
    if depth_m.ndim != 3 or depth_m.shape[0] == 0 or poses.shape != (depth_m.shape[0], 4, 4):
        raise GGError(f"ortho_analytic_grasps needs depth (S, H, W) with S >= 1 and poses (S, 4, 4), got "
                      f"{depth_m.shape} and {poses.shape}")
    if int(batch) != batch or batch < 1 or int(n) != n or n < 1:
        raise GGError(f"ortho_analytic_grasps needs integers n >= 1 and batch >= 1, got n={n!r}, batch={batch!r}")
    settings = OrthoSettings(jaws=jaws_of(gripper)) if settings is None else settings
    check_settings(settings)
    padding = check_padding(padding, settings)
    s_all, size = depth_m.shape[0], min(int(batch), depth_m.shape[0])
    k_int = intrinsics(camera)
    found, reason = np.zeros(s_all, bool), np.full(s_all, "", dtype=object)
    pos, rot, width = np.zeros((s_all, 3), np.float32), np.tile(np.eye(3, dtype=np.float32), (s_all, 1, 1)), \
        np.zeros(s_all, np.float32)
    for b, start in enumerate(range(0, s_all, size)):
        idx = np.minimum(np.arange(start, start + size), s_all - 1)
        keys = jax.random.split(jax.random.fold_in(key, b), size)
        out = jax.device_get(_ortho_top_candidates(
            depth_m[idx], k_int, poses[idx], keys, n=int(n), padding=padding, settings=settings,
            max_steps=settings.size - 2 * padding + 2, max_width_m=float(gripper.max_opening),
            friction=float(gripper.pad_friction)))
        for j in range(min(size, s_all - start)):
            i = start + j
            scores = silhouette_scores(out["mask"][j], out["row"][j], out["col"][j], out["width_m"][j], out["ok"][j],
                                       max_opening=gripper.max_opening)
            pick = int(np.argmax(scores))
            if int(out["status"][j]) != OK:
                reason[i] = STATUS_NAMES[int(out["status"][j])]
            elif not np.isfinite(scores[pick]):
                reason[i] = REASON_NO_CANDIDATE
            else:
                found[i] = True
                pos[i], rot[i], width[i] = out["position"][j][pick], out["rotation"][j][pick], out["width_m"][j][pick]
    grasp = Grasp6D(pos, rot, np.clip(width, 0.0, gripper.max_opening).astype(np.float32))
    found &= usable(grasp, found, check_table=False)
    return SceneGrasps(grasp, found, reason.astype(str), np.where(found, VIEW_NAMES.index("top"), -1))


def sim_success(scenes: Scenes, grasp: Grasp6D, found, key: jax.Array, *, backend: str = "c",
                run_trials_fn=None) -> dict:
    """Simulate grasp i in scene i where `found[i]`; a scene without a grasp is a failure.

    This is where the rule lives: the denominator is always S, and a scene with `found[i]` False
    is a failure of stage `NO_GRASP` that never reaches the simulator.

    Args:
      scenes: S scenes. grasp: `Grasp6D` with (S,)-leading fields, world frame.
      found: (S,) bool. key: trial key (one `run_trials_fn` call gets it). backend: `run_trials` backend.
      run_trials_fn: `fn(scenes, grasps, key, backend=...)` returning `.success` (T,) bool and
        `.stage` (T,) int (`gg.sim.STAGE_NAMES`), grasp i run in scene i; default
        `gg.sim.trials.run_trials` (a `functools.partial` sets its protocol or batch size).

    Returns:
      {"sim/trials": S, "sim/successes", "sim/success", "sim/wilson95": [lo, hi],
       "sim/stage/<stage>": counts incl. "sim/stage/no_grasp"}, plus "success" (S,) bool and
      "stage" (S,) names under the keys "per_scene/success" and "per_scene/stage".
    """
    from gg.sim.trials import STAGE_NAMES, run_trials  # pylint: disable=import-outside-toplevel
    from gg.stats import wilson_interval  # pylint: disable=import-outside-toplevel

    run_trials_fn = run_trials_fn or run_trials
    found = np.asarray(found, bool).reshape(-1)
    n = len(scenes)
    if found.shape != (n,):
        raise GGError(f"found must be ({n},) for {n} scenes, got {found.shape}")
    success = np.zeros(n, bool)
    stage = np.array([NO_GRASP] * n, dtype=object)
    sel = np.flatnonzero(found)
    if len(sel):
        sub = Grasp6D(*(np.asarray(x)[sel] for x in grasp))
        res = run_trials_fn(scenes.take(sel), sub, key, backend=backend)
        ok, st = np.asarray(res.success, bool).reshape(-1), np.asarray(res.stage).reshape(-1)
        if ok.shape != sel.shape or st.shape != sel.shape:
            raise GGError(f"run_trials_fn returned {ok.shape[0]} verdicts and {st.shape[0]} stages "
                          f"for {len(sel)} trials")
        success[sel] = ok
        stage[sel] = [STAGE_NAMES[int(i)] for i in st]
    ok = int(success.sum())
    lo, hi = wilson_interval(ok, n) if n else (0.0, 0.0)
    out = {"sim/trials": n, "sim/successes": ok, "sim/success": ok / n if n else 0.0, "sim/wilson95": [lo, hi]}
    for name in (*STAGE_NAMES, NO_GRASP):
        out[f"sim/stage/{name}"] = int(np.sum(stage == name))
    out["per_scene/success"] = success
    out["per_scene/stage"] = stage.astype(str)
    return out
