"""Simulated grasp success as the beam-search heuristic (thesis §4.2, §5.2: "simulation performance").

A candidate network is scored by the fraction of validation scenes in which its predicted grasp
works in the simulator. The validation set is fixed when the scorer is made:

1. The depth image of every scene is rendered once by `camera` (`gg.sim.render_depth`; optional
   keyed sensor noise, drawn once) and kept.
2. For each candidate, `gg.pipelines.planar_grasps` gives its top-k grasps on all images as
   world-frame grasps (fixed-size batches, so one compilation per architecture: `predict_grasp`
   is jitted with the `Arch` static, and architectures recur across the beam and across
   lookahead rounds). Every finite peak above the threshold is a grasp (no table check, as the
   thesis's heuristic); openings are clipped to the gripper's range [0, max_opening].
3. The grasps of ALL candidates × scenes × k go into ONE `gg.pipelines.sim_success` call, hence
   one `run_trials` call (the scenes repeated per candidate), so a beam level is one batched MJX
   run rather than one run per child.
4. A candidate's score is successes / (S · k). A slot without a grasp is a failure
   (`gg.pipelines.sim_success`): it is never dropped from the denominator.

With k > 1 each of a scene's top-k grasps is an independent trial from the scene's resting pose.

Validation scenes. The test split (random_urdfs folders ending in 0) is for final evaluation
only. `validation_objects(n)` holds out the last n objects of the train split in sorted folder
name order (999, 998, ..., 991, 989, ...); datasets the searched networks train on must not
use them (the CLI checks the dataset's object names). Or bring a scenes file
(`gg.sim.save_scenes`).

Keys. `key` is split once into a depth-noise key (image s gets `fold_in(k_noise, s)`) and the
trial key passed to every `run_trials` call. Same key, same scenes, same candidates -> same
scores. With the default protocol (no grasp jitter) the trial key is unused; with
`Protocol.jitter > 0` run_trials draws trial i's jitter from `fold_in(key, i)`, i.e. by its
position in the batch, so a candidate's jitter then depends on its place in the call.
"""

from __future__ import annotations

import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gg.nets.arch import Arch
from gg.pipelines import choose, planar_grasps, sim_success
from gg.sim.camera import Camera, camera_poses
from gg.sim.executors import MODES
from gg.sim.noise import DepthNoise, add_depth_noise
from gg.sim.objects import load_objects, random_urdfs_paths
from gg.sim.render import render_depth
from gg.sim.trials import check_backend
from gg.sim.types import Scenes, SimObject
from gg.types import GGError, Grasp6D, Params, PRNGKey

__all__ = ["make_sim_score_batch_fn", "make_sim_score_fn", "repeat_scenes", "validation_objects"]

Model = tuple[Arch, Params]


def repeat_scenes(scenes: Scenes, index: np.ndarray) -> Scenes:
    """The scenes `scenes[index]` (repeats allowed), sharing the object library; no depth images.

    Args:
      scenes: S scenes.
      index: (T,) int positions in 0..S-1.
    """
    index = np.asarray(index, np.int64)
    return Scenes(scenes.objects, np.asarray(scenes.object_index)[index], np.asarray(scenes.position)[index],
                  np.asarray(scenes.quaternion)[index], np.asarray(scenes.seed)[index], dict(scenes.settings))


def validation_objects(n_objects: int, **load_kw) -> list[SimObject]:
    """The held-out validation objects: the last `n_objects` of the sorted random_urdfs train split.

    Args:
      n_objects: how many (1..900).
      load_kw: passed to `gg.sim.load_objects` (hull and piece caps).

    Returns:
      list of SimObject (an unusable mesh, e.g. random_urdfs/168, is skipped with a warning).
    """
    n_train = len(random_urdfs_paths("train"))
    if int(n_objects) != n_objects or not 1 <= n_objects <= n_train:
        raise GGError(f"number of validation objects must be in 1..{n_train}, got {n_objects!r}")
    return load_objects("train", indices=range(n_train - int(n_objects), n_train), **load_kw)


@functools.partial(jax.jit, static_argnames=("noise", "far"))
def _noisy_images(key, depth, *, noise, far):
    keys = jax.vmap(lambda s: jax.random.fold_in(key, s))(jnp.arange(depth.shape[0]))
    return jax.vmap(lambda k, d: add_depth_noise(k, d, noise, far=far))(keys, depth)


def _validation_depth(scenes: Scenes, camera: Camera, noise: DepthNoise | None, key: PRNGKey) -> np.ndarray:
    depth = np.asarray(render_depth(scenes, camera), np.float32)
    if noise is None:
        return depth
    return np.asarray(_noisy_images(key, depth, noise=noise, far=camera.far), np.float32)


def make_sim_score_batch_fn(scenes: Scenes, camera: Camera, key: PRNGKey, *, backend: str = "mjx", k: int = 1,
                            mode: str = "top_down", threshold: float = 0.2, min_distance: int = 20,
                            noise: DepthNoise | None = None, batch_size: int = 64,
                            run_trials_fn: Callable | None = None, scale: float | None = None,
                            pick: str = "each", check_table: bool = False
                            ) -> Callable[[Sequence[Model]], np.ndarray]:
    """A batched "simulated grasp success" heuristic for `gg.search.beam_search(score_batch_fn=...)`.

    See the module docstring for the method.

    Args:
      scenes: S validation scenes (`gg.sim.make_scenes` / `load_scenes`); not the test split.
      camera: the camera whose images the networks see; a nadir camera (elevation 90°) for
        mode "top_down". Its image size must be one the candidates' strides divide (300×300).
      key: PRNG key (see the module docstring).
      backend: `run_trials` backend, "mjx" (batched JAX) or "c" (MuJoCo C).
      k: grasps tried per scene (the top-k quality peaks).
      mode: executor, "top_down" (approach = world -z) or "straight_in" (the optical axis).
      threshold, min_distance: peak picking of `predict_grasp` (quality threshold; pixels).
      noise: optional depth sensor noise, drawn once for the fixed validation images.
      batch_size: images per `predict_grasp` call (bounds device memory for wide nets).
      run_trials_fn: `fn(scenes, grasps, key, backend=...) -> TrialResults`-like with
        `.success` (T,) bool and `.stage` (T,) int, grasp i run in scene i; default
        `gg.sim.run_trials` (pass a `functools.partial` to set its protocol, gripper or world).
      scale: None, or run the candidates on images resampled by this factor (`gg.pipelines.planar_grasps`
        `scale`, e.g. `gg.nets.scale.scale_for_distance(camera.distance_m, 1.0)`).
      pick: "each" (each of the top-k peaks is a trial, score = successes / (S·k)) or
        "first_usable" (one trial per scene: the best usable of the k peaks, as the headline's
        top-1; score = successes / S).
      check_table: a usable peak's gripper must clear the table (`gg.pipelines.planar_grasps`).

    Returns:
      `score_batch_fn(models) -> (C,) float64 success rates in [0, 1]`, models a list of C
      (arch, params); one `run_trials_fn` call per invocation (none when no candidate has a
      grasp, or C = 0).
    """
    n_scenes = len(scenes)
    if n_scenes == 0:
        raise GGError("the sim heuristic needs at least one validation scene (got S = 0)")
    check_backend(backend, "sim backend")
    if mode not in MODES:
        raise GGError(f"executor mode must be one of {MODES}, got {mode!r}")
    if mode == "top_down" and camera.elevation_deg != 90.0:
        raise GGError(f"the top-down executor needs a nadir camera (elevation 90), got {camera.elevation_deg}")
    if int(k) != k or k < 1 or int(batch_size) != batch_size or batch_size < 1:
        raise GGError(f"need integers k >= 1 and batch_size >= 1, got k={k!r}, batch_size={batch_size!r}")
    if pick not in ("each", "first_usable"):
        raise GGError(f"pick must be 'each' or 'first_usable', got {pick!r}")
    k, batch_size = int(k), int(min(batch_size, n_scenes))
    k_noise, k_trials = jax.random.split(key)
    depth = _validation_depth(scenes, camera, noise, k_noise)  # (S, H, W) metres, rendered once
    poses = camera_poses(scenes, camera)
    # slot j of scene s at s·k + j ("each"), or one slot per scene ("first_usable")
    scene_of_slot = np.repeat(np.arange(n_scenes), k) if pick == "each" else np.arange(n_scenes)

    def candidate_grasps(arch: Arch, params: Params) -> tuple[Grasp6D, np.ndarray]:
        res = planar_grasps(arch, params, depth, poses, camera, k=k, mode=mode, batch=batch_size,
                            check_table=check_table, scale=scale, threshold=float(threshold),
                            min_distance=int(min_distance))
        if pick == "first_usable":
            grasp, found, _ = choose(res)
            return grasp, found
        return Grasp6D(*(np.asarray(x).reshape((n_scenes * k,) + np.shape(x)[2:]) for x in res.grasp)), \
            res.found.reshape(-1)

    def score_batch_fn(models: Sequence[Model]) -> np.ndarray:
        models = list(models)
        if not models:
            return np.zeros((0,), np.float64)
        grasps, found = zip(*(candidate_grasps(a, p) for a, p in models))
        grasp = Grasp6D(*(np.concatenate([g[f] for g in grasps]) for f in range(3)))
        metrics = sim_success(repeat_scenes(scenes, np.tile(scene_of_slot, len(models))), grasp,
                              np.concatenate(found), k_trials, backend=backend, run_trials_fn=run_trials_fn)
        return metrics["per_scene/success"].reshape(len(models), -1).mean(axis=1).astype(np.float64)

    return score_batch_fn


def make_sim_score_fn(scenes: Scenes, camera: Camera, key: PRNGKey, **kwargs) -> Callable[[Arch, Params], float]:
    """The one-candidate form: `score_fn(arch, params) -> success rate` (arguments as the batch form)."""
    batch_fn = make_sim_score_batch_fn(scenes, camera, key, **kwargs)

    def score_fn(arch: Arch, params: Params) -> float:
        return float(batch_fn([(arch, params)])[0])

    return score_fn
