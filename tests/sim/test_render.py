"""Depth rendering: hand-derived depths, agreement with MuJoCo C's ray caster, batching, windows."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from gg.sim import render
from gg.sim.camera import Camera, camera_poses, depth_to_points, intrinsics
from gg.sim.types import Scenes, SimObject
from gg.types import GGError


def box_object(extents=(0.1, 0.06, 0.04)) -> SimObject:
    mesh = trimesh.creation.box(extents=extents)
    return SimObject("box", ((np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)),), 0.1)


def tetra_pair_object() -> SimObject:
    """Two tetrahedra side by side (two convex pieces), body origin at their common centroid."""
    tet = np.array([[0, 0, 0], [0.08, 0, 0], [0, 0.08, 0], [0, 0, 0.08]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    a, b = tet - [0.06, 0.02, 0.02], tet + [0.0, -0.02, -0.02]
    return SimObject("tetra_pair", ((a.astype(np.float32), faces), (b.astype(np.float32), faces)), 0.1)


@pytest.fixture(scope="module")
def scenes() -> Scenes:
    objects = [box_object(), tetra_pair_object()]
    quat = np.array([[1, 0, 0, 0], [0.9, 0.1, 0.3, 0.2], [0.8, 0, 0, 0.6], [0.7, 0.5, -0.3, 0.1]])
    return Scenes(objects=objects, object_index=np.array([0, 1, 0, 1]),
                  position=np.array([[0, 0, 0.02], [0.05, 0.02, 0.04], [0.1, -0.1, 0.02], [-0.05, 0.08, 0.05]]),
                  quaternion=quat / np.linalg.norm(quat, axis=1, keepdims=True), seed=np.arange(4))


@pytest.mark.parametrize("elevation", [90.0, 30.0])
def test_agrees_with_mujoco_mj_multiray(scenes, elevation):
    # A non-square image catches swapped H/W; both renderers see the same posed pieces + plane.
    cam = Camera(elevation_deg=elevation, height=72, width=88, fov_y_deg=12.0)
    depth_jax = render.render_depth(scenes, cam)
    depth_mj = render.render_depth(scenes, cam, backend="mujoco")
    assert depth_jax.shape == depth_mj.shape == (4, 72, 88) and depth_jax.dtype == np.float32
    err = np.abs(depth_jax - depth_mj)
    # Pixels whose ray grazes an edge may hit in one engine and miss in the other.
    assert np.mean(err < 1e-5) > 0.999, f"max error {err.max():.3g} m"
    object_px = depth_mj < depth_mj.max(axis=(1, 2), keepdims=True) - 5e-3
    assert object_px.sum(axis=(1, 2)).min() > 100  # the test really sees the objects
    assert np.median(err[object_px]) < 1e-6


def test_nadir_box_hand_derived():
    # Fixed target at the origin: camera at (0, 0, 1.5) looking down. A 0.1 × 0.06 × 0.04 box resting
    # at the origin: top face at z = 0.04, so its z-depth is 1.46; the ground's z-depth is 1.5 everywhere.
    cam = Camera(target=(0.0, 0.0, 0.0), height=101, width=121, fov_y_deg=10.0)
    sc = Scenes([box_object()], np.array([0]), np.array([[0.0, 0.0, 0.02]]), np.array([[1.0, 0, 0, 0]]),
                np.array([0]))
    depth = render.render_depth(sc, cam)[0]
    assert depth[50, 60] == pytest.approx(1.46, abs=1e-6)
    assert depth[0, 0] == pytest.approx(1.5, abs=1e-6) and depth[-1, -1] == pytest.approx(1.5, abs=1e-6)
    top = np.abs(depth - 1.46) < 1e-5
    assert np.all((np.abs(depth - 1.5) < 1e-5) | top)  # nadir: no side faces visible... only top and ground
    # Footprint: f = 50.5 / tan 5° = 577.2 px, so the top face spans 0.1·f/1.46 = 39.5 px along world x
    # (image columns: right = -x at the nadir) and 0.06·f/1.46 = 23.7 px along world y (rows).
    f = intrinsics(cam).fx
    rows, cols = np.nonzero(top)
    assert cols.max() - cols.min() + 1 == pytest.approx(0.1 * f / 1.46, abs=1.0)
    assert rows.max() - rows.min() + 1 == pytest.approx(0.06 * f / 1.46, abs=1.0)
    assert top.sum() == pytest.approx((0.1 * f / 1.46) * (0.06 * f / 1.46), rel=0.06)
    # Moving the box to +x moves it to the left of the image (image right = world -x).
    sc.position[0, 0] = 0.03
    moved = np.abs(render.render_depth(sc, cam)[0] - 1.46) < 1e-5
    assert np.nonzero(moved)[1].mean() == pytest.approx(cols.mean() - 0.03 * f / 1.46, abs=0.5)


def test_window_equals_full_image(scenes):
    cam = Camera(elevation_deg=45.0, height=64, width=64, fov_y_deg=15.0)
    table = render.object_triangles(scenes.objects)
    poses = camera_poses(scenes, cam)
    window, origin = render._windows(table, np.asarray(scenes.object_index), scenes.position, scenes.quaternion,
                                     poses.astype(np.float64), cam)
    assert window[0] < 64 and window[1] < 64  # the test exercises a real crop
    args = (jnp.asarray(table.triangles), jnp.asarray(table.mask), jnp.asarray(scenes.object_index, jnp.int32),
            jnp.asarray(scenes.position, jnp.float32), jnp.asarray(scenes.quaternion, jnp.float32), jnp.asarray(poses))
    full = render._render_batch(*args, jnp.zeros((4, 2), jnp.int32), camera=cam, window=(64, 64), chunk=7,
                                scene_batch=3)
    np.testing.assert_array_equal(np.asarray(full), render.render_depth(scenes, cam))


def test_one_compile_serves_different_objects_and_poses(scenes):
    cam = Camera(elevation_deg=60.0, height=32, width=32)
    render_fn = render.make_depth_renderer(scenes.objects, cam)
    first = np.asarray(render_fn(scenes))
    n = render._render_batch._cache_size()
    moved = Scenes(scenes.objects, scenes.object_index[::-1].copy(), scenes.position + [0.01, 0.0, 0.0],
                   scenes.quaternion[::-1].copy(), scenes.seed)
    second = np.asarray(render_fn(moved))
    assert render._render_batch._cache_size() == n
    assert not np.allclose(first, second)


def test_far_where_nothing_is_seen_and_points_lie_on_surfaces(scenes):
    # 10° elevation with a 40° FoV: the upper rows look above the horizon.
    cam = Camera(elevation_deg=10.0, height=40, width=40)
    depth = render.render_depth(scenes, cam)
    assert np.all(depth[:, 0] == cam.far)
    # Back-projected ground pixels lie on z = 0; object pixels inside the box's bounding sphere.
    cam = Camera(elevation_deg=60.0, height=48, width=48, fov_y_deg=10.0)
    depth = render.render_depth(scenes, cam)
    pose = camera_poses(scenes, cam)[0]
    points, valid = depth_to_points(depth[0], intrinsics(cam), pose, far=cam.far)
    points, valid = np.asarray(points), np.asarray(valid)
    assert valid.all()
    on_ground = np.abs(points[:, 2]) < 1e-5
    on_box = np.linalg.norm(points - scenes.position[0], axis=1) <= math.sqrt(0.05**2 + 0.03**2 + 0.02**2) + 1e-5
    assert np.all(on_ground | on_box) and on_box.sum() > 50 and on_ground.sum() > 50


def test_bad_input():
    cam = Camera(height=8, width=8)
    empty = Scenes([box_object()], np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, int))
    with pytest.raises(GGError, match="no scenes"):
        render.render_depth(empty, cam)
    bad = Scenes([box_object()], np.array([1]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(1, int))
    with pytest.raises(GGError, match="out of range"):
        render.render_depth(bad, cam)
    with pytest.raises(GGError, match="backend"):
        render.render_depth(bad, cam, backend="opengl")
    broken = SimObject("broken", ((np.zeros((3, 3), np.float32), np.array([[0, 1, 5]], np.int32)),), 0.1)
    with pytest.raises(GGError, match="face index"):
        render.object_triangles([broken])
