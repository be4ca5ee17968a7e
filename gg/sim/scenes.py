"""Scene generation (drop and settle) and the scenes HDF5 file.

A scene is one object resting on the ground plane. `make_scenes` drops each object with a
random orientation (uniform on SO(3), drawn from the scene's seed) from a height equal to its
largest extent (raised further if a vertex would start below the ground), simulates it in the
trial physics (gg.sim.mjcf, without the gripper) with MuJoCo C until it rests, and rejects it
when it does not rest within `max_time`, leaves the `max_radius` disc around the origin,
sinks below the ground or goes non-finite; a rejected drop is retried with the next seed.

Seeds: scene j of object i, attempt a, uses seed = bits(fold_in(fold_in(fold_in(key, i), j),
a)), a uint32 stored with the scene, so a stored scene can be regenerated.

HDF5 layout (`save_scenes` / `load_scenes`):
    /objects/<k>/piece_<p>/vertices (V, 3) f32, faces (F, 3) i32; attrs name, source,
        mesh_hash, mass, notes, n_pieces
    /scenes/object_index (S,) i64, position (S, 3) f64, quaternion (S, 4) f64 (wxyz),
        seed (S,) i64, object_name (S,) str, mesh_hash (S,) str
    /depth/<camera> (S, H, W) f32, metres (if present)
    attrs: settings (JSON), format "gg.scenes/1"
Writes go to a temporary file of their own beside `<path>` (`gg.io.unique_tmp`) and are moved into
place with os.replace.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence

import h5py
import jax
import mujoco
import numpy as np

from gg.io import commit_tmp, unique_tmp
from gg.sim import mjcf
from gg.sim.mjcf import DEFAULT_WORLD, WorldSpec
from gg.sim.types import Scenes, SimObject
from gg.types import GGError

FORMAT = "gg.scenes/1"


def scene_seed(key: jax.Array, object_i: int, scene_j: int, attempt: int) -> int:
    """The uint32 seed of scene j of object i at attempt a (see the module docstring)."""
    k = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, object_i), scene_j), attempt)
    return int(jax.random.bits(k, (), np.uint32))


def drop_pose(obj: SimObject, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion (4,) wxyz) of a drop: random orientation, COM at the extent."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q *= np.sign(q[0]) or 1.0
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    verts = np.concatenate([v for v, _ in obj.pieces]).astype(np.float64)
    low = (verts @ mat.reshape(3, 3).T)[:, 2].min()
    z = max(obj.extent, -low + 0.005)
    return np.array([0.0, 0.0, z]), q


def _settle(
    m: mujoco.MjModel, poses: list[tuple[np.ndarray, np.ndarray]], *, max_time, lin_tol, ang_tol,
    chunk_time, nthread,
):
    """Drops and settles objects in MuJoCo C; returns final (pos, quat) and a rested flag."""
    from mujoco import rollout  # pylint: disable=import-outside-toplevel

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    d = mujoco.MjData(m)
    states = np.empty((len(poses), nstate))
    for i, (p, q) in enumerate(poses):
        mujoco.mj_resetData(m, d)
        d.qpos[:3], d.qpos[3:7] = p, q
        mujoco.mj_getState(m, d, states[i], spec)
    chunk = max(1, int(round(chunk_time / m.opt.timestep)))
    window = max(1, chunk // 4)
    rested = np.zeros(len(poses), bool)
    active = np.arange(len(poses))
    t = 0.0
    with rollout.Rollout(nthread=nthread) as pool:
        datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
        while len(active) and t < max_time:
            traj, _ = pool.rollout(m, datas, states[active], nstep=chunk)
            states[active] = traj[:, -1]
            qvel = traj[:, -window:, 1 + m.nq: 1 + m.nq + 6]
            lin = np.linalg.norm(qvel[..., :3], axis=-1).max(1)
            ang = np.linalg.norm(qvel[..., 3:], axis=-1).max(1)
            done = (lin < lin_tol) & (ang < ang_tol)
            rested[active[done]] = True
            bad = ~np.isfinite(traj[:, -1]).all(1)
            active = active[~done & ~bad]
            t += chunk * m.opt.timestep
    pos = states[:, 1:4]
    quat = states[:, 4:8] / np.linalg.norm(states[:, 4:8], axis=1, keepdims=True)
    return pos, quat, rested & np.isfinite(states).all(1)


def _generate_object(obj, i, n, key, world, settings, nthread):
    m = mjcf.build_model(obj, world=world, with_gripper=False)
    out_pos = []  # (scene j, position, quaternion, seed) of each settled drop
    attempts = {j: 0 for j in range(n)}
    pending = list(range(n))
    while pending:
        seeds = [scene_seed(key, i, j, attempts[j]) for j in pending]
        poses = [drop_pose(obj, s) for s in seeds]
        pos, quat, ok = _settle(
            m, poses, max_time=settings["max_time"], lin_tol=settings["lin_tol"],
            ang_tol=settings["ang_tol"], chunk_time=settings["chunk_time"], nthread=nthread,
        )
        ok &= np.linalg.norm(pos[:, :2], axis=1) < settings["max_radius"]
        ok &= pos[:, 2] > 0.0
        still = []
        for k, j in enumerate(pending):
            if ok[k]:
                out_pos.append((j, pos[k], quat[k], seeds[k]))
            else:
                attempts[j] += 1
                if attempts[j] >= settings["max_attempts"]:
                    raise GGError(
                        f"object {obj.name}: scene {j} did not come to rest in {settings['max_attempts']} drops"
                    )
                still.append(j)
        pending = still
    out_pos.sort(key=lambda x: x[0])
    return (
        np.stack([p for _, p, _, _ in out_pos]),
        np.stack([q for _, _, q, _ in out_pos]),
        np.array([s for _, _, _, s in out_pos], np.int64),
    )


@dataclasses.dataclass(frozen=True)
class DropSpec:
    """When a drop counts as a resting scene (see the module docstring).

    max_time: s of simulated time before a drop counts as unstable.
    lin_tol, ang_tol: rest thresholds on the object's speed (m/s) and angular speed (rad/s), held
      over the last quarter of a 0.4 s chunk.
    max_radius: m, a scene must rest within this distance of the origin.
    max_attempts: drops per scene before giving up (GGError).
    """

    max_time: float = 5.0
    lin_tol: float = 0.005
    ang_tol: float = 0.05
    max_radius: float = 0.5
    max_attempts: int = 20


def scene_settings(n_per_object: int, key: jax.Array, *, world: WorldSpec = DEFAULT_WORLD,
                   drop: DropSpec = DropSpec()) -> dict:
    """What identifies a scene set besides its objects: the `Scenes.settings` that make_scenes
    stores with these arguments (see make_scenes), in the JSON form they take in the file, so a
    stored set can be compared with `==`."""
    settings = dict(
        drop_height="largest extent (raised so no vertex starts below z=0)",
        max_time=drop.max_time, lin_tol=drop.lin_tol, ang_tol=drop.ang_tol, max_radius=drop.max_radius,
        max_attempts=drop.max_attempts, chunk_time=0.4, n_per_object=n_per_object,
        world=world.to_dict(), key_data=np.asarray(jax.random.key_data(key)).tolist(),
    )
    return json.loads(json.dumps(settings))


def make_scenes(objects: Sequence[SimObject], n_per_object: int, key: jax.Array, *, backend: str = "c",
                world: WorldSpec = DEFAULT_WORLD, drop: DropSpec = DropSpec(), out: str | None = None,
                nthread: int | None = None) -> Scenes:
    """Drops every object `n_per_object` times and keeps the resting poses.

    Args:
        objects: object library (list of SimObject).
        n_per_object: scenes per object (thesis: 5).
        key: PRNG key (per-scene seeds derive from it; see the module docstring).
        backend: "c" (MuJoCo C rollout; the only one implemented for scene generation).
        world: physics (must match the trials' physics so scenes stay at rest there).
        drop: when a drop rests (`DropSpec`).
        out: optional HDF5 path; each finished object is appended (atomic rewrite), and on
            restart objects already in the file (same mesh hash, same settings) are skipped.
        nthread: threads (default os.cpu_count()).

    Returns:
        Scenes with S = len(objects) * n_per_object, grouped by object.
    """
    if backend != "c":
        raise GGError(f"scene generation supports backend='c' only, got {backend!r}")
    if n_per_object < 1:
        raise GGError(f"n_per_object must be >= 1, got {n_per_object}")
    if not objects:
        raise GGError("make_scenes needs at least one object")
    nthread = nthread or os.cpu_count() or 1
    settings = scene_settings(n_per_object, key, world=world, drop=drop)
    done: dict[str, tuple] = {}
    if out is not None and os.path.exists(out):
        prev = load_scenes(out)
        same = prev.settings == settings
        if same:
            for k, o in enumerate(prev.objects):
                sel = prev.object_index == k
                done[o.mesh_hash] = (prev.position[sel], prev.quaternion[sel], prev.seed[sel])
    pos, quat, seed, index = [], [], [], []
    for i, obj in enumerate(objects):
        if obj.mesh_hash in done and len(done[obj.mesh_hash][0]) == n_per_object:
            p, q, s = done[obj.mesh_hash]
        else:
            p, q, s = _generate_object(obj, i, n_per_object, key, world, settings, nthread)
        pos.append(p)
        quat.append(q)
        seed.append(s)
        index.append(np.full(n_per_object, i))
        if out is not None:
            partial = Scenes(
                list(objects[: i + 1]), np.concatenate(index), np.concatenate(pos),
                np.concatenate(quat), np.concatenate(seed), settings,
            )
            save_scenes(out, partial)
    return Scenes(
        list(objects), np.concatenate(index), np.concatenate(pos), np.concatenate(quat),
        np.concatenate(seed), settings,
    )


def save_scenes(path: str, scenes: Scenes) -> None:
    """Writes `scenes` (with their objects' geometry and depth images) to HDF5, atomically.

    The file is written under a temporary name unique to this process and call, in the same
    folder, then moved into place with os.replace: a reader sees the old file or the new one,
    and two writers never write into one temporary file (the last replace wins).
    """
    tmp = str(unique_tmp(os.path.abspath(path)))
    try:
        _write_scenes(tmp, scenes)
        commit_tmp(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write_scenes(tmp: str, scenes: Scenes) -> None:
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["settings"] = json.dumps(scenes.settings)
        g = f.create_group("objects")
        for k, o in enumerate(scenes.objects):
            go = g.create_group(str(k))
            for a in ("name", "source", "mesh_hash", "notes"):
                go.attrs[a] = getattr(o, a)
            go.attrs["mass"] = o.mass
            go.attrs["n_pieces"] = len(o.pieces)
            for p, (v, fc) in enumerate(o.pieces):
                gp = go.create_group(f"piece_{p}")
                gp.create_dataset("vertices", data=np.asarray(v, np.float32))
                gp.create_dataset("faces", data=np.asarray(fc, np.int32))
        s = f.create_group("scenes")
        idx = np.asarray(scenes.object_index, np.int64)
        s.create_dataset("object_index", data=idx)
        s.create_dataset("position", data=np.asarray(scenes.position, np.float64))
        s.create_dataset("quaternion", data=np.asarray(scenes.quaternion, np.float64))
        s.create_dataset("seed", data=np.asarray(scenes.seed, np.int64))
        s.create_dataset("object_name", data=np.array([scenes.objects[i].name for i in idx], dtype=h5py.string_dtype()))
        s.create_dataset("mesh_hash",
                         data=np.array([scenes.objects[i].mesh_hash for i in idx], dtype=h5py.string_dtype()))
        if scenes.depth:
            dg = f.create_group("depth")
            for cam, img in scenes.depth.items():
                dg.create_dataset(cam, data=np.asarray(img, np.float32), compression="gzip", compression_opts=4)


def load_scenes(path: str) -> Scenes:
    """Reads a scenes HDF5 file written by save_scenes (objects included)."""
    if not os.path.exists(path):
        raise GGError(f"scenes file {path} missing")
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise GGError(f"{path} is not a {FORMAT} file")
        objects = []
        for k in range(len(f["objects"])):
            go = f["objects"][str(k)]
            pieces = tuple(
                (go[f"piece_{p}"]["vertices"][()], go[f"piece_{p}"]["faces"][()])
                for p in range(int(go.attrs["n_pieces"]))
            )
            objects.append(
                SimObject(
                    name=str(go.attrs["name"]), pieces=pieces, mass=float(go.attrs["mass"]),
                    source=str(go.attrs["source"]), mesh_hash=str(go.attrs["mesh_hash"]),
                    notes=str(go.attrs["notes"]),
                )
            )
        s = f["scenes"]
        depth = {cam: f["depth"][cam][()] for cam in f["depth"]} if "depth" in f else {}
        return Scenes(
            objects, s["object_index"][()], s["position"][()], s["quaternion"][()], s["seed"][()],
            json.loads(f.attrs["settings"]), depth,
        )
