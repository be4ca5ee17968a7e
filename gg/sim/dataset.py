"""Sim-validated training data: Jacquard-style grasp rectangles whose grasps worked in the simulator.

For each scene: render the nadir depth image, sample candidate top-down grasps on it, turn them into
6-DoF grasps with the top-down executor (`gg.sim.executors`), run them all as batched trials
(`gg.sim.trials.run_trials`), and store the successful ones as grasp rectangles with the depth image
in gg's HDF5 dataset format (`gg.data.h5`), one image per scene (scenes without a successful grasp
are kept, with no valid rectangle: they are negatives for the quality head).

Candidate sampling (on the depth image, JAX, vmapped over scenes). Object pixels are those whose
back-projected point lies more than `min_height_m` above the ground. A candidate draws an object
pixel (uniformly) and an angle θ (uniformly), then walks along the closing direction
(col, row) ∝ (cos θ, -sin θ) both ways to the object's silhouette: the grasp centre is the middle of
that chord, its opening the chord length + `margin_px`. Chords that leave the image, are wider than
the gripper, or whose middle is off the object are dropped. The "antipodal" sampler also requires
the silhouette's outward normals at both chord ends to lie within the friction cone (half-angle
atan μ) of the closing direction, as Dex-Net's antipodal sampling on depth edges; "chord" skips that
test. Each scene draws `oversample` × `n_candidates` candidates and keeps the first `n_candidates`
that pass.

Rectangles (`gg.data.rect` conventions): centre (row, col), angle θ, length = opening in pixels,
jaw size = `jaw_px` (default length / 2, as GG-CNN's predicted rectangles).

Resumable: the writer stores each chunk of scenes atomically; a rerun with the same arguments
continues after the last complete chunk (`gg.data.h5.DatasetWriter`). Same key, same dataset.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from pathlib import Path
from typing import Callable, NamedTuple

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from gg.data.h5 import DatasetWriter
from gg.data.rect import Rect, rect_to_corners
from gg.provenance import simulator_digest
from gg.sim.camera import Camera, camera_poses, depth_to_points, intrinsics
from gg.sim.executors import execute_pixels
from gg.sim.gripper import DEFAULT_GRIPPER
from gg.sim.render import make_depth_renderer
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D, PRNGKey

__all__ = ["Candidates", "SAMPLERS", "sample_candidates", "generate_dataset"]

SAMPLERS = ("antipodal", "chord")


class Candidates(NamedTuple):
    """Top-down candidate grasps of one image, each (n,) (pixel frame, `gg.types.PixelGrasps` angle convention).

    row, col: float32 sub-pixel grasp centre. angle: radians in [-π/2, π/2).
    width_px: opening, pixels. valid: bool, False for slots no candidate filled.
    """

    row: jax.Array
    col: jax.Array
    angle: jax.Array
    width_px: jax.Array
    valid: jax.Array


def _blur(img: jax.Array) -> jax.Array:
    # Separable binomial [1, 4, 6, 4, 1] / 16 (≈ Gaussian, σ ≈ 1 px), edges replicated.
    p = jnp.pad(img, 2, mode="edge")
    w = (1.0, 4.0, 6.0, 4.0, 1.0)
    h, wd = img.shape
    p = sum(wk * p[k:k + h, :] for k, wk in enumerate(w)) / 16.0
    return sum(wk * p[:, k:k + wd] for k, wk in enumerate(w)) / 16.0


def sample_candidates(key: PRNGKey, height_m: jax.Array, depth_m: jax.Array, *, n: int, focal_px: float,
                      max_width_m: float, max_steps: int, sampler: str = "antipodal", friction: float = 0.8,
                      min_height_m: float = 0.005, margin_px: float = 2.0, oversample: int = 4) -> Candidates:
    """Sample `n` top-down candidate grasps on one nadir image (see the module docstring).

    Args:
      key: PRNG key.
      height_m: (H, W) height of each pixel's surface point above the ground, metres.
      depth_m: (H, W) z-depth, metres (converts pixel widths to metres: w_m = w_px · z / f).
      n: candidates to return (static).
      focal_px: the camera's focal length, pixels.
      max_width_m: widest opening accepted, metres (the gripper's maximum opening).
      max_steps: longest half-chord walked, pixels (static).
      sampler: "antipodal" or "chord" (static).
      friction: μ of the friction cone of the antipodal test.
      min_height_m: object pixels are higher than this above the ground.
      margin_px: added to the chord length to get the opening.
      oversample: candidates drawn per returned slot.

    Returns:
      `Candidates` of n slots; the valid ones first, in draw order.
    """
    if sampler not in SAMPLERS:
        raise GGError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    h, w = height_m.shape
    m = n * oversample
    mask = height_m > min_height_m
    k_pix, k_ang = jax.random.split(key)
    # Uniform over object pixels by inverting the cumulative count (O(H·W + m log H·W) memory and work).
    cum = jnp.cumsum(mask.reshape(-1).astype(jnp.int32))
    u = jax.random.randint(k_pix, (m,), 0, jnp.maximum(cum[-1], 1))
    idx = jnp.searchsorted(cum, u + 1, side="left")
    idx = jnp.minimum(idx, h * w - 1)
    r0, c0 = (idx // w).astype(jnp.float32), (idx % w).astype(jnp.float32)
    angle = jax.random.uniform(k_ang, (m,), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
    dc, dr = jnp.cos(angle), -jnp.sin(angle)

    def inside(rows, cols):
        ri, ci = jnp.round(rows).astype(jnp.int32), jnp.round(cols).astype(jnp.int32)
        ok = (ri >= 0) & (ri < h) & (ci >= 0) & (ci < w)
        return ok & mask[jnp.clip(ri, 0, h - 1), jnp.clip(ci, 0, w - 1)], ok

    steps = jnp.arange(1, max_steps + 1, dtype=jnp.float32)

    def extent(sign):
        rows = r0[:, None] + sign * steps * dr[:, None]
        cols = c0[:, None] + sign * steps * dc[:, None]
        ins, in_image = inside(rows, cols)
        out = ~ins
        found = out.any(axis=1)
        first = jnp.argmax(out, axis=1)  # index of the first outside step = inside steps before it
        leaves_on_ground = in_image[jnp.arange(m), first]  # the silhouette is inside the image
        return first.astype(jnp.float32), found & leaves_on_ground

    e_plus, ok_plus = extent(1.0)
    e_minus, ok_minus = extent(-1.0)
    # The chord runs from -(e_minus + 1/2) to +(e_plus + 1/2) along the direction.
    mid = 0.5 * (e_plus - e_minus)
    row, col = r0 + mid * dr, c0 + mid * dc
    width_px = e_plus + e_minus + 1.0 + margin_px
    centre_in, _ = inside(row, col)
    ri, ci = jnp.clip(jnp.round(row).astype(jnp.int32), 0, h - 1), jnp.clip(jnp.round(col).astype(jnp.int32), 0, w - 1)
    valid = ok_plus & ok_minus & centre_in & (width_px * depth_m[ri, ci] / focal_px <= max_width_m)
    valid = valid & mask.any()

    if sampler == "antipodal":
        soft = _blur(mask.astype(jnp.float32))
        g_row, g_col = jnp.gradient(soft)
        cos_cone = 1.0 / math.sqrt(1.0 + friction ** 2)  # cos(atan μ)

        def normal_ok(e, sign):
            # Outward normal = -∇(mask) at the last inside pixel; it must point along sign·d.
            rr = jnp.clip(jnp.round(r0 + sign * e * dr).astype(jnp.int32), 0, h - 1)
            cc = jnp.clip(jnp.round(c0 + sign * e * dc).astype(jnp.int32), 0, w - 1)
            gr, gc = -g_row[rr, cc], -g_col[rr, cc]
            norm = jnp.sqrt(gr ** 2 + gc ** 2)
            has = norm > 1e-6
            return has & (sign * (gc * dc + gr * dr) >= cos_cone * jnp.where(has, norm, 1.0))

        valid = valid & normal_ok(e_plus, 1.0) & normal_ok(e_minus, -1.0)

    order = jnp.argsort(~valid, stable=True)[:n]
    return Candidates(row=row[order], col=col[order], angle=angle[order], width_px=width_px[order],
                      valid=valid[order])


@functools.partial(jax.jit, static_argnames=("camera", "n", "max_width_m", "max_steps", "sampler", "friction",
                                             "min_height_m", "margin_px", "oversample"))
def _sample_batch(keys, depth, poses, *, camera, n, max_width_m, max_steps, sampler, friction, min_height_m,
                  margin_px, oversample):
    k = intrinsics(camera)

    def one(key, d, pose):
        points, _ = depth_to_points(d, k, pose)
        height = jnp.where(d < camera.far, points[:, 2].reshape(d.shape), 0.0)
        return sample_candidates(key, height, d, n=n, focal_px=k.fx, max_width_m=max_width_m, max_steps=max_steps,
                                 sampler=sampler, friction=friction, min_height_m=min_height_m,
                                 margin_px=margin_px, oversample=oversample)

    return jax.vmap(one)(keys, depth, poses)


def _scenes_digest(scenes: Scenes) -> str:
    h = hashlib.sha256()
    for a in (scenes.object_index, scenes.position, scenes.quaternion, scenes.seed):
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    for o in scenes.objects:
        h.update((o.mesh_hash or o.name).encode())
    return h.hexdigest()


def generate_dataset(scenes: Scenes, camera: Camera, out_path: str | Path, key: PRNGKey, *,
                     n_candidates: int = 64, backend: str = "mjx", sampler: str = "antipodal",
                     scenes_per_chunk: int = 16, jaw_px: float | None = None, min_height_m: float = 0.005,
                     margin_px: float = 2.0, oversample: int = 4, max_width_m: float = DEFAULT_GRIPPER.max_opening,
                     friction: float = DEFAULT_GRIPPER.pad_friction,
                     run_trials_fn: Callable | None = None, progress: bool = False) -> dict:
    """Render, sample, simulate and store a sim-validated grasp dataset (see the module docstring).

    Args:
      scenes: S scenes (one image each).
      camera: a nadir camera (elevation 90°), e.g. `Camera()` for the thesis's 300×300 images.
      out_path: the dataset `.h5` file (gg.data.h5 format); `<out_path>.parts/` holds progress.
      key: PRNG key, split once into a sampling key (scene s samples with `fold_in(k_sample, s)`)
        and a trial key (the chunk starting at scene s runs with `fold_in(k_trial, s)`).
      n_candidates: candidate grasps tried per scene (also the rectangles slots per image).
      backend: `run_trials` backend ("mjx" or "c").
      sampler: "antipodal" or "chord".
      scenes_per_chunk: scenes rendered, simulated and written together (the resume granularity).
      jaw_px: jaw size of the stored rectangles in pixels; None = half the opening.
      min_height_m, margin_px, oversample, max_width_m, friction: see `sample_candidates`.
      run_trials_fn: `fn(scenes, grasps, key, backend=...) -> results` with `.success` (T,) bool,
        grasp i run in scene i; default `gg.sim.trials.run_trials` (pass a functools.partial to
        set its protocol or gripper).
      progress: show a progress bar.

    Returns:
      {"path": str, "data/scenes": S, "data/scenes_run": scenes simulated by this call,
       "data/trials": trials run by this call, "sim/success": their success rate,
       "data/rects": valid rectangles in the file}.
    """
    if camera.elevation_deg != 90.0:
        raise GGError(f"generate_dataset samples top-down grasps from a nadir camera (elevation 90), "
                      f"got elevation {camera.elevation_deg}")
    if sampler not in SAMPLERS:
        raise GGError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if n_candidates < 1 or scenes_per_chunk < 1 or oversample < 1:
        raise GGError("n_candidates, scenes_per_chunk and oversample must be >= 1")
    n_scenes = len(scenes)
    if n_scenes == 0:
        raise GGError("generate_dataset got no scenes (S = 0)")
    if run_trials_fn is None:
        from gg.sim.trials import run_trials as run_trials_fn  # pylint: disable=import-outside-toplevel
    out_path = Path(out_path)
    meta = {
        "source": "gg.sim", "generator": "gg.sim.dataset.generate_dataset",
        "camera": dataclasses.asdict(camera), "n_candidates": n_candidates, "backend": backend,
        "sampler": sampler, "scenes_per_chunk": scenes_per_chunk, "jaw_px": jaw_px, "min_height_m": min_height_m,
        "margin_px": margin_px, "oversample": oversample, "max_width_m": max_width_m, "friction": friction,
        "key": np.asarray(jax.random.key_data(key)).ravel().tolist(), "n_scenes": n_scenes,
        "scenes_sha256": _scenes_digest(scenes), "depth": "z-depth, metres; far where nothing is seen",
        "simulator": simulator_digest(),
    }
    if out_path.exists():
        with h5py.File(out_path, "r") as f:
            stored = json.loads(f.attrs["meta"])
            n_rects = int(f["rect_valid"][()].sum())
        if {k: stored.get(k) for k in meta} != json.loads(json.dumps(meta)):
            raise GGError(f"{out_path} exists and was made with other settings; remove it or write elsewhere")
        return {"path": str(out_path), "data/scenes": n_scenes, "data/scenes_run": 0, "data/trials": 0,
                "sim/success": 0.0, "data/rects": n_rects}

    k_sample, k_trial = jax.random.split(key)
    writer = DatasetWriter(out_path, shape=camera.shape, max_rects=n_candidates, meta=meta)
    render_fn = make_depth_renderer(scenes.objects, camera)
    k = intrinsics(camera)
    max_steps = int(math.ceil(max_width_m * k.fx / (0.5 * camera.distance_m))) + 2
    starts = range(writer.n_written, n_scenes, scenes_per_chunk)
    if progress:
        from tqdm import tqdm  # pylint: disable=import-outside-toplevel
        starts = tqdm(starts, desc="scenes", unit="chunk")
    n_trials, n_success, n_run = 0, 0, 0
    for start in starts:
        if start != writer.n_written:
            raise GGError(f"{writer.parts}: stored {writer.n_written} scenes, expected {start}")
        index = np.arange(start, min(start + scenes_per_chunk, n_scenes))
        # The last chunk is padded with copies of the last scene, so every chunk has one shape
        # (one compile); the copies are neither simulated nor stored.
        padded = np.minimum(np.arange(start, start + min(scenes_per_chunk, n_scenes)), n_scenes - 1)
        chunk = scenes.take(padded)
        depth = render_fn(chunk)
        poses = jnp.asarray(camera_poses(chunk, camera))
        keys = jax.vmap(lambda s: jax.random.fold_in(k_sample, s))(jnp.asarray(padded))
        cand = _sample_batch(keys, depth, poses, camera=camera, n=n_candidates, max_width_m=float(max_width_m),
                             max_steps=max_steps, sampler=sampler, friction=float(friction),
                             min_height_m=float(min_height_m), margin_px=float(margin_px), oversample=oversample)
        executed = execute_pixels(depth, poses, cand.row, cand.col, cand.angle, cand.width_px, camera, mode="top_down")
        n_real = len(index)
        cand = Candidates(*(np.asarray(x)[:n_real] for x in cand))
        executed = Grasp6D(*(np.asarray(x)[:n_real] for x in executed))
        depth_np = np.asarray(depth)[:n_real]
        chunk = scenes.take(index)
        scene_of, slot = np.nonzero(cand.valid)
        success = np.zeros(cand.valid.shape, bool)
        if len(scene_of):
            grasps = Grasp6D(*(x[scene_of, slot] for x in executed))
            trial_key = jax.random.fold_in(k_trial, start)
            results = run_trials_fn(chunk.take(scene_of), grasps, trial_key, backend=backend)
            ok = np.asarray(results.success, bool).reshape(-1)
            if ok.shape != scene_of.shape:
                raise GGError(f"run_trials_fn returned {ok.shape[0]} verdicts for {len(scene_of)} trials")
            success[scene_of, slot] = ok
            n_trials += len(ok)
            n_success += int(ok.sum())
        length = cand.width_px
        jaw = length / 2 if jaw_px is None else np.full_like(length, float(jaw_px))
        corners = np.asarray(rect_to_corners(Rect(np.stack([cand.row, cand.col], -1), cand.angle, length, jaw)))
        writer.append(depth_np, corners, success, ids=[f"scene_{i:06d}" for i in index],
                      object_names=[scenes.objects[o].name for o in chunk.object_index], seeds=chunk.seed)
        n_run += len(index)
    writer.finalize()
    with h5py.File(out_path, "r") as f:
        n_rects = int(f["rect_valid"][()].sum())
    return {"path": str(out_path), "data/scenes": n_scenes, "data/scenes_run": n_run, "data/trials": n_trials,
            "sim/success": n_success / n_trials if n_trials else 0.0, "data/rects": n_rects}
