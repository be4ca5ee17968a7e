import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.geometry import Intrinsics, intrinsics_from_fov
from gg.nets.pose import (grasps_to_poses, matrix_to_quaternion_xyzw, pixel_to_pose, pose_to_matrix,
                          quaternion_xyzw_to_matrix)
from gg.types import Grasp6D
from gg.types import PixelGrasps

K = Intrinsics(fx=400.0, fy=380.0, cx=149.5, cy=140.0)


def _project(p, k=K):
    # Pinhole, OpenCV: (row, col) = (fy·y/z + cy, fx·x/z + cx).
    return np.array([k.fy * p[1] / p[2] + k.cy, k.fx * p[0] / p[2] + k.cx])


def test_intrinsics_from_fov():
    # Thesis camera: f = 150 / tan 20° = 412.1 px for 300 px and 40°.
    k = intrinsics_from_fov(300, 320, 40.0)
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], [150 / math.tan(math.radians(20)), 412.1, 159.5, 149.5],
                               atol=0.05)


@pytest.fixture(scope="module")
def pose_fn():
    return jax.jit(pixel_to_pose)


@pytest.mark.parametrize("row,col,theta", [(140.0, 149.5, 0.0), (37.0, 250.0, 0.7), (260.0, 12.0, -1.2),
                                           (100.0, 60.0, 1.5707)])
def test_round_trip(row, col, theta, pose_fn):
    z, width_px = 0.8, 42.0
    pose = pose_fn(jnp.float32(z), row, col, theta, width_px, K)
    p, a, c = (np.asarray(v, np.float64) for v in (pose.position, pose.approach, pose.closing))
    # The position projects back onto the pixel, at depth z.
    np.testing.assert_allclose(_project(p), [row, col], atol=1e-3)
    np.testing.assert_allclose(p[2], z, rtol=1e-6)
    # Approach is the unit ray through the pixel, pointing into the scene.
    np.testing.assert_allclose(a, p / np.linalg.norm(p), atol=1e-6)
    # Closing: unit, orthogonal to approach, and a small step along it moves the projection along
    # (Δcol, Δrow) ∝ (cos θ, -sin θ).
    np.testing.assert_allclose([np.linalg.norm(a), np.linalg.norm(c), a @ c], [1, 1, 0], atol=1e-6)
    d_rc = _project(p + 1e-4 * c) - _project(p)
    d_img = np.array([d_rc[1], d_rc[0]]) / np.linalg.norm(d_rc)
    np.testing.assert_allclose(d_img, [math.cos(theta), -math.sin(theta)], atol=1e-4)
    # Opening: the jaws at ±opening/2 along the closing direction in the plane z = const project
    # exactly width_px apart (the metric width of the original, Camera.compute_grasp).
    plane = np.array([math.cos(theta) / K.fx, -math.sin(theta) / K.fy, 0.0])
    plane /= np.linalg.norm(plane)
    o = float(pose.width)
    np.testing.assert_allclose(np.linalg.norm(_project(p + o / 2 * plane) - _project(p - o / 2 * plane)), width_px,
                               rtol=1e-5)


def test_metric_width_square_pixels(pose_fn):
    # On the optical axis of a square-pixel camera: opening = width_px · z / f.
    k = intrinsics_from_fov(300, 300, 40.0)
    pose = pose_fn(jnp.float32(1.5), k.cy, k.cx, 0.3, 60.0, k)
    np.testing.assert_allclose(pose.width, 60 * 1.5 / k.fx, rtol=1e-6)
    np.testing.assert_allclose(pose.approach, [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(pose.closing, [math.cos(0.3), -math.sin(0.3), 0], atol=1e-6)


def test_depth_image_lookup_and_holes(pose_fn):
    depth = np.full((50, 60), 0.9, np.float32)
    depth[10, 20] = 0.5
    depth[30, 40] = np.nan
    pose = pose_fn(jnp.asarray(depth), 10, 20, 0.0, 10.0, K)
    np.testing.assert_allclose(pose.position[2], 0.5)
    assert np.isnan(np.asarray(pose_fn(jnp.asarray(depth), 30, 40, 0.0, 10.0, K).position)).all()


def test_extrinsics(pose_fn):
    # Camera 1.5 m above the origin looking straight down: camera x = world x, camera y = world -y,
    # camera z = world -z (OpenCV camera, z forward).
    t = np.eye(4, dtype=np.float32)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = [0.1, 0.2, 1.5]
    cam = pose_fn(jnp.float32(1.5), 60.0, 200.0, 0.4, 30.0, K)
    world = pose_fn(jnp.float32(1.5), 60.0, 200.0, 0.4, 30.0, K, jnp.asarray(t))
    np.testing.assert_allclose(world.position, t[:3, :3] @ np.asarray(cam.position) + t[:3, 3], atol=1e-6)
    np.testing.assert_allclose(world.approach, t[:3, :3] @ np.asarray(cam.approach), atol=1e-6)
    np.testing.assert_allclose(world.closing, t[:3, :3] @ np.asarray(cam.closing), atol=1e-6)
    np.testing.assert_allclose(world.width, cam.width)
    assert world.position[2] == pytest.approx(0.0, abs=1e-6)  # a surface point at z-depth 1.5 is on the floor
    r = np.asarray(world.rotation)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(r[:, 0], world.closing, atol=1e-7)
    np.testing.assert_allclose(r[:, 2], world.approach, atol=1e-7)


def test_vmap_and_grad():
    depth = jnp.full((40, 40), 0.7)
    g = PixelGrasps(row=jnp.array([5, 20]), col=jnp.array([7, 30]), angle=jnp.array([0.1, -0.5]),
               width_px=jnp.array([10.0, 20.0]), quality=jnp.ones(2), valid=jnp.array([True, True]))
    poses = grasps_to_poses(depth, g, K)
    assert isinstance(poses, Grasp6D)
    assert poses.position.shape == (2, 3) and poses.width.shape == (2,)
    one = pixel_to_pose(depth, 20, 30, -0.5, 20.0, K)
    np.testing.assert_allclose(poses.position[1], one.position, atol=1e-7)

    def f(z, row, col, angle, width):
        p = pixel_to_pose(z, row, col, angle, width, K)
        return jnp.sum(p.position) + jnp.sum(p.closing * jnp.arange(3.0)) + p.width

    grads = jax.grad(f, argnums=(0, 1, 2, 3, 4))(0.8, 30.0, 100.0, 0.3, 25.0)
    assert all(np.isfinite(float(x)) for x in grads)
    # d x / d col = z / fx at fixed depth (hand-derived from x = (col - cx)·z/fx).
    dx = jax.grad(lambda c: pixel_to_pose(0.8, 30.0, c, 0.3, 25.0, K).position[0])(100.0)
    np.testing.assert_allclose(dx, 0.8 / K.fx, rtol=1e-6)


def _grasps(rows, cols, angles=None, widths=None):
    n = len(rows)
    return PixelGrasps(row=jnp.array(rows), col=jnp.array(cols),
                  angle=jnp.array(angles if angles is not None else [0.0] * n),
                  width_px=jnp.array(widths if widths is not None else [20.0] * n), quality=jnp.ones(n),
                  valid=jnp.ones(n, bool))


def test_grasps_to_poses_fills_holes_first():
    # A grasp whose pixel is a hole gets the depth of the surface around it, not a NaN pose;
    # fill_holes=False keeps the raw lookup (NaN there).
    depth = np.full((60, 80), 0.8, np.float32)
    depth[20:41, 30:51] = 0.6  # a box top
    depth[28:33, 38:43] = np.nan  # a 5×5 hole in its middle
    depth[50, 5] = 0.0  # a zero-depth hole on the table
    g = _grasps([30, 50, 10], [40, 5, 70])
    filled = grasps_to_poses(jnp.asarray(depth), g, K)
    np.testing.assert_allclose(filled.position[:, 2], [0.6, 0.8, 0.8], atol=1e-4)
    assert np.isfinite(np.asarray(filled.width)).all()
    raw = grasps_to_poses(jnp.asarray(depth), g, K, fill_holes=False)
    assert np.isnan(np.asarray(raw.position[:2])).all() and np.asarray(raw.position[2, 2]) == pytest.approx(0.8)
    # Pixels that are not holes read the same either way.
    np.testing.assert_allclose(filled.position[2], raw.position[2])
    # Under jit too, and an image without any valid pixel stays NaN.
    jitted = jax.jit(grasps_to_poses)(jnp.asarray(depth), g, K)
    np.testing.assert_allclose(jitted.position, filled.position, atol=1e-6)
    assert np.isnan(np.asarray(grasps_to_poses(jnp.full((8, 8), jnp.nan), _grasps([4], [4]), K).position)).all()


def test_pose_to_matrix():
    depth = jnp.full((300, 300), 0.7)
    poses = grasps_to_poses(depth, _grasps([30, 150, 280], [20, 150, 250], [0.3, -1.2, 1.5]), K)
    m = np.asarray(pose_to_matrix(poses))
    assert m.shape == (3, 4, 4)
    np.testing.assert_array_equal(m[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    np.testing.assert_allclose(m[:, :3, :3], poses.rotation, atol=1e-7)
    np.testing.assert_allclose(m[:, :3, 3], poses.position, atol=1e-7)
    for r in m[:, :3, :3]:
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
    # It maps gripper coordinates into the camera frame: the gripper origin is the grasp point,
    # a point on its +z axis lies further along the approach, one on +x along the closing axis.
    np.testing.assert_allclose(m[1] @ [0, 0, 0.1, 1], np.append(poses.position[1] + 0.1 * poses.approach[1], 1),
                               atol=1e-6)
    np.testing.assert_allclose(m[1] @ [0.02, 0, 0, 1], np.append(poses.position[1] + 0.02 * poses.closing[1], 1),
                               atol=1e-6)
    # One pose: (4, 4); with extrinsics T the matrix is T @ (camera-frame matrix).
    one = pixel_to_pose(depth, 40.0, 60.0, 0.4, 25.0, K)
    assert pose_to_matrix(one).shape == (4, 4)
    t = np.eye(4, dtype=np.float32)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = [0.1, 0.2, 0.7]
    world = pixel_to_pose(depth, 40.0, 60.0, 0.4, 25.0, K, jnp.asarray(t))
    np.testing.assert_allclose(pose_to_matrix(world), t @ np.asarray(pose_to_matrix(one)), atol=1e-6)


def _random_rotations(n, seed=0):
    from scipy.spatial.transform import Rotation
    rots = Rotation.random(n, random_state=seed).as_matrix()
    # Add the hard cases of the trace-based formula: identity and 180° turns about each axis and
    # about a diagonal (trace = -1), and 90° turns.
    special = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
               Rotation.from_rotvec(np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2)).as_matrix(),
               Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix(),
               Rotation.from_rotvec([np.pi - 1e-4, 0.0, 0.0]).as_matrix()]
    return np.concatenate([rots, np.stack(special)]).astype(np.float32)


def test_matrix_to_quaternion_xyzw_matches_scipy():
    from scipy.spatial.transform import Rotation
    rots = _random_rotations(200)
    q = np.asarray(matrix_to_quaternion_xyzw(rots))
    assert q.shape == (len(rots), 4)
    ref = Rotation.from_matrix(rots.astype(np.float64)).as_quat()  # (x, y, z, w)
    sign = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    np.testing.assert_allclose(q, sign * ref, atol=2e-6)
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    # Round trip through the matrix, and a (4, 4) transform gives the quaternion of its rotation.
    np.testing.assert_allclose(quaternion_xyzw_to_matrix(q), rots, atol=2e-6)
    np.testing.assert_allclose(quaternion_xyzw_to_matrix(-q), rots, atol=2e-6)
    m = np.tile(np.eye(4, dtype=np.float32), (len(rots), 1, 1))
    m[:, :3, :3] = rots
    m[:, :3, 3] = 5.0
    np.testing.assert_allclose(matrix_to_quaternion_xyzw(m), q, atol=1e-7)
    np.testing.assert_allclose(matrix_to_quaternion_xyzw(np.eye(3)), [0, 0, 0, 1])
    # Jit-able, and a NaN pose gives a NaN quaternion rather than a wrong number.
    np.testing.assert_allclose(jax.jit(matrix_to_quaternion_xyzw)(rots), q, atol=1e-7)
    assert np.isnan(np.asarray(matrix_to_quaternion_xyzw(np.full((3, 3), np.nan)))).all()


def test_quaternion_of_a_grasp_pose():
    # Straight down the optical axis with θ = 0: closing = camera x, approach = camera z, so the
    # gripper frame is the camera frame (identity quaternion); θ turns it about the approach
    # axis (image counter-clockwise = about -z in the camera frame, rows pointing down).
    k = intrinsics_from_fov(300, 300, 40.0)
    for theta in (0.0, 0.5, -1.0):
        pose = pixel_to_pose(jnp.float32(0.6), k.cy, k.cx, theta, 30.0, k)
        q = np.asarray(matrix_to_quaternion_xyzw(pose_to_matrix(pose)))
        np.testing.assert_allclose(q, [0, 0, -math.sin(theta / 2), math.cos(theta / 2)], atol=1e-6)
