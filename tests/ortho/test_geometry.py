"""Stages of the orthographic pipeline on analytic scenes (box / cylinder on a plane, ray-cast)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ortho_scenes import BOX, camera, scene

from gg import geometry
from gg.ortho import grasp, plane, segment, views
from gg.ortho.pipeline import OK, OrthoSettings, ortho_scene

SIZE = 200
_scene_jit = jax.jit(ortho_scene, static_argnames=("padding", "settings"))


def run_scene(depth, k, padding=80, settings=OrthoSettings(), key=0):
    return jax.device_get(_scene_jit(jnp.asarray(depth), k, jax.random.key(key), padding=padding, settings=settings))


def obj_to_world(ext, sc):
    return ext @ np.asarray(sc.plane_to_camera, float) @ np.asarray(sc.object_to_plane, float)


@pytest.fixture(scope="module")
def box_scenes():
    out = {}
    for e in (30, 60, 90):
        d, k, ext = scene(e, (BOX,), size=SIZE)
        out[e] = (d, k, ext, run_scene(d, k))
    return out


# ----------------------------------------------------------------------------- point cloud

def test_depth_to_points_hand_values_and_mask():
    k = camera(60, size=4)[0]._replace(fx=2.0, fy=4.0, cx=1.5, cy=1.5)
    d = np.full((4, 4), 2.0, np.float32)
    d[0, 0], d[1, 2], d[3, 3] = np.nan, 0.0, np.inf
    pts, valid = geometry.depth_to_points(jnp.asarray(d), k)
    assert pts.shape == (16, 3) and valid.shape == (16,)
    assert not valid[0] and not valid[1 * 4 + 2] and not valid[15] and int(valid.sum()) == 13
    # pixel (r=2, c=0) at z=2: x = (0 - 1.5)/2·2 = -1.5, y = (2 - 1.5)/4·2 = 0.25
    np.testing.assert_allclose(pts[2 * 4 + 0], [-1.5, 0.25, 2.0])
    assert np.all(np.isfinite(np.asarray(pts)))


def test_rotate_directions_ignores_translation():
    r = jnp.asarray(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]))
    t = geometry.make_transform(r, jnp.array([5.0, -3.0, 2.0]))
    v = jnp.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(geometry.rotate_directions(t, v), [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(geometry.transform_points(t, v), [5, -2, 2], atol=1e-6)
    np.testing.assert_allclose(geometry.invert_transform(t) @ t, np.eye(4), atol=1e-6)


@pytest.mark.parametrize("n,k,j", [(1, 3, 3), (13, 3, 3), (64, 3, 9), (1001, 3, 1), (7, 2, 5)])
def test_dot_rows_is_the_matrix_product(n, k, j):
    rng = np.random.default_rng(n + k + j)
    x = jnp.asarray(rng.normal(size=(n, k)), jnp.float32)
    m = jnp.asarray(rng.normal(size=(k, j)), jnp.float32)
    got = jax.jit(geometry.dot_rows)(x, m)
    assert got.shape == (n, j)
    np.testing.assert_allclose(got, np.asarray(x, np.float64) @ np.asarray(m, np.float64), rtol=1e-5, atol=1e-5)
    # the same rounding jitted alone and under vmap (the orthographic batch equals its scenes)
    both = jax.jit(jax.vmap(geometry.dot_rows))(jnp.stack([x, 2 * x]), jnp.stack([m, m]))
    np.testing.assert_array_equal(both[0], got)


# ----------------------------------------------------------------------------- plane

@pytest.mark.parametrize("elev", [30, 60, 90])
def test_plane_normal_points_up_towards_camera(box_scenes, elev):
    d, k, ext, sc = box_scenes[elev]
    assert int(sc.status) == OK
    n_cam = np.asarray(sc.plane_normal, float)
    assert n_cam[2] < 0  # cosine with the camera aim vector (0, 0, 1) is negative
    np.testing.assert_allclose(ext[:3, :3] @ n_cam, [0, 0, 1], atol=1e-4)
    # plane frame origin: where the optical axis meets the table, the look-at target (origin)
    np.testing.assert_allclose(ext[:3, :3] @ np.asarray(sc.plane_to_camera)[:3, 3] + ext[:3, 3], [0, 0, 0],
                               atol=1e-4)


def test_fit_plane_inliers_threshold_and_no_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (3000, 2))
    tilt = np.array([0.1, -0.2])
    table = np.c_[xy, 1.5 + xy @ tilt + rng.normal(0, 0.002, 3000)]  # z = 1.5 + 0.1x - 0.2y
    clutter = rng.uniform([-0.3, -0.3, 0.8], [0.3, 0.3, 1.3], (1000, 3))
    pts = jnp.asarray(np.r_[table, clutter], jnp.float32)
    valid = jnp.ones(4000, bool)
    fit = jax.jit(plane.fit_plane, static_argnames=("n_hypotheses", "n_eval", "min_inliers"))
    p = fit(jax.random.key(1), pts, valid, threshold=0.02)
    want = np.array([tilt[0], tilt[1], -1.0]) / np.linalg.norm([tilt[0], tilt[1], -1.0])  # towards camera: z < 0
    assert bool(p.found)
    np.testing.assert_allclose(np.asarray(p.normal), want, atol=2e-4)  # measured 7.5e-5 (AMD EPYC CPU), ~3x
    assert 2900 <= int(p.n_inliers) <= 3050  # the table points, few clutter points in the 2 cm band
    # the same key gives the same plane; a random cloud has no plane
    p2 = fit(jax.random.key(1), pts, valid, threshold=0.02)
    np.testing.assert_array_equal(np.asarray(p.normal), np.asarray(p2.normal))
    cube = jnp.asarray(rng.uniform(-1, 1, (4000, 3)) + [0, 0, 2], jnp.float32)
    assert not bool(fit(jax.random.key(1), cube, valid, threshold=0.02).found)


# ----------------------------------------------------------------------------- object frame and views

@pytest.mark.parametrize("yaw", [0.3, 1.1])
def test_object_axes_follow_the_box(yaw):
    d, k, ext = scene(90, (BOX._replace(yaw=yaw),), size=SIZE)
    sc = run_scene(d, k)
    t = obj_to_world(ext, sc)
    major = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(abs(t[:3, 0] @ major) - 1) < 1e-3  # within ~2.5° of the box's long side
    np.testing.assert_allclose(t[:3, 2], [0, 0, 1], atol=1e-4)
    np.testing.assert_allclose(t[:3, 3], [0, 0, 0], atol=3e-3)  # centroid of the top face, on the table
    np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-5)
    assert np.linalg.det(t[:3, :3]) > 0


def test_canonical_views_approach_from_the_camera_side(box_scenes):
    for elev, (d, k, ext, sc) in box_scenes.items():
        r_ow = obj_to_world(ext, sc)[:3, :3]
        axes_w = np.einsum("ij,vkj->vki", r_ow, np.asarray(sc.axes, float))  # (view, right/down/fwd, xyz)
        aim_w = ext[:3, 2]
        for v in range(3):
            r, dn, f = axes_w[v]
            np.testing.assert_allclose(np.cross(dn, f), r, atol=1e-5)  # a proper (unmirrored) camera
        np.testing.assert_allclose(axes_w[2, 2], [0, 0, -1], atol=1e-4)  # top approach = -z
        np.testing.assert_allclose(axes_w[0, 1], [0, 0, -1], atol=1e-4)  # front/side images upright
        if elev < 90:
            # Eq. 4.1-4.2: the front approach is the horizontal axis most aligned with the aim, along it
            np.testing.assert_allclose(axes_w[0, 2], [0, -1, 0], atol=1e-3)
            assert axes_w[0, 2] @ aim_w > 0
            np.testing.assert_allclose(axes_w[2, 1], -axes_w[0, 2], atol=1e-5)  # top view "up" = front approach


def test_pixel_size_is_the_largest_extent_over_the_inner_size(box_scenes):
    for elev, (d, k, ext, sc) in box_scenes.items():
        # Eq. 4.4: the 12 cm box side spans l - 2d - 1 = 139 px. The cloud samples it every
        # 1.5 m / f = 5.5 mm, so the visible extent is short by less than two samples (one per end).
        step = 1.5 / k.fx
        extent = float(sc.pixel_size) * 139
        assert 0.12 - 2 * step < extent <= 0.12 + 1e-6, elev
    sc = box_scenes[60][3]
    geom = views.view_geometry(jnp.asarray(sc.points_obj), jnp.asarray(sc.object_mask), jnp.array([0.0, 1, 0]),
                               padding=40)
    assert float(geom.pixel_size) * 219 == pytest.approx(float(sc.pixel_size) * 139, rel=1e-5)


def test_entropy_ranks_the_occluded_view_lowest(box_scenes):
    # At 30° the side view sees the camera-facing face edge-on: its points pile into few pixels.
    ent = np.asarray(box_scenes[30][3].entropy)
    assert np.argmin(ent) == views.SIDE and np.argmax(ent) == views.FRONT
    # Seen from above only the top face is visible: the front and side views collapse it to a line.
    ent90, mass90 = np.asarray(box_scenes[90][3].entropy), np.asarray(box_scenes[90][3].mass)
    assert np.argmax(ent90) == views.TOP and np.argmax(mass90) == views.TOP
    assert ent90[views.TOP] > ent90[views.FRONT] + 2 and ent90[views.TOP] > ent90[views.SIDE] + 2


def test_view_scores_hand_derived():
    c = jnp.zeros((4, 4)).at[0, 0].set(1).at[1, 1].set(1).at[2, 2].set(1).at[3, 3].set(1)
    h, m = views.view_scores(c)  # 4 equiprobable pixels: H = log2 4 = 2 bits
    assert float(h) == pytest.approx(2.0) and float(m) == 4
    h, m = views.view_scores(jnp.zeros((4, 4)).at[0, 0].set(4))  # all in one pixel: H = 0
    assert float(h) == pytest.approx(0.0) and float(m) == 1
    h, _ = views.view_scores(jnp.zeros((4, 4)).at[0, 0].set(2).at[0, 1].set(1).at[0, 2].set(1))
    assert float(h) == pytest.approx(1.5)  # -(½ log2 ½ + 2 · ¼ log2 ¼)


def test_zbuffer_dilation_fill_inversion_hand():
    size = 16
    col = jnp.array([5.2, 5.7, 10.5, 3.0])
    row = jnp.array([5.5, 5.1, 10.5, 3.0])
    h = jnp.array([0.01, 0.03, -0.02, 9.0])
    mask = jnp.array([True, True, True, False])
    z, counts = jax.jit(views.zbuffer, static_argnums=4)(col, row, h, mask, size)
    assert float(z[5, 5]) == pytest.approx(0.03) and float(counts[5, 5]) == 2  # nearest wins, both counted
    assert float(z[10, 10]) == pytest.approx(-0.02) and float(counts.sum()) == 3
    assert not np.isfinite(np.asarray(z[3, 3]))  # masked points are dropped
    depth, surface, known, near = jax.jit(lambda z: views.finish_view(z, radius=3, sigma=1.0))(z)
    assert float(near) == pytest.approx(0.03)
    # dilation: the 7×7 square around (5, 5) holds 0.03 -> distance 0; around (10, 10) the farther
    # -0.02 except where the nearer window overlaps (rows/cols 7..8)
    assert float(surface[2, 8]) == pytest.approx(0.0) and float(surface[13, 13]) == pytest.approx(0.05)
    assert float(surface[8, 8]) == pytest.approx(0.0)
    assert not bool(known[0, 15]) and float(surface[0, 15]) == pytest.approx(0.05)  # filled with the lowest
    assert int(known.sum()) == 49 + 49 - 4
    assert np.all(np.asarray(depth) >= -1e-7) and float(depth.max()) <= 0.05 + 1e-6


def test_soft_zbuffer_tends_to_the_hard_one():
    rng = np.random.default_rng(3)
    size = 12
    pix = rng.integers(2, 10, (60, 2)).astype(np.float32) + 0.5  # at pixel centres: bilinear weight 1
    h = rng.uniform(-0.05, 0.05, 60).astype(np.float32)
    mask = jnp.ones(60, bool)
    args = (jnp.asarray(pix[:, 1]), jnp.asarray(pix[:, 0]), jnp.asarray(h), mask)
    zh, ch = jax.jit(lambda *a: views.zbuffer(*a, size))(*args)
    zs, cs = jax.jit(lambda *a: views.soft_zbuffer(*a, size, temperature=1e-4))(*args)
    occ = np.isfinite(np.asarray(zh))
    np.testing.assert_array_equal(occ, np.isfinite(np.asarray(zs)))
    np.testing.assert_allclose(np.asarray(zs)[occ], np.asarray(zh)[occ], atol=1e-3)
    np.testing.assert_allclose(np.asarray(cs), np.asarray(ch), atol=1e-5)


# ----------------------------------------------------------------------------- invariances

def test_invariant_to_camera_distance():
    res = []
    for dist in (1.1, 1.5, 1.9):
        d, k, ext = scene(60, (BOX,), size=SIZE, distance=dist)
        sc = run_scene(d, k)
        res.append((obj_to_world(ext, sc), float(sc.pixel_size), np.argmax(sc.entropy), np.asarray(sc.entropy)))
    for t, ps, best, _ in res[1:]:
        np.testing.assert_allclose(t[:3, :3], res[0][0][:3, :3], atol=2e-2)  # same object frame
        assert abs(ps - res[0][1]) < 0.08 * res[0][1]  # same scale (up to the camera's sampling)
        assert best == res[0][2]


def test_invariant_to_object_yaw():
    tops, sizes = [], []
    for yaw in (0.2, 0.9, 2.0):
        d, k, ext = scene(90, (BOX._replace(yaw=yaw),), size=SIZE)
        sc = run_scene(d, k)
        tops.append(np.asarray(sc.known[views.TOP]))
        sizes.append(float(sc.pixel_size))
    for m in tops[1:]:  # the object frame turns with the box: the same top image (up to sampling)
        assert (m & tops[0]).sum() / (m | tops[0]).sum() > 0.85
    assert max(sizes) - min(sizes) < 0.06 * sizes[0]


# ----------------------------------------------------------------------------- grasps back to 3D

def test_top_view_grasp_maps_back_exactly(box_scenes):
    d, k, ext, sc = box_scenes[60]
    size = 300
    axes, centre, ps = (jnp.asarray(a) for a in (sc.axes[views.TOP], sc.centre, sc.pixel_size))
    known = np.asarray(sc.known[views.TOP])
    rr, cc = np.nonzero(known)
    row, col = int(np.median(rr)), int(np.median(cc))  # a pixel inside the box's top face
    angle, width_px = 0.4, 30.0
    p = grasp.pixel_to_object(jnp.int32(row), jnp.int32(col), axes, centre, ps, jnp.asarray(sc.surface[views.TOP]),
                              jnp.asarray(sc.near[views.TOP]), size)
    r = grasp.grasp_rotation(jnp.float32(angle), axes)
    t = obj_to_world(ext, sc)
    p_w, r_w = t[:3, :3] @ np.asarray(p, float) + t[:3, 3], t[:3, :3] @ np.asarray(r, float)
    assert abs(p_w[2] - 0.06) < 1e-4 and abs(p_w[0]) < 0.06 and abs(p_w[1]) < 0.03  # on the top face
    np.testing.assert_allclose(r_w[:, 2], [0, 0, -1], atol=1e-4)  # approach straight down
    np.testing.assert_allclose(r_w.T @ r_w, np.eye(3), atol=1e-5)
    np.testing.assert_allclose(np.cross(r_w[:, 2], r_w[:, 0]), r_w[:, 1], atol=1e-6)
    # forward map (Eq. 4.3) of the 3D point and of the jaw endpoints p ± (w/2)·closing
    half = width_px / 2 * float(ps)
    pts = jnp.stack([p, p + half * r[:, 0], p - half * r[:, 0]])
    c_, r_, _ = views.project(pts, axes, centre, ps, size)
    np.testing.assert_allclose([float(r_[0]), float(c_[0])], [row + 0.5, col + 0.5], atol=2e-3)
    # endpoints at (row ∓ sin θ · w/2, col ± cos θ · w/2), the original's endpoint rule
    np.testing.assert_allclose([float(r_[1]) - row - 0.5, float(c_[1]) - col - 0.5],
                               [-math.sin(angle) * 15, math.cos(angle) * 15], atol=2e-3)
    np.testing.assert_allclose([float(r_[2]) - row - 0.5, float(c_[2]) - col - 0.5],
                               [math.sin(angle) * 15, -math.cos(angle) * 15], atol=2e-3)


def test_jaw_clearance_hand_derived():
    jaws = grasp.Jaws(finger_length=0.05, finger_thickness=0.01, finger_width=0.02, tip_depth=0.0)
    # horizontal approach (+y), vertical closing axis: lower jaw centre at 0.035 - (0.02 + 0.005),
    # its box reaches thickness/2 = 0.005 lower: 0.005
    rot = jnp.stack([jnp.array([0.0, 0, 1]), jnp.cross(jnp.array([0.0, 1, 0]), jnp.array([0.0, 0, 1])),
                     jnp.array([0.0, 1, 0])], axis=1)
    assert float(grasp.jaw_clearance(jnp.array([0, 0, 0.035]), rot, 0.04, jaws)) == pytest.approx(0.005, abs=1e-7)
    assert not bool(grasp.clears_table(jnp.array([0, 0, 0.02]), rot, 0.04, jaws))
    # straight-down approach: the lowest point is the fingertip, tip_depth below the grasp point
    down = jnp.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    assert float(grasp.jaw_clearance(jnp.array([0, 0, 0.03]), down, 0.04, jaws)) == pytest.approx(0.03, abs=1e-7)
    deep = jaws._replace(tip_depth=0.02)
    assert float(grasp.jaw_clearance(jnp.array([0, 0, 0.03]), down, 0.04, deep)) == pytest.approx(0.01, abs=1e-7)


def test_endpoint_clearance_hand_derived():
    # closing axis tilted 30° out of the horizontal: the lower end point is sin 30° · w/2 below p
    c, sn = math.cos(math.pi / 6), math.sin(math.pi / 6)
    closing = jnp.array([c, 0.0, sn])
    approach = jnp.array([0.0, 1.0, 0.0])
    rot = jnp.stack([closing, jnp.cross(approach, closing), approach], axis=1)
    assert float(grasp.endpoint_clearance(jnp.array([0, 0, 0.03]), rot, 0.04)) == pytest.approx(0.02, abs=1e-7)
    # a horizontal closing axis: both end points at the grasp point's height, whatever the jaws' size
    down = jnp.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    assert float(grasp.endpoint_clearance(jnp.array([0, 0, 0.03]), down, 0.1)) == pytest.approx(0.03, abs=1e-7)


# ----------------------------------------------------------------------------- gradients

def _fd(f, x, v, eps):
    f = jax.jit(f)
    return (f(x + eps * v) - f(x - eps * v)) / (2 * eps)


def test_soft_zbuffer_gradient_matches_finite_differences():
    rng = np.random.default_rng(5)
    size = 10
    # points away from pixel-centre lines, so a small step changes no pixel's support
    pix = rng.integers(2, 7, (40, 2)) + rng.uniform(0.2, 0.8, (40, 2))
    x0 = jnp.asarray(np.c_[pix, rng.uniform(-0.02, 0.02, 40)], jnp.float32)
    wimg = jnp.asarray(rng.normal(size=(size, size)), jnp.float32)
    mask = jnp.ones(40, bool)

    def loss(x):
        z, cover = views.soft_zbuffer(x[:, 1], x[:, 0], x[:, 2], mask, size, temperature=0.01)
        return jnp.sum(jnp.where(jnp.isfinite(z), z, 0.0) * wimg) + 1e-3 * jnp.sum(cover * wimg)

    g = jax.jit(jax.grad(loss))(x0)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).max()) > 0
    for i in range(3):
        v = jnp.asarray(rng.normal(size=x0.shape), jnp.float32)
        v = v * jnp.array([1e-1, 1e-1, 1e-2])  # pixels, pixels, metres
        # measured |fd - jvp| <= 5.3e-6 (rel 4.5e-5, AMD EPYC CPU): atol + rtol·|jvp| is ~3x that
        np.testing.assert_allclose(float(_fd(loss, x0, v, 1e-2)), float(jnp.sum(g * v)), rtol=5e-5, atol=1e-5)


def test_plane_and_object_frame_gradients_match_finite_differences():
    rng = np.random.default_rng(6)
    xy = rng.uniform(-0.5, 0.5, (400, 2))
    pts = jnp.asarray(np.c_[xy, 0.01 * xy[:, 0] + rng.normal(0, 1e-3, 400)], jnp.float32)
    w = jnp.ones(400)
    v = jnp.asarray(rng.normal(size=(400, 3)) * 0.01, jnp.float32)

    def normal_z_x(p):  # x component of the PCA normal
        _, _, evecs = plane.weighted_pca(p, w)
        n = evecs[:, 0] * jnp.sign(evecs[2, 0])
        return n[0]

    g = jax.jit(jax.grad(normal_z_x))(pts)
    np.testing.assert_allclose(float(_fd(normal_z_x, pts, v, 1e-2)), float(jnp.sum(g * v)), rtol=3e-2, atol=1e-5)

    blob = jnp.asarray(rng.normal(size=(300, 3)) * [0.05, 0.02, 0.01] + [0.1, 0.2, 0.03], jnp.float32)
    mask = jnp.ones(300, bool)
    aim = jnp.array([0.0, 0.8, -0.6])
    vb = jnp.asarray(rng.normal(size=(300, 3)) * 0.01, jnp.float32)

    def frame_scalar(p):  # origin and major axis of the object frame
        t = segment.object_to_plane(p, mask, aim)
        return jnp.sum(t[:3, 3] * jnp.array([1.0, -2.0, 0.0])) + t[0, 0] + 3 * t[1, 0]

    g = jax.jit(jax.grad(frame_scalar))(blob)
    assert float(jnp.abs(g).max()) > 0
    np.testing.assert_allclose(float(_fd(frame_scalar, blob, vb, 1e-2)), float(jnp.sum(g * vb)), rtol=3e-2,
                               atol=1e-5)
