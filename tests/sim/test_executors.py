"""Executors: pixel grasps -> 6-DoF grasps (top-down, straight-in without the thesis's bugs), poses,
and the table-collision check."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from gg.sim import executors
from gg.sim.camera import Camera, camera_pose, intrinsics, project_points
from gg.sim.gripper import DEFAULT_GRIPPER
from gg.sim.render import render_depth
from gg.sim.types import Scenes, SimObject
from gg.types import GGError, Grasp6D


def _box_scene(position=(0.0, 0.0, 0.02)) -> Scenes:
    mesh = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    box = SimObject("box", ((np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)),), 0.1)
    return Scenes([box], np.array([0]), np.array([position]), np.array([[1.0, 0, 0, 0]]), np.array([0]))


def _check_frame(rotation):
    r = np.asarray(rotation, np.float64)
    np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, np.broadcast_to(np.eye(3), r.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)
    np.testing.assert_allclose(r[..., :, 1], np.cross(r[..., :, 2], r[..., :, 0]), atol=1e-5)


@pytest.fixture(scope="module")
def nadir():
    cam = Camera(height=101, width=101, fov_y_deg=12.0)  # odd size: pixel (50, 50) is on the optical axis
    scenes = _box_scene()
    return cam, scenes, render_depth(scenes, cam)


def test_top_down_grasp_on_a_rendered_box(nadir):
    cam, scenes, depth = nadir
    f = intrinsics(cam).fx
    # Camera 1.5 m above the box centre (z = 0.02): top face z = 0.04 at z-depth 1.48.
    rows, cols = np.array([50, 50, 45, 56]), np.array([50, 50, 40, 58])
    angles = np.array([0.0, math.pi / 2, math.pi / 4, -0.3])
    g = executors.grasps_from_pixels(np.repeat(depth, 4, 0), rows, cols, angles, np.full(4, 20.0), cam,
                                     targets=np.repeat(scenes.position, 4, 0))
    pos, rot, width = (np.asarray(x) for x in g)
    assert pos.shape == (4, 3) and rot.shape == (4, 3, 3) and width.shape == (4,)
    _check_frame(rot)
    np.testing.assert_allclose(pos[0], [0.0, 0.0, 0.04], atol=1e-6)  # the top-face point under the axis
    np.testing.assert_allclose(pos[:, 2], 0.04, atol=1e-6)  # off-axis pixels: still on the top face
    # Off-axis: (row, col) = (45, 40) is 5 rows up and 10 columns left of the centre; at the nadir
    # image right = world -x and down = +y, so x = +10·1.48/f and y = -5·1.48/f.
    np.testing.assert_allclose(pos[2, :2], [10 * 1.48 / f, -5 * 1.48 / f], atol=1e-6)
    np.testing.assert_allclose(rot[:, :, 2], np.tile([0, 0, -1.0], (4, 1)), atol=1e-7)
    # θ = 0 closes along image columns = world x, the box's long edge; θ = π/2 along y, its short edge.
    assert abs(rot[0, 0, 0]) == pytest.approx(1.0, abs=1e-6)
    assert abs(rot[1, 1, 0]) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(rot[:, 2, 0], 0.0, atol=1e-7)  # closing axes are horizontal
    np.testing.assert_allclose(width, 20.0 * 1.48 / f, rtol=1e-6)


def test_width_of_the_rendered_box_in_metres(nadir):
    # Measure the box's short side in pixels on the rendered image; the executor turns it back into metres.
    cam, scenes, depth = nadir
    top = np.abs(depth[0] - 1.48) < 1e-5
    span_px = float(np.ptp(np.nonzero(top[:, 50])[0]) + 1)
    g = executors.grasps_from_pixels(depth[0], 50, 50, math.pi / 2, span_px, cam, targets=scenes.position[0])
    assert float(g.width) == pytest.approx(0.06, abs=1.48 / intrinsics(cam).fx)  # within one pixel


def _thesis_closing(approach, angle):
    # docs/original_code.md §7 / §9.2 4a: x0 = (z_y, -z_x, 0) / |.|, rotated about z (the optical axis) by +θ.
    x0 = np.array([approach[1], -approach[0], 0.0])
    x0 /= np.linalg.norm(x0)
    return x0 * math.cos(angle) + np.cross(approach, x0) * math.sin(angle)


def _image_angle(point, direction, k, pose, half=0.02):
    r0, c0, _ = (np.asarray(v) for v in project_points(np.array([point - half * direction]), k, pose))
    r1, c1, _ = (np.asarray(v) for v in project_points(np.array([point + half * direction]), k, pose))
    return math.atan2(-(r1 - r0)[0], (c1 - c0)[0])


def _same_axis(a, b):  # angles of undirected axes agree mod π
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2) < 1e-4


@pytest.mark.parametrize("elevation", [30.0, 60.0, 90.0])
def test_straight_in_axis_and_unmirrored_angle(elevation):
    cam = Camera(elevation_deg=elevation, height=61, width=81)
    k = intrinsics(cam)
    target = np.array([0.03, -0.02, 0.04], np.float32)
    pose = np.asarray(camera_pose(cam, target))
    depth = np.full((1, 61, 81), 1.5, np.float32)
    angles = np.array([0.3, 1.1, -0.7, math.pi / 2 - 0.05])
    rows, cols = np.array([30, 10, 50, 30]), np.array([40, 70, 5, 40])
    g = executors.grasps_from_pixels(np.repeat(depth, 4, 0), rows, cols, angles, np.full(4, 30.0), cam,
                                     targets=np.tile(target, (4, 1)), mode="straight_in")
    pos, rot, width = (np.asarray(x, np.float64) for x in g)
    _check_frame(rot)
    # The centre pixel (30, 40) at depth 1.5 is the target itself, and the approach is the optical axis
    # (target - camera) / |target - camera|, computed here from the placement: camera = target + 1.5·u.
    e = math.radians(elevation)
    u = np.array([0.0, math.cos(e), math.sin(e)])
    np.testing.assert_allclose(pos[0], target, atol=1e-6)
    np.testing.assert_allclose(rot[:, :, 2], np.tile(-u, (4, 1)), atol=1e-6)
    for i in range(4):
        # Project the executed closing axis back into the image: the same direction, not mirrored.
        assert _same_axis(_image_angle(pos[i], rot[i, :, 0], k, pose), angles[i])
        # The two jaw contacts project width_px apart.
        r, c, _ = (np.asarray(v) for v in project_points(
            np.stack([pos[i] - rot[i, :, 0] * width[i] / 2, pos[i] + rot[i, :, 0] * width[i] / 2]), k, pose))
        assert math.hypot(r[1] - r[0], c[1] - c[0]) == pytest.approx(30.0, rel=1e-4)
    if elevation < 90:
        # The thesis's construction executes -θ: the same check fails on it, so the check has teeth.
        thesis = _thesis_closing(rot[1, :, 2], angles[1])
        assert not _same_axis(_image_angle(pos[1], thesis, k, pose), angles[1])
        assert _same_axis(_image_angle(pos[1], thesis, k, pose), -angles[1])


def test_executor_is_vmappable_and_compiles_once():
    cam = Camera(elevation_deg=45.0, height=16, width=16)
    depth = jnp.full((3, 16, 16), 1.4)
    one = lambda d, r, c, a, w, t: executors.grasp_from_pixel(d, r, c, a, w, camera_pose(cam, t), camera=cam,
                                                             mode="straight_in")
    targets = jnp.zeros((3, 3))
    g = jax.vmap(one)(depth, jnp.array([3, 8, 12]), jnp.array([4, 8, 1]), jnp.array([0.1, 0.2, 0.3]),
                      jnp.full(3, 5.0), targets)
    batched = executors.grasps_from_pixels(depth, [3, 8, 12], [4, 8, 1], [0.1, 0.2, 0.3], [5.0] * 3, cam,
                                           targets=targets, mode="straight_in")
    for a, b in zip(g, batched):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    n = executors._grasps_from_pixels._cache_size()
    executors.grasps_from_pixels(depth + 0.1, [1, 2, 3], [4, 5, 6], [0.0] * 3, [9.0] * 3, cam, targets=targets,
                                 mode="straight_in")
    assert executors._grasps_from_pixels._cache_size() == n


def test_executor_errors():
    cam = Camera(height=16, width=16)
    depth = np.ones((2, 16, 16), np.float32)
    with pytest.raises(GGError, match="targets"):
        executors.grasps_from_pixels(depth, [1, 2], [1, 2], [0, 0], [3, 3], cam)
    with pytest.raises(GGError, match="mode"):
        executors.grasps_from_pixels(depth, [1, 2], [1, 2], [0, 0], [3, 3], cam, targets=np.zeros((2, 3)),
                                     mode="sideways")
    with pytest.raises(GGError, match="depth_m"):
        executors.grasps_from_pixels(np.ones((2, 8, 8)), [1, 2], [1, 2], [0, 0], [3, 3], cam,
                                     targets=np.zeros((2, 3)))
    with pytest.raises(GGError, match="angle"):
        executors.grasps_from_pixels(depth, [1, 2], [1, 2], [0], [3, 3], cam, targets=np.zeros((2, 3)))


def test_grasp_from_pose():
    g = executors.grasp_from_pose(np.array([[0.1, 0.2, 0.05]] * 2), np.array([[0, 0, -2.0], [1.0, 0, 0]]),
                                  np.array([[1.0, 0, 0.3], [0.2, 0, 1.0]]), np.array([0.05, 0.04]))
    rot = np.asarray(g.rotation)
    _check_frame(rot)
    np.testing.assert_allclose(rot[0, :, 0], [1, 0, 0], atol=1e-6)  # closing made orthogonal to the approach
    np.testing.assert_allclose(rot[0, :, 2], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(rot[1, :, 0], [0, 0, 1], atol=1e-6)
    assert isinstance(g, Grasp6D) and np.asarray(g.width).shape == (2,)
    with pytest.raises(GGError, match="parallel"):
        executors.grasp_from_pose(np.zeros(3), np.array([0, 0, 1.0]), np.array([0, 0, -3.0]), 0.05)
    # Traceable: no value checks under jit.
    jax.jit(executors.grasp_from_pose)(jnp.zeros(3), jnp.array([0, 0, 1.0]), jnp.array([1.0, 0, 0]), 0.05)


def test_table_clearance():
    gr = DEFAULT_GRIPPER
    # Top-down grasp at a point 3 cm high, tips level with it: the fingers' lowest point is 3 cm up.
    top = executors.grasp_from_pose(np.array([0, 0, 0.03]), np.array([0, 0, -1.0]), np.array([1.0, 0, 0]), 0.05)
    assert float(executors.table_clearance(top)) == pytest.approx(0.03, abs=1e-6)
    # ... and with the fingertips 5 cm past the grasp point they would be 2 cm below the table.
    assert float(executors.table_clearance(top, tip_depth=0.05)) == pytest.approx(-0.02, abs=1e-6)
    # Side grasp (horizontal approach) 3 cm up: a horizontal closing axis keeps the jaws above the table
    # (lowest point = 0.03 - finger_width/2); a vertical one puts the lower jaw at
    # 0.03 - (0.05/2 + thickness) below the grasp point, into the table.
    side_h = executors.grasp_from_pose(np.array([0, 0, 0.03]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.05)
    side_v = executors.grasp_from_pose(np.array([0, 0, 0.03]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), 0.05)
    assert float(executors.table_clearance(side_h)) == pytest.approx(0.03 - gr.palm_width / 2, abs=1e-6)
    assert float(executors.table_clearance(side_v)) == pytest.approx(
        min(0.03 - 0.025 - gr.finger_thickness, 0.03 - gr.palm_length / 2), abs=1e-6)
    assert bool(executors.hits_table(side_v)) and not bool(executors.hits_table(side_h))
    assert bool(executors.hits_table(side_h, margin_m=0.03))
