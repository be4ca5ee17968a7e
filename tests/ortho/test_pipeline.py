"""The orthographic pipeline end to end: poses, statuses, errors, batching, determinism, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ortho_scenes import BOX, CYLINDER, Box, camera, render, scene

from gg.nets.arch import Arch, Layer
from gg.ortho import pipeline as P
from gg.ortho.pipeline import (EMPTY_OBJECT, NO_DEPTH, NO_GRASP, NO_PLANE, OK, OUTSIDE_ROI, OrthoSettings,
                               predict_grasp_6dof, predict_grasp_6dof_batch)
from gg.types import GGError

SIZE = 200
# A one-pixel "network" whose quality is highest where the synthetic surface is nearest to the
# virtual camera: quality = relu(0.5 - x) - 0.3 on the mean-subtracted image x; angle 0
# (cos 2θ = 1, sin 2θ = 0); width = 0.2 · 150 = 30 px. Real weights are used in the slow test.
TOY = Arch((Layer("conv", 1, 1),), head_kernel=1, name="toy")


def toy_params(quality_bias=-0.3):
    return {"layers": [{"kernel": -jnp.ones((1, 1, 1, 1)), "bias": jnp.full((1,), 0.5)}],
            "head": {"kernel": jnp.array([1.0, 0, 0, 0]).reshape(1, 1, 1, 4),
                     "bias": jnp.array([quality_bias, 1.0, 0.0, 0.2])}}


def box_distance(p, box=BOX):
    """Chebyshev-style distance of a point to the axis-aligned box surface (0 on the surface)."""
    q = np.abs(np.asarray(p) - np.asarray(box.centre)) - np.asarray(box.half)
    return float(np.max(q))


@pytest.fixture(scope="module")
def params():
    return toy_params()


@pytest.fixture(scope="module")
def results(params):
    out = {}
    for e in (30, 60):
        d, k, ext = scene(e, (BOX,), size=SIZE)
        out[e] = (d, k, ext, jax.device_get(predict_grasp_6dof(TOY, params, d, k, ext, jax.random.key(0))))
    return out


@pytest.mark.parametrize("elev", [30, 60])
def test_pose_on_the_box_from_the_camera_side(results, elev):
    d, k, ext, r = results[elev]
    assert int(r.status) == OK
    rot = np.asarray(r.grasp.rotation, float)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-5)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(np.cross(rot[:, 2], rot[:, 0]), rot[:, 1], atol=1e-5)
    assert abs(box_distance(r.grasp.position)) < 3e-3  # the visible surface point
    assert rot[:, 2] @ (np.asarray(r.grasp.position) - ext[:3, 3]) > 0  # approach from the camera's side
    assert int(r.view) == int(np.argmax(r.entropy))  # selection by the scores (not §9.2.2's bug)
    np.testing.assert_array_equal(r.scores, r.entropy)
    g = r.grasps
    assert float(r.grasp.width) == pytest.approx(float(g.width_px[r.choice]) * float(r.pixel_size), rel=1e-6)
    assert float(r.grasp.width) == pytest.approx(30 * float(r.pixel_size), rel=1e-3)  # toy width head
    assert r.images.shape == (3, 300, 300) and np.all(np.isfinite(r.images))
    np.testing.assert_allclose(r.plane_normal, [0, 0, 1], atol=1e-4)
    assert bool(g.valid[r.choice]) and float(r.clearance[r.choice]) >= 0


def test_views_chosen_by_their_scores(results):
    # 30°: the front view (camera-facing side) has the most entropy; 60°: the top
    assert int(results[30][3].view) == 0 and int(results[60][3].view) == 2
    ent, mass = jnp.array([1.0, 3.0, 2.0]), jnp.array([5.0, 1.0, 9.0])
    assert int(P.select_view(ent, mass, "entropy")[0]) == 1
    assert int(P.select_view(ent, mass, "mass")[0]) == 2
    for i, name in enumerate(("front", "side", "top")):
        assert int(P.select_view(ent, mass, name)[0]) == i


def test_top_view_grasp_world_pose(results):
    # 60°: entropy picks the top view; the approach is straight down onto the top face
    r = results[60][3]
    assert int(r.view) == 2
    np.testing.assert_allclose(r.grasp.rotation[:, 2], [0, 0, -1], atol=1e-4)
    assert float(r.grasp.position[2]) == pytest.approx(0.06, abs=1e-4)
    assert abs(float(r.grasp.rotation[2, 0])) < 1e-4  # horizontal closing axis


def test_same_key_same_output_and_no_recompile(results, params):
    d, k, ext, r0 = results[60]
    n = P._grasp_6dof_jit._cache_size()
    r1 = jax.device_get(predict_grasp_6dof(TOY, params, d, k, ext, jax.random.key(0)))
    assert P._grasp_6dof_jit._cache_size() == n
    for a, b in zip(jax.tree.leaves(r0), jax.tree.leaves(r1)):
        np.testing.assert_array_equal(a, b)
    r2 = predict_grasp_6dof(TOY, params, d, k, ext, jax.random.key(7))  # another RANSAC sample, same plane
    np.testing.assert_allclose(r2.grasp.position, r0.grasp.position, atol=1e-4)


def _status_scenes():
    k, ext = camera(60, size=SIZE)
    rng = np.random.default_rng(0)
    far_box = Box(centre=(0.0, -0.65, 0.03), half=(0.06, 0.03, 0.03))  # visible, but beyond TIGHT_ROI
    return k, ext, {
        NO_DEPTH: np.full((SIZE, SIZE), np.nan, np.float32),
        NO_PLANE: rng.uniform(0.5, 3.0, (SIZE, SIZE)).astype(np.float32),
        EMPTY_OBJECT: render(k, ext, SIZE, ()),
        OUTSIDE_ROI: render(k, ext, SIZE, (far_box,)),
    }


TIGHT_ROI = OrthoSettings(roi=(-0.5, 0.5, -0.5, 0.5, -0.01, 1.0))  # ±0.5 m, up to 1 m (plane frame)


def test_bad_scenes_give_their_status_or_error(params):
    k, ext, cases = _status_scenes()
    for status, depth in cases.items():
        r = predict_grasp_6dof(TOY, params, depth, k, ext, jax.random.key(0), raw_status=True, settings=TIGHT_ROI)
        assert int(r.status) == status, P.STATUS_NAMES[status]
        with pytest.raises(GGError, match=P.STATUS_NAMES[status].split(" (")[0]):
            predict_grasp_6dof(TOY, params, depth, k, ext, jax.random.key(0), settings=TIGHT_ROI)
    # with the default (the thesis's ±2 m) ROI the far box is the object
    far = cases[OUTSIDE_ROI]
    assert int(predict_grasp_6dof(TOY, params, far, k, ext, jax.random.key(0), raw_status=True).status) == OK
    # a network that finds no peak: status NO_GRASP, never a silent pose
    d, k, ext = scene(60, (BOX,), size=SIZE)
    r = predict_grasp_6dof(TOY, toy_params(-1.0), d, k, ext, jax.random.key(0), raw_status=True)
    assert int(r.status) == NO_GRASP and not np.any(r.grasps.valid)
    with pytest.raises(GGError, match="no grasp"):
        predict_grasp_6dof(TOY, toy_params(-1.0), d, k, ext, jax.random.key(0))


def test_collision_rule_endpoints_against_jaws(params):
    """The toy network's angle is 0, so a front-view grasp closes horizontally with the jaws'
    width (column 1) vertical: the jaw rule's clearance is the end points' minus finger_width / 2,
    candidate by candidate, and the end-point rule accepts what the jaw rule accepts and more."""
    d, k, ext = scene(60, (BOX,), size=SIZE)
    out = {}
    for rule in P.COLLISIONS:
        out[rule] = jax.device_get(predict_grasp_6dof(TOY, params, d, k, ext, jax.random.key(0), view="front",
                                                      settings=OrthoSettings(collision=rule), raw_status=True))
    jaws, ends = out["jaws"], out["endpoints"]
    valid = np.asarray(jaws.grasps.valid)
    assert valid.sum() >= 2
    np.testing.assert_array_equal(np.asarray(ends.grasps.row), np.asarray(jaws.grasps.row))
    np.testing.assert_allclose(np.asarray(jaws.clearance)[valid],
                               np.asarray(ends.clearance)[valid] - P.Jaws().finger_width / 2, atol=1e-5)
    with pytest.raises(GGError, match="collision"):
        predict_grasp_6dof(TOY, params, d, k, ext, jax.random.key(0), settings=OrthoSettings(collision="none"))


def test_bad_input_raises(params):
    d, k, ext = scene(60, (BOX,), size=SIZE)
    key = jax.random.key(0)
    bad = [
        (dict(depth_m=(d * 1000).astype(np.int32)), "float"),
        (dict(depth_m=d[None]), "shape"),
        (dict(extrinsics=ext[:3]), "extrinsics"),
        (dict(extrinsics=ext * 2), "rotation"),
        (dict(intrinsics=(1.0, 2.0)), "intrinsics"),
        (dict(intrinsics=k._replace(fx=-1.0)), "fx"),
        (dict(view="best"), "view"),
        (dict(padding=200), "padding"),
        (dict(k=0), "k must"),
        (dict(params={"layers": []}), "params|layers"),
        (dict(arch=Arch((Layer("conv", 1, 2, stride=2, padding="VALID"),), head_kernel=1), params=None), "params"),
    ]
    base = dict(arch=TOY, params=params, depth_m=d, intrinsics=k, extrinsics=ext, key=key)
    for change, msg in bad:
        kw = {**base, **change}
        with pytest.raises(GGError, match=msg):
            predict_grasp_6dof(kw.pop("arch"), kw.pop("params"), kw.pop("depth_m"), kw.pop("intrinsics"),
                               kw.pop("extrinsics"), kw.pop("key"), **kw)


def test_batch_equals_single_and_keeps_failures(params):
    k, ext60 = camera(60, size=SIZE)
    _, ext30 = camera(30, size=SIZE)
    depth = np.stack([render(k, ext30, SIZE, (BOX,)), render(k, ext60, SIZE, (CYLINDER,)), render(k, ext60, SIZE, ())])
    exts = np.stack([ext30, ext60, ext60])
    key = jax.random.key(3)
    rb = jax.device_get(predict_grasp_6dof_batch(TOY, params, depth, k, exts, key))
    np.testing.assert_array_equal(rb.status, [OK, OK, EMPTY_OBJECT])  # the failing scene is kept, flagged
    assert rb.grasp.position.shape == (3, 3) and rb.images.shape == (3, 3, 300, 300)
    keys = jax.random.split(key, 3)
    for i in range(2):
        r = predict_grasp_6dof(TOY, params, depth[i], k, exts[i], keys[i])
        np.testing.assert_allclose(rb.grasp.position[i], r.grasp.position, atol=1e-5)
        np.testing.assert_allclose(rb.grasp.rotation[i], r.grasp.rotation, atol=1e-5)
        assert int(rb.view[i]) == int(r.view)
    assert float(rb.grasp.position[1, 2]) == pytest.approx(0.10, abs=2e-3) or abs(
        np.hypot(*rb.grasp.position[1, :2]) - 0.03) < 3e-3  # on the cylinder's cap or side


def test_pose_gradients_scale_and_camera_pose(params):
    """Differentiable geometry: d(position)/d(depth) along a scaling of the scene about the camera is
    position - camera centre (every length scales; pixels and masks do not move), and
    d(position)/d(camera translation) is the identity."""
    d, k, ext = scene(60, (BOX,), size=SIZE)
    key = jax.random.key(0)

    d = jnp.asarray(np.where(np.isfinite(d), d, 0.0))  # inf (sky) pixels have no tangent
    e = jnp.asarray(ext, jnp.float32)
    t0, v = e[:3, 3], jnp.array([0.3, -0.2, 0.5])

    @jax.jit
    def pos_jvp(s, t, ds, dt):
        f = lambda s, t: P.grasp_6dof(TOY, params, d * s, k, e.at[:3, 3].set(t), key).grasp.position
        return jax.jvp(f, (s, t), (ds, dt))

    p0, dp = pos_jvp(1.0, t0, 1.0, jnp.zeros(3))
    # measured 2.4e-8 m (AMD EPYC, jax 0.10.2 CPU); 1e-6 m is a float32 floor (8 ulp at 1 m), not 3x
    np.testing.assert_allclose(dp, np.asarray(p0) - ext[:3, 3], atol=1e-6)
    # (No finite differences here: the grasp pixel is piecewise constant, and float rounding of a
    # scaled scene moves pixel boundaries, so a finite step can jump one pixel. The stages have their
    # own finite-difference tests in test_geometry.py.)
    _, dt = pos_jvp(1.0, t0, 0.0, v)
    np.testing.assert_allclose(dt, v, atol=1e-6)  # camera translation moves the grasp rigidly


def test_soft_zbuffer_pipeline_is_differentiable():
    d, k, ext = scene(60, (BOX,), size=SIZE)
    settings = OrthoSettings(soft_temperature=1e-3)
    d = jnp.asarray(np.where(np.isfinite(d), d, 0.0))

    def loss(depth):
        sc = P.ortho_scene(depth, k, jax.random.key(0), settings=settings)
        return jnp.sum(sc.images[:, 120:180, 120:180]), sc.status

    (val, status), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(d)
    g = np.asarray(g)
    assert int(status) == OK and np.all(np.isfinite(g)) and np.abs(g).max() > 0


@pytest.mark.slow
def test_end_to_end_500px_with_published_ggcnn(shared_weights):
    from gg.nets.keras_import import load_keras

    arch, params = load_keras(shared_weights / "ggcnn_rss_epoch29.hdf5")
    for e, shape in ((30, BOX), (60, CYLINDER)):
        d, k, ext = scene(e, (shape,), size=500)
        r = predict_grasp_6dof(arch, params, d, k, ext, jax.random.key(0))
        assert int(r.status) == OK
        rot = np.asarray(r.grasp.rotation)
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-5)
        assert rot[:, 2] @ (np.asarray(r.grasp.position) - ext[:3, 3]) > 0
        assert 0.005 < float(r.grasp.width) < 0.15
        if shape is BOX:
            assert abs(box_distance(r.grasp.position)) < 3e-3
        else:
            p = np.asarray(r.grasp.position)
            assert (abs(p[2] - 0.10) < 2e-3 and np.hypot(*p[:2]) < 0.031) or abs(np.hypot(*p[:2]) - 0.03) < 3e-3


def test_an_ensemble_runs_as_the_mean_network():
    # The toy's heads are linear in their bias, so an ensemble of quality biases -0.2 and -0.4 has the
    # raw maps of one toy with bias -0.3 (gg.nets.ensemble: the members' mean maps): the same result.
    from gg.nets import ensemble

    d, k, ext = scene(60, (BOX,), size=SIZE)
    pair = ensemble.stack([toy_params(-0.2), toy_params(-0.4)])
    got = jax.device_get(predict_grasp_6dof(TOY, pair, d, k, ext, jax.random.key(0)))
    want = jax.device_get(predict_grasp_6dof(TOY, toy_params(-0.3), d, k, ext, jax.random.key(0)))
    assert int(got.status) == OK
    np.testing.assert_allclose(got.grasp.position, want.grasp.position, atol=1e-6)
    np.testing.assert_allclose(got.grasps.quality, want.grasps.quality, atol=1e-6)


def test_settings_record_leaves_out_later_fields_while_off():
    import dataclasses

    from gg.ortho import OrthoSettings, settings_record

    full = dataclasses.asdict(OrthoSettings())
    assert settings_record(OrthoSettings()) == {k: v for k, v in full.items() if k != "tta"}
    assert settings_record(OrthoSettings(tta=True)) == {**full, "tta": True}
