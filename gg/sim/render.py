"""Depth images of scenes by batched ray casting in JAX (and, optionally, MuJoCo C's `mj_multiRay`).

Each scene is its object's convex pieces (as triangles, posed by the scene) on the ground plane
z = 0. The object's triangles of every object in the library are padded to one common count with
degenerate triangles plus a mask, so scenes of different objects share one compiled program.

Method. Rays are cast in the camera frame with directions (x, y, 1) (z = 1, so the ray parameter
*is* the z-depth). For a ray through the camera centre, Möller–Trumbore's determinant and
barycentric numerators are linear in (x, y, 1): per triangle we precompute three 3-vectors and a
scalar, and a (pixel, triangle) test is three dot products, a reciprocal and four comparisons
(exactly the edge functions of a rasteriser, evaluated per pixel). The brute-force test over all
triangles is restricted to a fixed-size window of pixels that covers the projected bounding box
of every scene's object (found on the host from the posed vertices, so it is exact); the ground
plane is intersected analytically everywhere. Triangles are scanned in chunks to bound memory.

Conventions. Output is z-depth in metres, float32, (S, H, W). Surfaces nearer than `near` or
farther than `far` are not seen, and a pixel that sees nothing reads `camera.far` (as the thesis's
OpenGL depth buffer: with the ground plane in view this happens only for rays above the horizon
or beyond `far`). Both faces of a triangle are hit. The bins of the trial scene are not rendered.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from gg.sim.camera import Camera, camera_poses, intrinsics, pixel_rays, quat_to_mat
from gg.sim.types import Scenes, SimObject
from gg.types import GGError

__all__ = ["TriangleTable", "object_triangles", "render_depth", "make_depth_renderer", "render_window",
           "mujoco_ray_model", "render_depth_mujoco"]

_WINDOW_MULTIPLE = 16  # window sizes are rounded up to this, so nearby batches reuse one program


class TriangleTable(NamedTuple):
    """The object library as padded triangle soups (body frames, metres).

    triangles: (O, T, 3, 3) float32, triangle t of object o, its three vertices.
    mask: (O, T) bool, False for padding (degenerate all-zero triangles).
    radius: (O,) float32, largest vertex distance from the body origin (host-side culling).
    """

    triangles: np.ndarray
    mask: np.ndarray
    radius: np.ndarray


def object_triangles(objects: list[SimObject], *, multiple: int = 64) -> TriangleTable:
    """Stack the triangles of every object's convex pieces, padded to a common count.

    Args:
      objects: the object library (each a `SimObject` of convex pieces, body frame).
      multiple: the common triangle count is rounded up to a multiple of this (fewer recompiles).

    Returns:
      A `TriangleTable` of O = len(objects) objects.
    """
    if not objects:
        raise GGError("object_triangles needs at least one object")
    soups = []
    for obj in objects:
        tris = []
        for k, (verts, faces) in enumerate(obj.pieces):
            verts, faces = np.asarray(verts, np.float32), np.asarray(faces, np.int64)
            if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
                raise GGError(f"object {obj.name!r} piece {k}: need vertices (V, 3) and faces (F, 3), "
                              f"got {verts.shape} and {faces.shape}")
            if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
                raise GGError(f"object {obj.name!r} piece {k}: face index out of range of {len(verts)} vertices")
            if not np.all(np.isfinite(verts)):
                raise GGError(f"object {obj.name!r} piece {k}: vertices contain NaN or inf")
            tris.append(verts[faces])
        tris = np.concatenate(tris) if tris else np.zeros((0, 3, 3), np.float32)
        if len(tris) == 0:
            raise GGError(f"object {obj.name!r} has no triangles")
        soups.append(tris)
    n_max = max(len(t) for t in soups)
    n_pad = int(math.ceil(n_max / multiple) * multiple)
    table = np.zeros((len(objects), n_pad, 3, 3), np.float32)
    mask = np.zeros((len(objects), n_pad), bool)
    for i, tris in enumerate(soups):
        table[i, :len(tris)] = tris
        mask[i, :len(tris)] = True
    radius = np.array([np.linalg.norm(t.reshape(-1, 3), axis=1).max() for t in soups], np.float32)
    return TriangleTable(table, mask, radius)


# --------------------------------------------------------------------------------------------
# One scene, traceable.

def _triangle_coefficients(tris_cam: jax.Array) -> tuple[jax.Array, ...]:
    # Möller–Trumbore with the ray origin at 0 and direction d = (x, y, 1):
    # det = d·(e2×e1), u·det = d·(e2×s), v·det = d·(s×e1), t·det = e2·(s×e1), with s = -v0.
    v0, v1, v2 = tris_cam[:, 0], tris_cam[:, 1], tris_cam[:, 2]
    e1, e2, s = v1 - v0, v2 - v0, -v0
    q = jnp.cross(s, e1)
    return jnp.cross(e2, e1), jnp.cross(e2, s), q, jnp.sum(e2 * q, axis=-1)


def _nearest_hit(x: jax.Array, y: jax.Array, tris_cam: jax.Array, mask: jax.Array, near: float,
                 chunk: int) -> jax.Array:
    """(P,) z-depth of the nearest triangle hit by the rays (x, y, 1), inf where none."""
    n_tri = tris_cam.shape[0]
    chunk = min(chunk, n_tri)
    n_chunks = -(-n_tri // chunk)
    pad = n_chunks * chunk - n_tri
    tris_cam = jnp.pad(tris_cam, ((0, pad), (0, 0), (0, 0)))
    mask = jnp.pad(mask, (0, pad))
    coeffs = _triangle_coefficients(tris_cam)
    coeffs = jax.tree.map(lambda c: c.reshape((n_chunks, chunk) + c.shape[1:]), coeffs)
    mask = mask.reshape(n_chunks, chunk)
    xc, yc = x[:, None], y[:, None]

    def step(best, chunk_data):
        (n, a, q, k), m = chunk_data
        det = xc * n[:, 0] + yc * n[:, 1] + n[:, 2]
        ok = m & (det != 0)
        inv = 1.0 / jnp.where(ok, det, 1.0)
        u = (xc * a[:, 0] + yc * a[:, 1] + a[:, 2]) * inv
        v = (xc * q[:, 0] + yc * q[:, 1] + q[:, 2]) * inv
        t = k * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= near)
        return jnp.minimum(best, jnp.min(jnp.where(hit, t, jnp.inf), axis=1)), None

    best, _ = lax.scan(step, jnp.full(x.shape, jnp.inf, jnp.float32), (coeffs, mask))
    return best


def render_window(triangles: jax.Array, mask: jax.Array, position: jax.Array, quaternion: jax.Array,
                  cam_to_world: jax.Array, window_origin: jax.Array, *, camera: Camera,
                  window: tuple[int, int], chunk: int = 256) -> jax.Array:
    """z-depth image of one scene (object + ground plane z = 0); traceable, vmap over scenes.

    Args:
      triangles: (T, 3, 3) float32, the object's triangles in its body frame, metres.
      mask: (T,) bool, False for padding triangles.
      position: (3,) the body origin in the world, metres.
      quaternion: (4,) the body orientation (w, x, y, z).
      cam_to_world: (4, 4) the camera's pose (OpenCV camera frame -> world).
      window_origin: (2,) int32 (row, col) of the window's top-left pixel; the window must
        contain every pixel the object can cover (the caller guarantees it).
      camera: the camera (static).
      window: (h, w) window size in pixels (static), at most the image size.
      chunk: triangles per scan step (static; bounds memory to window pixels × chunk).

    Returns:
      (H, W) float32 z-depth, metres; `camera.far` where nothing lies within [near, far].
    """
    rot_c, pos_c = cam_to_world[:3, :3], cam_to_world[:3, 3]
    rays = pixel_rays(camera)  # (H, W, 3), camera frame, z = 1
    # Ground plane, analytically: camera centre + t·(R d) reaches z = 0 at t = -c_z / (R d)_z.
    dz = rays @ rot_c[2]
    ground = jnp.where(dz < 0, -pos_c[2] / jnp.where(dz < 0, dz, -1.0), jnp.inf)
    ground = jnp.where((ground >= camera.near) & (pos_c[2] > 0), ground, jnp.inf)

    # Object triangles in the camera frame: p_cam = R_c^T (R_o v + t_o - c).
    rot_o = quat_to_mat(quaternion)
    world = triangles @ rot_o.T + position
    tris_cam = (world - pos_c) @ rot_c
    wh, ww = window
    win_rays = lax.dynamic_slice(rays, (window_origin[0], window_origin[1], 0), (wh, ww, 3)).reshape(-1, 3)
    obj = _nearest_hit(win_rays[:, 0], win_rays[:, 1], tris_cam, mask, camera.near, chunk).reshape(wh, ww)
    win_ground = lax.dynamic_slice(ground, (window_origin[0], window_origin[1]), (wh, ww))
    depth = lax.dynamic_update_slice(ground, jnp.minimum(obj, win_ground), (window_origin[0], window_origin[1]))
    return jnp.where(depth <= camera.far, depth, camera.far).astype(jnp.float32)


@functools.partial(jax.jit, static_argnames=("camera", "window", "chunk", "scene_batch"))
def _render_batch(triangles, mask, object_index, position, quaternion, cam_to_world, window_origin, *,
                  camera, window, chunk, scene_batch):
    def one(args):
        index, pos, quat, pose, origin = args
        return render_window(triangles[index], mask[index], pos, quat, pose, origin, camera=camera,
                             window=window, chunk=chunk)

    xs = (object_index, position, quaternion, cam_to_world, window_origin)
    return lax.map(one, xs, batch_size=min(scene_batch, object_index.shape[0]))


# --------------------------------------------------------------------------------------------
# Host side: windows, validation, the public entry point.

def _windows(table: TriangleTable, object_index: np.ndarray, position: np.ndarray, quaternion: np.ndarray,
             poses: np.ndarray, camera: Camera,
             window_depth_m: float | None = None) -> tuple[tuple[int, int], np.ndarray]:
    """Window size (static) and per-scene origins covering each object's projected bounding box."""
    h, w = camera.shape
    k = intrinsics(camera)
    q = quaternion / np.linalg.norm(quaternion, axis=1, keepdims=True)
    rot = np.asarray(jax.vmap(quat_to_mat)(jnp.asarray(q, jnp.float32)), np.float64)
    lo, hi = [], []
    for s, o in enumerate(object_index):
        verts = table.triangles[o][table.mask[o]].reshape(-1, 3).astype(np.float64)
        world = verts @ rot[s].T + position[s]
        cam = (world - poses[s, :3, 3]) @ poses[s, :3, :3]
        if cam[:, 2].min() <= camera.near * 0.5:  # the object reaches behind the camera: no safe box
            return (h, w), np.zeros((len(object_index), 2), np.int32)
        rows = k.fy * cam[:, 1] / cam[:, 2] + k.cy
        cols = k.fx * cam[:, 0] / cam[:, 2] + k.cx
        lo.append([rows.min(), cols.min()])
        hi.append([rows.max(), cols.max()])
    lo = np.floor(np.array(lo)) - 1
    hi = np.ceil(np.array(hi)) + 1
    lo = np.clip(lo, 0, [h - 1, w - 1])
    hi = np.clip(hi, 0, [h - 1, w - 1])
    size = np.maximum(hi - lo + 1, 1).max(axis=0)
    # So that batches of new poses reuse one program, the window is at least the on-axis image of
    # the library's largest bounding sphere at the nearest scene's depth (2 f r / (z - r)); for a
    # camera aimed at each object (target="object") that bound does not change between calls.
    depth = np.einsum("si,sij->sj", position - poses[:, :3, 3], poses[:, :3, :3])[:, 2]
    nearest = float(depth.min()) if window_depth_m is None else min(float(window_depth_m), float(depth.min()))
    r = float(table.radius.max())
    if nearest > 2 * r:
        bound = 2 * k.fx * r / (nearest - r) + 3
        size = np.maximum(size, np.ceil(bound))
    wh, ww = (int(min(math.ceil(s / _WINDOW_MULTIPLE) * _WINDOW_MULTIPLE, n)) for s, n in zip(size, (h, w)))
    # Centre the window on each object's box, inside the image.
    centre_lo = lo - np.floor(([wh, ww] - (hi - lo + 1)) / 2)
    origin = np.clip(centre_lo, 0, [h - wh, w - ww]).astype(np.int32)
    return (wh, ww), origin


def _check_scenes(scenes: Scenes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(scenes)
    if n == 0:
        raise GGError("render_depth got no scenes (S = 0)")
    index = np.asarray(scenes.object_index).astype(np.int64).reshape(-1)
    position = np.asarray(scenes.position, np.float64)
    quaternion = np.asarray(scenes.quaternion, np.float64)
    if position.shape != (n, 3) or quaternion.shape != (n, 4):
        raise GGError(f"scenes need position (S, 3) and quaternion (S, 4) for S = {n}, "
                      f"got {position.shape} and {quaternion.shape}")
    if index.min() < 0 or index.max() >= len(scenes.objects):
        raise GGError(f"scenes.object_index out of range of {len(scenes.objects)} objects")
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion))):
        raise GGError("scene poses contain NaN or inf")
    if np.any(np.linalg.norm(quaternion, axis=1) < 1e-6):
        raise GGError("scenes.quaternion has a zero quaternion")
    return index, position, quaternion


def make_depth_renderer(objects: list[SimObject], camera: Camera, *, chunk: int = 256, scene_batch: int = 64):
    """A depth renderer for scenes of `objects`: the triangle table is built and sent to the device once.

    Args:
      objects: the object library the scenes index into.
      camera: the camera (static: one compiled program per camera and window size).
      chunk: triangles per scan step.
      scene_batch: scenes rendered together (vmap) per `lax.map` step; bounds memory to
        scene_batch × window pixels × chunk.

    Returns:
      `render_fn(scenes, poses=None, window_depth_m=None) -> (S, H, W) jax.Array` float32 z-depth,
      metres. `poses` (S, 4, 4) camera-to-world transforms replace the camera's own placement
      (per-scene viewpoints; the intrinsics stay the camera's); `window_depth_m`, the nearest
      object depth the caller will pass, fixes the render window's size across calls (one compile).
    """
    table = object_triangles(objects)
    triangles, mask = jnp.asarray(table.triangles), jnp.asarray(table.mask)

    def render_fn(scenes: Scenes, poses: np.ndarray | None = None, window_depth_m: float | None = None) -> jax.Array:
        index, position, quaternion = _check_scenes(scenes)
        if len(scenes.objects) != len(objects):
            raise GGError(f"scenes index {len(scenes.objects)} objects, the renderer was made for {len(objects)}")
        if poses is None:
            poses = camera_poses(scenes, camera)
        poses = np.asarray(poses, np.float32)
        if poses.shape != (len(scenes), 4, 4) or not np.all(np.isfinite(poses)):
            raise GGError(f"poses must be finite (S, 4, 4) = ({len(scenes)}, 4, 4) camera-to-world transforms, "
                          f"got shape {poses.shape}")
        window, origin = _windows(table, index, position, quaternion, poses.astype(np.float64), camera,
                                  window_depth_m)
        return _render_batch(triangles, mask, jnp.asarray(index, jnp.int32), jnp.asarray(position, jnp.float32),
                             jnp.asarray(quaternion, jnp.float32), jnp.asarray(poses), jnp.asarray(origin),
                             camera=camera, window=window, chunk=chunk, scene_batch=scene_batch)

    return render_fn


def render_depth(scenes: Scenes, camera: Camera, *, backend: str = "jax", chunk: int = 256,
                 scene_batch: int = 64) -> np.ndarray:
    """Render each scene's z-depth image.

    Args:
      scenes: S scenes (one object each on the ground plane z = 0).
      camera: the camera; with target="object" it aims at each scene's object position.
      backend: "jax" (batched ray casting, jitted; GPU if available) or "mujoco" (MuJoCo C's
        `mj_multiRay` on the CPU, one scene at a time).
      chunk, scene_batch: memory bounds of the JAX renderer (see `make_depth_renderer`).

    Returns:
      (S, H, W) float32 z-depth, metres; `camera.far` where nothing is seen.
    """
    if backend == "jax":
        return np.asarray(make_depth_renderer(scenes.objects, camera, chunk=chunk, scene_batch=scene_batch)(scenes))
    if backend == "mujoco":
        return render_depth_mujoco(scenes, camera)
    raise GGError(f"render_depth backend must be 'jax' or 'mujoco', got {backend!r}")


# --------------------------------------------------------------------------------------------
# MuJoCo C backend (fast CPU path and the cross-check of the JAX renderer).

def _fmt(a: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in np.asarray(a).ravel())


def mujoco_ray_model(obj: SimObject):
    """An `mujoco.MjModel` for ray casting: the ground plane z = 0 and `obj`'s pieces as mesh geoms
    on a mocap body (named "object"), so a scene's pose is `data.mocap_pos/quat`."""
    import mujoco

    assets, geoms = [], []
    for k, (verts, faces) in enumerate(obj.pieces):
        face = " ".join(str(int(i)) for i in np.asarray(faces).ravel())
        assets.append(f'<mesh name="piece{k}" vertex="{_fmt(verts)}" face="{face}" inertia="shell"/>')
        geoms.append(f'<geom type="mesh" mesh="piece{k}" mass="0.01"/>')
    xml = f"""
    <mujoco>
      <asset><material name="m"/>{''.join(assets)}</asset>
      <worldbody>
        <geom name="ground" type="plane" size="0 0 1" material="m"/>
        <body name="object" mocap="true">{''.join(geoms)}</body>
      </worldbody>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _multi_ray(model, data, origin: np.ndarray, vec: np.ndarray, cutoff: float) -> np.ndarray:
    import mujoco

    n = len(vec)
    geomid = np.zeros(n, np.int32)
    dist = np.zeros(n, np.float64)
    vec = np.ascontiguousarray(vec, np.float64).reshape(-1)
    try:  # mujoco >= 3.3 adds a `normal` output
        mujoco.mj_multiRay(model, data, origin, vec, None, 1, -1, geomid, dist, None, n, cutoff)
    except TypeError:
        mujoco.mj_multiRay(model, data, origin, vec, None, 1, -1, geomid, dist, n, cutoff)
    return np.where(geomid >= 0, dist, np.inf)


def render_depth_mujoco(scenes: Scenes, camera: Camera) -> np.ndarray:
    """z-depth of each scene by MuJoCo C's `mj_multiRay` (CPU, float64 inside): see `render_depth`."""
    import mujoco

    index, position, quaternion = _check_scenes(scenes)
    poses = camera_poses(scenes, camera).astype(np.float64)
    rays = np.asarray(pixel_rays(camera), np.float64).reshape(-1, 3)
    models = {}
    out = np.empty((len(index),) + camera.shape, np.float32)
    for s, o in enumerate(index):
        if o not in models:
            model = mujoco_ray_model(scenes.objects[o])
            models[o] = (model, mujoco.MjData(model))
        model, data = models[o]
        data.mocap_pos[0] = position[s]
        data.mocap_quat[0] = quaternion[s] / np.linalg.norm(quaternion[s])
        mujoco.mj_kinematics(model, data)
        # Ray directions (x, y, 1) in the camera frame: MuJoCo's distance is in units of `vec`,
        # so it is the z-depth directly.
        vec = rays @ poses[s, :3, :3].T
        depth = _multi_ray(model, data, poses[s, :3, 3].copy(), vec, camera.far * 10.0)
        depth = np.where((depth >= camera.near) & (depth <= camera.far), depth, camera.far)
        out[s] = depth.reshape(camera.shape)
    return out
