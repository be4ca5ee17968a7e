"""Data engine: sim-validated top-down grasp records over many objects, scenes and cameras.

A dataset is a folder:

- `manifest.json`: the `EngineConfig`, the simulator digest, the object library's digest and
  the format version. A run into a folder made with anything else is refused.
- `scenes.npz`: every resting scene's pose and seed, S = objects × scenes_per_object (the objects
  themselves are reloaded from the manifest's split and checked by their mesh hashes).
- `chunks/pass{p}_block{b}.npz`: the records of one chunk: scene j = p of each object of object
  block b, its camera view, its candidate grasps (pixels) and their trial verdicts and stages.

Depth images are not stored: `render_records` re-renders them from the scenes and views with
the batched JAX ray caster, which is deterministic. So a full dataset (4,500 scenes × 64
candidates) is a few MB and survives a fresh clone.
`engine_set` reads a folder's records with their depth, re-rendered once and cached under a
name keyed by `records_digest`; `split_rows` splits its rows into training and validation objects
(`validation_scenes`, `validation_mask`).

Cameras are randomised per scene so that one network serves every camera: the camera looks at
the object from `distance_m` (log-uniform), at an elevation uniform in `elevation_deg` (near
nadir) and an azimuth uniform in [0°, 360°), with the fixed intrinsics of `camera` (the
thesis's 300 px, 40° camera). Over 0.5–1.5 m a random_urdfs object spans about 75–25 px.

Chunks are pass-major (pass 0 holds the first scene of every object), so a run stopped early
still covers every object. Each chunk is written atomically and is the unit of resumption;
chunk (p, b) draws its keys from `fold_in(key, chunk id)`, so a resumed run gives the same
records as an uninterrupted one.

Candidates and labels: `gg.sim.dataset.sample_candidates` (antipodal top-down chords on the
depth image), executed by the top-down executor and run as trials (`gg.sim.trials`). Failed
candidates are kept with their stage: `gg.data.labels.verdict_label_maps` turns both into
quality targets that are the local success rate.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import time
import zipfile
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gg.io import write_bytes_atomic
from gg.rundir import claim_manifest, read_npz_chunk
from gg.sim.camera import Camera, intrinsics, look_at
from gg.sim.types import Scenes
from gg.types import GGError, Grasp6D

FORMAT = "gg.sim.datagen/1"
_CHUNK_FIELDS = ("scene", "view", "pose", "row", "col", "angle", "width_px", "valid", "success", "stage")


@dataclasses.dataclass(frozen=True)
class EngineConfig:
    """What a dataset is made of (every field changes the records, so all are fingerprinted).

    split: "train" or "test" (pybullet random_urdfs split).
    objects: how many objects of the split, evenly spaced (0 = all).
    scenes_per_object: resting scenes per object; also the number of passes.
    candidates: candidate grasps simulated per scene (image).
    block: objects per chunk.
    distance_m, elevation_deg: camera ranges (log-uniform distance, uniform elevation).
    image_size, fov_y_deg: the camera intrinsics (square image).
    sampler, oversample: `gg.sim.dataset.sample_candidates` settings.
    seed: root seed; scenes, views, candidates and trials fold distinct keys from it.
    backend: trial backend ("c": MuJoCo C on every core; "mjx" / "warp" on a GPU).
    """

    split: str = "train"
    objects: int = 0
    scenes_per_object: int = 5
    candidates: int = 64
    block: int = 50
    distance_m: tuple[float, float] = (0.5, 1.5)
    elevation_deg: tuple[float, float] = (80.0, 90.0)
    image_size: int = 300
    fov_y_deg: float = 40.0
    sampler: str = "antipodal"
    oversample: int = 4
    seed: int = 0
    backend: str = "c"

    def __post_init__(self):
        for name in ("scenes_per_object", "candidates", "block", "oversample", "image_size"):
            if int(getattr(self, name)) < 1:
                raise GGError(f"EngineConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.objects < 0:
            raise GGError(f"EngineConfig.objects must be >= 0 (0 = all), got {self.objects}")
        lo, hi = self.distance_m
        if not 0.2 <= lo <= hi <= 4.0:
            raise GGError(f"EngineConfig.distance_m must satisfy 0.2 <= lo <= hi <= 4 m, got {self.distance_m}")
        lo, hi = self.elevation_deg
        if not 0.0 < lo <= hi <= 90.0:
            raise GGError(f"EngineConfig.elevation_deg must satisfy 0 < lo <= hi <= 90, got {self.elevation_deg}")
        object.__setattr__(self, "distance_m", tuple(float(x) for x in self.distance_m))
        object.__setattr__(self, "elevation_deg", tuple(float(x) for x in self.elevation_deg))

    def camera(self) -> Camera:
        """The intrinsics' camera (its placement is replaced by each scene's view)."""
        return Camera(height=self.image_size, width=self.image_size, fov_y_deg=self.fov_y_deg)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


class Records(NamedTuple):
    """The records of the chunks read, one row per scene (image); N candidates per scene.

    scenes: the Scenes the rows index (`scene` is the row's index into them).
    scene: (S,) int. view: (S, 3) float32 distance m, elevation deg, azimuth deg.
    pose: (S, 4, 4) float32 camera-to-world (OpenCV camera frame), metres.
    row, col, angle, width_px: (S, N) float32 candidate grasps, pixels / radians
      (`gg.types.PixelGrasps` convention). valid: (S, N) bool, slots a candidate filled.
    success: (S, N) bool trial verdicts. stage: (S, N) int8 `gg.sim.trials` stage, -1 if not run.
    """

    scenes: Scenes
    scene: np.ndarray
    view: np.ndarray
    pose: np.ndarray
    row: np.ndarray
    col: np.ndarray
    angle: np.ndarray
    width_px: np.ndarray
    valid: np.ndarray
    success: np.ndarray
    stage: np.ndarray


# ----------------------------------------------------------------------------- views

def sample_views(key: jax.Array, n: int, distance_m: tuple[float, float],
                 elevation_deg: tuple[float, float]) -> np.ndarray:
    """(n, 3) float32 camera views: distance (log-uniform, m), elevation (uniform, deg), azimuth (deg)."""
    kd, ke, ka = jax.random.split(key, 3)
    lo, hi = math.log(distance_m[0]), math.log(distance_m[1])
    d = jnp.exp(jax.random.uniform(kd, (n,), minval=lo, maxval=hi))
    e = jax.random.uniform(ke, (n,), minval=elevation_deg[0], maxval=elevation_deg[1])
    a = jax.random.uniform(ka, (n,), minval=0.0, maxval=360.0)
    return np.asarray(jnp.stack([d, e, a], axis=1), np.float32)


@jax.jit
def view_poses(targets: jax.Array, views: jax.Array) -> jax.Array:
    """(S, 4, 4) camera-to-world transforms looking at `targets` (S, 3) m from `views` (S, 3).

    The same placement as `gg.sim.camera.camera_pose` for a `Camera` with that distance,
    elevation and azimuth (anchor "target").
    """
    def one(t, v):
        e, a = jnp.deg2rad(v[1]), jnp.deg2rad(v[2])
        direction = jnp.stack([jnp.cos(e) * jnp.cos(a), jnp.cos(e) * jnp.sin(a), jnp.sin(e)])
        position = t + v[0] * direction
        right = jnp.stack([-jnp.sin(a), jnp.cos(a), 0.0])
        rot = look_at(position, t, right)
        top = jnp.concatenate([rot, position[:, None]], axis=1)
        return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], jnp.float32)], axis=0)

    return jax.vmap(one)(jnp.asarray(targets, jnp.float32), jnp.asarray(views, jnp.float32))


# ----------------------------------------------------------------------------- folder and manifest

def _objects_digest(objects) -> str:
    h = hashlib.sha256()
    for o in objects:
        h.update(f"{o.name}:{o.mesh_hash}".encode())
    return h.hexdigest()


def manifest(cfg: EngineConfig, objects) -> dict:
    """The manifest a folder made with `cfg` over `objects` holds (compared with `==` on resume)."""
    from gg.provenance import simulator_digest  # pylint: disable=import-outside-toplevel

    return {"format": FORMAT, "config": cfg.to_dict(), "simulator": simulator_digest(),
            "objects": [o.name for o in objects], "objects_sha256": _objects_digest(objects)}


def manifest_digest(man: dict) -> str:
    return hashlib.sha256(json.dumps(man, sort_keys=True).encode()).hexdigest()


def chunk_path(folder: Path, p: int, b: int) -> Path:
    return Path(folder) / "chunks" / f"pass{p}_block{b:03d}.npz"


def read_chunk(path: Path, digest: str) -> dict:
    """A chunk's arrays; GGError naming the file if it is corrupt or from another manifest."""
    return read_npz_chunk(path, _CHUNK_FIELDS, digest, rerun="the engine")


# ----------------------------------------------------------------------------- one chunk

def simulate_chunk(scenes: Scenes, index: np.ndarray, views: np.ndarray, cfg: EngineConfig, key: jax.Array,
                   render_fn: Callable, *, pad_to: int,
                   run_trials_fn: Callable | None = None) -> dict:
    """Render, sample, execute and simulate the scenes `index` (K,) seen from `views` (K, 3).

    Padded to `pad_to` scenes (copies of the last) for rendering and sampling so that every
    chunk has one shape; the copies are not simulated. Returns the chunk's arrays (no digest).
    """
    from gg.sim.dataset import _sample_batch  # pylint: disable=import-outside-toplevel
    from gg.sim.executors import execute_pixels  # pylint: disable=import-outside-toplevel
    from gg.sim.gripper import DEFAULT_GRIPPER  # pylint: disable=import-outside-toplevel

    if run_trials_fn is None:
        from gg.sim.trials import run_trials as run_trials_fn  # pylint: disable=import-outside-toplevel
    camera = cfg.camera()
    k = intrinsics(camera)
    n_real = len(index)
    padded = np.concatenate([index, np.full(pad_to - n_real, index[-1])]).astype(np.int64)
    pviews = np.concatenate([views, np.repeat(views[-1:], pad_to - n_real, 0)])
    sub = scenes.take(padded)
    poses = view_poses(np.asarray(sub.position, np.float32), pviews)
    depth = render_fn(sub, np.asarray(poses), window_depth_m=cfg.distance_m[0])
    k_sample, k_trial = jax.random.split(key)
    keys = jax.vmap(lambda s: jax.random.fold_in(k_sample, s))(jnp.arange(pad_to))
    max_width = DEFAULT_GRIPPER.max_opening
    max_steps = int(math.ceil(max_width * k.fx / (0.5 * cfg.distance_m[0]))) + 2
    cand = _sample_batch(keys, depth, poses, camera=camera, n=cfg.candidates, max_width_m=float(max_width),
                         max_steps=max_steps, sampler=cfg.sampler, friction=float(DEFAULT_GRIPPER.pad_friction),
                         min_height_m=0.005, margin_px=2.0, oversample=cfg.oversample)
    executed = execute_pixels(depth, poses, cand.row, cand.col, cand.angle, cand.width_px, camera, mode="top_down")
    cand = [np.asarray(x)[:n_real] for x in cand]
    executed = Grasp6D(*(np.asarray(x)[:n_real] for x in executed))
    valid = cand[4].astype(bool)
    success = np.zeros(valid.shape, bool)
    stage = np.full(valid.shape, -1, np.int8)
    scene_of, slot = np.nonzero(valid)
    if len(scene_of):
        res = run_trials_fn(scenes.take(index[scene_of]), Grasp6D(*(x[scene_of, slot] for x in executed)), k_trial,
                            backend=cfg.backend)
        success[scene_of, slot] = np.asarray(res.success, bool)
        stage[scene_of, slot] = np.asarray(res.stage, np.int8)
    return {"scene": index.astype(np.int32), "view": views.astype(np.float32),
            "pose": np.asarray(poses)[:n_real].astype(np.float32),
            "row": cand[0].astype(np.float32), "col": cand[1].astype(np.float32),
            "angle": cand[2].astype(np.float32), "width_px": cand[3].astype(np.float32),
            "valid": valid, "success": success, "stage": stage}


# ----------------------------------------------------------------------------- the run

def spaced_indices(n: int, total: int) -> list[int]:
    """n indices evenly spaced over range(total) (all of them when n is 0 or >= total)."""
    if n == 0 or n >= total:
        return list(range(total))
    return sorted(set(np.linspace(0, total - 1, n).round().astype(int).tolist()))


def prepare(cfg: EngineConfig, folder: str | Path, *, log: Callable[[str], None] = print):
    """Load the objects, check or write the manifest, make or load the scenes; returns (scenes, digest)."""
    from gg.sim.objects import load_objects, random_urdfs_paths  # pylint: disable=import-outside-toplevel
    folder = Path(folder)
    total = len(random_urdfs_paths(cfg.split))
    t0 = time.perf_counter()
    objects = load_objects(cfg.split, indices=spaced_indices(cfg.objects, total))
    man = manifest(cfg, objects)
    claim_manifest(folder, man, what="a dataset")
    scenes = stored_scenes(folder, objects, cfg.scenes_per_object, jax.random.fold_in(jax.random.key(cfg.seed), 0),
                           log=log)
    log(f"{len(objects)} objects, {len(scenes)} scenes ready in {time.perf_counter() - t0:.0f} s")
    return scenes, manifest_digest(man)


def settle_scenes(objects, n_per_object: int, key: jax.Array, settings: dict, *,
                  log: Callable[[str], None] = print) -> Scenes:
    """`gg.sim.make_scenes`' resting poses, object by object, skipping objects that never come to rest.

    Object i's scenes use make_scenes' seeds for index i (so they do not depend on which other
    objects settle). Skipped objects are listed in the settings under "skipped" and have no scene.
    """
    from gg.sim.mjcf import DEFAULT_WORLD  # pylint: disable=import-outside-toplevel
    from gg.sim.scenes import _generate_object  # pylint: disable=import-outside-toplevel

    pos, quat, seed, index, skipped = [], [], [], [], []
    for i, obj in enumerate(objects):
        try:
            p, q, sd = _generate_object(obj, i, n_per_object, key, DEFAULT_WORLD, settings, os.cpu_count() or 1)
        except GGError as e:
            log(f"skipping {obj.name}: {e}")
            skipped.append(obj.name)
            continue
        pos.append(p)
        quat.append(q)
        seed.append(sd)
        index.append(np.full(n_per_object, i))
    if not index:
        raise GGError("no object came to rest: no scene to make")
    return Scenes(list(objects), np.concatenate(index), np.concatenate(pos), np.concatenate(quat),
                  np.concatenate(seed), {**settings, "skipped": skipped})


def stored_scenes(folder: Path, objects, n_per_object: int, key: jax.Array, *,
                  log: Callable[[str], None] = print) -> Scenes:
    """`folder/scenes.npz` if it holds the scenes of these settings, else settle them and store them."""
    from gg.sim.scenes import scene_settings  # pylint: disable=import-outside-toplevel

    want = scene_settings(n_per_object, key)
    scenes = read_scenes(folder, objects, want)
    if scenes is None:
        scenes = settle_scenes(objects, n_per_object, key, want, log=log)
        write_scenes(folder, scenes)
    return scenes


def write_scenes(folder: Path, scenes: Scenes) -> None:
    """`scenes.npz`: the scene poses and seeds only (the objects are the manifest's, reloaded by name)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, object_index=np.asarray(scenes.object_index, np.int32),
                        position=np.asarray(scenes.position, np.float64),
                        quaternion=np.asarray(scenes.quaternion, np.float64),
                        seed=np.asarray(scenes.seed, np.int64), settings=np.array(json.dumps(scenes.settings)))
    write_bytes_atomic(Path(folder) / "scenes.npz", buf.getvalue())


def read_scenes(folder: Path, objects, settings: dict | None = None) -> Scenes | None:
    """The stored scenes over `objects`, or None when absent or made with other `settings`."""
    path = Path(folder) / "scenes.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("object_index", "position", "quaternion", "seed")}
            stored = json.loads(str(z["settings"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise GGError(f"{path} is corrupt ({type(e).__name__}: {e}); delete it to remake the scenes") from None
    if settings is not None and {k: v for k, v in stored.items() if k != "skipped"} != settings:
        return None
    if arrays["object_index"].size and arrays["object_index"].max() >= len(objects):
        raise GGError(f"{path} indexes {arrays['object_index'].max() + 1} objects, the manifest lists {len(objects)}")
    return Scenes(list(objects), arrays["object_index"], arrays["position"], arrays["quaternion"], arrays["seed"],
                  stored)


def chunk_plan(n_objects: int, cfg: EngineConfig) -> list[tuple[int, int, np.ndarray]]:
    """[(pass p, block b, scene indices)], pass-major; the scene of the o-th object with scenes
    (objects that never came to rest have none), pass p, is row o·P + p of the scenes."""
    blocks = [np.arange(s, min(s + cfg.block, n_objects)) for s in range(0, n_objects, cfg.block)]
    return [(p, b, objs * cfg.scenes_per_object + p) for p in range(cfg.scenes_per_object)
            for b, objs in enumerate(blocks)]


def run_engine(cfg: EngineConfig, folder: str | Path, *, max_chunks: int | None = None, progress: bool = True,
               log: Callable[[str], None] = print, run_trials_fn: Callable | None = None) -> dict:
    """Generate (or continue) the dataset in `folder`; returns {"chunks", "done", "trials", "seconds", ...}.

    Finished chunks are skipped (checked against the manifest); `max_chunks` stops after that
    many new chunks. Safe to kill at any point: only whole chunks are ever written. `progress`:
    a bar over the new chunks on stderr, drawn only when stderr is a terminal (`gg.progress.make_bar`).
    """
    from gg.sim.render import make_depth_renderer  # pylint: disable=import-outside-toplevel

    folder = Path(folder)
    scenes, digest = prepare(cfg, folder, log=log)
    views = sample_views(jax.random.fold_in(jax.random.key(cfg.seed), 1), len(scenes), cfg.distance_m,
                         cfg.elevation_deg)
    plan = chunk_plan(len(scenes) // cfg.scenes_per_object, cfg)
    todo = [c for c in plan if not chunk_path(folder, c[0], c[1]).is_file()]
    for p, b, _ in plan:
        if chunk_path(folder, p, b).is_file():
            read_chunk(chunk_path(folder, p, b), digest)  # refuse corrupt or foreign chunks before any work
    if max_chunks is not None:
        todo = todo[:max_chunks]
    render_fn = make_depth_renderer(scenes.objects, cfg.camera())
    k_chunks = jax.random.fold_in(jax.random.key(cfg.seed), 2)
    from gg.progress import make_bar  # pylint: disable=import-outside-toplevel
    bar = make_bar(enabled=progress, desc="chunks", unit="chunk", total=len(todo))  # stderr, terminals only
    n_trials = n_ok = 0
    t0 = time.perf_counter()
    for p, b, index in todo:
        t1 = time.perf_counter()
        arrays = simulate_chunk(scenes, index, views[index], cfg, jax.random.fold_in(k_chunks, p * 10_000 + b),
                                render_fn, pad_to=cfg.block, run_trials_fn=run_trials_fn)
        buf = io.BytesIO()
        np.savez_compressed(buf, digest=np.array(digest), **arrays)
        write_bytes_atomic(chunk_path(folder, p, b), buf.getvalue())
        t = int(arrays["valid"].sum())
        n_trials += t
        n_ok += int(arrays["success"].sum())
        dt = time.perf_counter() - t1
        log(json.dumps({"chunk": f"pass{p}_block{b:03d}", "scenes": len(index), "trials": t,
                        "success": round(float(arrays["success"].sum()) / max(t, 1), 4),
                        "seconds": round(dt, 1), "trials_per_s": round(t / dt, 1)}))
        bar.update(1)
    bar.close()
    dt = time.perf_counter() - t0
    done = sum(chunk_path(folder, p, b).is_file() for p, b, _ in plan)
    return {"chunks": len(plan), "done": done, "new_chunks": len(todo), "trials": n_trials,
            "success": n_ok / n_trials if n_trials else None, "seconds": dt,
            "trials_per_s": n_trials / dt if dt > 0 and n_trials else None}


def load_records(folder: str | Path, *, objects=None, require_complete: bool = False,
                 config: tuple[dict, EngineConfig] | None = None) -> Records:
    """The finished chunks of a dataset folder, concatenated (scene order of the chunk plan).

    Args:
      folder: a `run_engine` folder.
      objects: the object library, if already loaded (else loaded from the manifest's split).
      require_complete: raise if any planned chunk is missing.
      config: the folder's (manifest, EngineConfig) as `engine_config(folder)` returns them, if already
        read (else read here).
    """
    from gg.sim.objects import load_objects, random_urdfs_paths  # pylint: disable=import-outside-toplevel
    folder = Path(folder)
    man, cfg = engine_config(folder) if config is None else config
    if objects is None:
        total = len(random_urdfs_paths(cfg.split))
        objects = load_objects(cfg.split, indices=spaced_indices(cfg.objects, total))
    now = manifest(cfg, objects)
    if now != man:
        keys = sorted(k for k in man if man.get(k) != now.get(k))
        raise GGError(f"{folder} was made with another simulator or object set ({', '.join(keys)}); "
                      "its verdicts do not hold for this code: regenerate it")
    digest = manifest_digest(man)
    scenes = read_scenes(folder, objects)
    if scenes is None:
        raise GGError(f"{folder}/scenes.npz is missing; rerun the engine to remake it")
    parts = []
    for p, b, _ in chunk_plan(len(scenes) // cfg.scenes_per_object, cfg):
        cp = chunk_path(folder, p, b)
        if cp.is_file():
            parts.append(read_chunk(cp, digest))
        elif require_complete:
            raise GGError(f"dataset chunk {cp} is missing; rerun the engine to finish the dataset")
    if not parts:
        raise GGError(f"{folder} has no finished chunk yet")
    cat = {k: np.concatenate([c[k] for c in parts]) for k in _CHUNK_FIELDS}
    return Records(scenes=scenes, **cat)


def render_records(records: Records, cfg_or_camera, *, batch: int = 64, progress: bool = False) -> np.ndarray:
    """(S, H, W) float32 z-depth of every record row, re-rendered from its scene and view (metres)."""
    from gg.sim.render import make_depth_renderer  # pylint: disable=import-outside-toplevel

    camera = cfg_or_camera.camera() if isinstance(cfg_or_camera, EngineConfig) else cfg_or_camera
    render_fn = make_depth_renderer(records.scenes.objects, camera)
    n = len(records.scene)
    out = np.empty((n,) + camera.shape, np.float32)
    starts = range(0, n, batch)
    from gg.progress import make_bar  # pylint: disable=import-outside-toplevel
    bar = make_bar(enabled=progress, desc="render", unit="batch", total=len(starts))  # stderr, terminals only
    dmin = float(records.view[:, 0].min())
    for s in starts:
        idx = np.arange(s, min(s + batch, n))
        pad = np.concatenate([idx, np.full(batch - len(idx), idx[-1])])
        sub = records.scenes.take(records.scene[pad])
        out[idx] = np.asarray(render_fn(sub, records.pose[pad], window_depth_m=dmin))[:len(idx)]
        bar.update(1)
    bar.close()
    return out


def records_digest(records: Records) -> str:
    """sha256 of the records' scenes, views and candidates with their verdicts: what a depth cache and
    a mining folder (`gg.mining`) are keyed by."""
    h = hashlib.sha256()
    for a in (records.scene, records.view, records.row, records.col, records.angle, records.width_px,
              records.valid, records.success):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def engine_config(folder: str | Path) -> tuple[dict, EngineConfig]:
    """(manifest, `EngineConfig`) of a data-engine folder; GGError if it has no manifest or another format."""
    path = Path(folder) / "manifest.json"
    if not path.is_file():
        raise GGError(f"{folder} is not a gg dataset folder (no manifest.json); make one with experiments/data_engine.py")
    man = json.loads(path.read_text())
    if man.get("format") != FORMAT:
        raise GGError(f"{path}: format {man.get('format')!r}, this gg reads {FORMAT!r}")
    return man, EngineConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in man["config"].items()})


def cached_depth(records: Records, cfg: EngineConfig, cache: Path, digest: str) -> np.ndarray:
    """(S, H, W) depth of `records` (`render_records`), rendered once and cached at `cache`.npy with
    `digest` (e.g. `records_digest(records)`) in `cache`.sha: a cache of another digest is rendered anew."""
    from gg.io import commit_tmp, unique_tmp  # pylint: disable=import-outside-toplevel

    npy, sha = cache.with_suffix(".npy"), cache.with_suffix(".sha")
    if npy.is_file() and sha.is_file() and sha.read_text() == digest:
        return np.asarray(np.load(npy, mmap_mode="r"))
    depth = render_records(records, cfg, progress=True)
    npy.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_tmp(npy)
    np.save(tmp, depth)
    commit_tmp(tmp, npy)
    write_bytes_atomic(sha, digest.encode())
    return depth


def engine_set(folder: str | Path, cache: Path, *, log: Callable[[str], None] = print):
    """(records, manifest, EngineConfig, (S, H, W) depth, records digest) of a data-engine folder; the
    depth is re-rendered once and cached at `cache`.npy (its digest in `cache`.sha), keyed by the records'
    digest, so a cache of other records is never read."""
    man, ecfg = engine_config(folder)
    records = load_records(folder, config=(man, ecfg))
    digest = records_digest(records)
    depth = cached_depth(records, ecfg, cache, digest)
    log(f"{folder}: {len(records.scene)} images ({records.valid.sum()} candidates, {records.success.sum()} "
        "successes)")
    return records, man, ecfg, depth, digest


def validation_scenes(scenes) -> np.ndarray:
    """(S,) bool over the S scenes: True where the scene's object is a validation object
    (`gg.sim.objects.is_validation_object` of its name). All False where the set has none."""
    from gg.sim.objects import is_validation_object  # pylint: disable=import-outside-toplevel

    is_val = np.array([is_validation_object(o.name) for o in scenes.objects], bool)
    return is_val[np.asarray(scenes.object_index)]


def validation_mask(records) -> np.ndarray:
    """(R,) bool over the R record rows: `validation_scenes` of each row's scene."""
    return validation_scenes(records.scenes)[records.scene]


def split_rows(records, val_scenes: int):
    """(train rows, validation rows): by object (`validation_mask`); validation rows are pass-major, capped
    at val_scenes. Where `validation_mask` is all True or all False, the last object's rows are held out."""
    val = validation_mask(records)
    if val.all() or not val.any():  # tiny sets (ci): hold out the last object
        obj = records.scenes.object_index[records.scene]
        val = obj == obj.max()
    train_rows = np.flatnonzero(~val)
    val_rows = np.flatnonzero(val)[:val_scenes]
    return train_rows, val_rows


def render_nadir(scenes: Scenes, distance_m: float, camera=None, *, batch: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Each scene seen straight down from `distance_m` above its object's resting position.

    Args:
      scenes: S scenes. distance_m: camera height above the object's position, metres.
      camera: the intrinsics (`Camera`; default `Camera(distance_m=distance_m)`, 300 px, 40°).
    Returns:
      (depth (S, H, W) float32 z-depth in metres, poses (S, 4, 4) camera-to-world).
    """
    from gg.sim.render import make_depth_renderer  # pylint: disable=import-outside-toplevel

    camera = camera or Camera(distance_m=distance_m)
    n = len(scenes)
    views = np.tile(np.array([[distance_m, 90.0, 90.0]], np.float32), (n, 1))
    poses = np.asarray(view_poses(np.asarray(scenes.position, np.float32), views))
    render_fn = make_depth_renderer(scenes.objects, camera)
    depth = np.concatenate([np.asarray(render_fn(scenes.take(np.arange(s, min(s + batch, n))), poses[s:s + batch],
                                                 window_depth_m=distance_m)) for s in range(0, n, batch)])
    return depth, poses
