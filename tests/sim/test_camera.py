"""Cameras: intrinsics, poses (OpenCV frame, well defined at the nadir), back-projection."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from gg.sim.camera import (Camera, camera_pose, depth_to_points, intrinsics, pixel_rays, project_points,
                           quat_to_mat)
from gg.types import GGError


def test_intrinsics_match_the_thesis_focal_lengths():
    # f = (H/2) / tan(20°): 150 / 0.363970 = 412.12 px, 250 / 0.363970 = 686.87 px (docs/original_code.md §7).
    k = intrinsics(Camera())
    assert k.fx == pytest.approx(412.12, abs=5e-3) and k.fy == k.fx
    assert (k.cx, k.cy) == (149.5, 149.5)
    assert intrinsics(Camera(height=500, width=500)).fx == pytest.approx(686.87, abs=1e-2)
    k = intrinsics(Camera(height=40, width=60))
    assert (k.cx, k.cy) == (29.5, 19.5)


@pytest.mark.parametrize("elevation", [30.0, 45.0, 60.0, 90.0])
def test_pose_is_a_look_at_in_the_opencv_frame(elevation):
    target = np.array([0.05, -0.02, 0.03], np.float32)
    cam = Camera(elevation_deg=elevation)
    pose = np.asarray(camera_pose(cam, target), np.float64)
    rot, pos = pose[:3, :3], pose[:3, 3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-6)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-6)
    e = math.radians(elevation)
    # Azimuth 90°: the camera sits at target + 1.5·(0, cos e, sin e), the thesis placement.
    np.testing.assert_allclose(pos, target + 1.5 * np.array([0, math.cos(e), math.sin(e)]), atol=1e-6)
    np.testing.assert_allclose(rot[:, 2], (target - pos) / 1.5, atol=1e-6)  # z looks at the target
    assert abs(rot[2, 0]) < 1e-6  # image right is horizontal
    assert rot[2, 1] <= 1e-6  # image down never points up: upright images
    np.testing.assert_allclose(pose[3], [0, 0, 0, 1])


def test_nadir_orientation_is_defined_and_continuous():
    pose = np.asarray(camera_pose(Camera(elevation_deg=90.0), np.zeros(3)))
    # Documented: with azimuth 90° the nadir image's right is world -x, its down world +y.
    np.testing.assert_allclose(pose[:3, :3], [[-1, 0, 0], [0, 1, 0], [0, 0, -1]], atol=1e-6)
    near = np.asarray(camera_pose(Camera(elevation_deg=89.99), np.zeros(3)))
    np.testing.assert_allclose(near[:3, :3], pose[:3, :3], atol=1e-3)
    # Another azimuth turns the nadir image about the optical axis, still without degeneracy.
    other = np.asarray(camera_pose(Camera(elevation_deg=90.0, azimuth_deg=-90.0), np.zeros(3)))
    np.testing.assert_allclose(other[:3, 0], [1, 0, 0], atol=1e-6)


def test_origin_anchor_reproduces_the_thesis_placement():
    target = np.array([0.04, 0.03, 0.02], np.float32)
    cam = Camera(elevation_deg=30.0, anchor="origin")
    pose = np.asarray(camera_pose(cam, target), np.float64)
    np.testing.assert_allclose(pose[:3, 3], 1.5 * np.array([0, math.cos(math.pi / 6), 0.5]), atol=1e-6)
    z = target - pose[:3, 3]
    np.testing.assert_allclose(pose[:3, 2], z / np.linalg.norm(z), atol=1e-6)
    # A nadir camera above the origin aiming at an off-centre object: the thesis's degenerate case.
    pose = np.asarray(camera_pose(Camera(anchor="origin"), target), np.float64)
    assert np.all(np.isfinite(pose))
    # Image right = the azimuth's horizontal direction (-1, 0, 0) made orthogonal to the view.
    assert abs(pose[:3, 0] @ pose[:3, 2]) < 1e-6 and pose[0, 0] < -0.99


def test_fixed_target_and_errors():
    cam = Camera(target=[0.0, 0.0, 0.0], elevation_deg=60.0)
    assert cam.target == (0.0, 0.0, 0.0)
    hash(cam)  # static in jit
    np.testing.assert_allclose(camera_pose(cam), camera_pose(cam, np.ones(3)))
    with pytest.raises(GGError, match="target"):
        camera_pose(Camera())
    for bad in (dict(fov_y_deg=0), dict(near=2.0, far=1.0), dict(height=0), dict(target="table"),
                dict(target=(0, 0)), dict(anchor="world"), dict(elevation_deg=120)):
        with pytest.raises(GGError):
            Camera(**bad)


def test_depth_to_points_inverts_the_projection():
    cam = Camera(elevation_deg=45.0, height=24, width=32)
    k = intrinsics(cam)
    pose = camera_pose(cam, np.array([0.1, 0.0, 0.05]))
    depth = np.array(jax.random.uniform(jax.random.key(0), cam.shape, minval=0.5, maxval=3.0))
    depth[0, 0], depth[1, 1] = np.nan, 0.0
    points, valid = depth_to_points(depth, k, pose)
    assert points.shape == (24 * 32, 3) and valid.shape == (24 * 32,)
    assert not valid[0] and not valid[32 + 1] and int(valid.sum()) == 24 * 32 - 2
    rows, cols, z = project_points(points, k, pose)
    grid_r, grid_c = np.meshgrid(np.arange(24), np.arange(32), indexing="ij")
    v = np.asarray(valid)
    np.testing.assert_allclose(np.asarray(rows)[v], grid_r.ravel()[v], atol=2e-4)
    np.testing.assert_allclose(np.asarray(cols)[v], grid_c.ravel()[v], atol=2e-4)
    np.testing.assert_allclose(np.asarray(z)[v], depth.ravel()[v], rtol=1e-5)
    # Camera frame without extrinsics: z is the depth itself, and rays scaled to z = 1.
    points_c, _ = depth_to_points(depth, k)
    np.testing.assert_allclose(np.asarray(points_c)[v, 2], depth.ravel()[v], rtol=1e-6)
    rays = np.asarray(pixel_rays(cam)).reshape(-1, 3)
    np.testing.assert_allclose(np.asarray(points_c)[v], rays[v] * depth.ravel()[v, None], rtol=1e-5, atol=1e-6)
    _, valid_far = depth_to_points(np.full(cam.shape, 5.0), k, far=5.0)
    assert not np.any(valid_far)


def test_quat_to_mat():
    # 90° about z: (w, x, y, z) = (cos 45°, 0, 0, sin 45°) maps x -> y.
    r = np.asarray(quat_to_mat(np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(quat_to_mat(np.array([2.0, 0, 0, 0]))), np.eye(3), atol=1e-7)
