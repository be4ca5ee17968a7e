"""gg.pipelines: the no-grasp rule, the planar choice and its reasons, the orthographic adapter and pipeline."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg import pipelines
from gg.nets.arch import Arch, Layer
from gg.ortho import EMPTY_OBJECT, NO_PLANE, OK, STATUS_NAMES, predict_grasp_6dof_batch
from gg.sim import Camera, Grasp6D, Scenes, camera_poses, grasps_from_pixels, intrinsics, make_scenes, objects, \
    render_depth, scene_targets
from gg.sim.trials import STAGE_NAMES
from gg.types import GGError

sys.path.insert(0, str(Path(__file__).resolve().parent / "ortho"))
from ortho_scenes import BOX, CYLINDER  # noqa: E402
from ortho_scenes import camera as ortho_camera  # noqa: E402
from ortho_scenes import render as ortho_render  # noqa: E402

# Nadir camera 0.5 m above a 4 cm cube, 96 px; the hand-made "network" of
# tests/search/test_sim_heuristic.py: quality peaks on the cube's top face (gain > 0), θ = 0,
# width head = width_px / 150.
CAMERA = Camera(distance_m=0.5, height=96, width=96)
HAND = Arch((Layer("conv", 1, 1),), head_kernel=1, name="hand")


def hand(width_px, quality_gain=1.0):
    return {"layers": [{"kernel": jnp.full((1, 1, 1, 1), -10.0), "bias": jnp.zeros(1)}],
            "head": {"kernel": jnp.array([quality_gain, 0.0, 0.0, 0.0]).reshape(1, 1, 1, 4),
                     "bias": jnp.array([0.0, 1.0, 0.0, width_px / 150.0])}}


@pytest.fixture(scope="module")
def cube_scenes():
    cube = objects.make_box((0.02, 0.02, 0.02), name="cube")
    sc = make_scenes([cube], 2, jax.random.key(0), nthread=2)
    return sc, np.asarray(render_depth(sc, CAMERA), np.float32), camera_poses(sc, CAMERA)


class FakeTrials:
    """run_trials stand-in: records the call; grasp i succeeds when its width exceeds 3 cm, stage
    index 1 (the first failure stage) otherwise."""

    def __init__(self):
        self.calls = []

    def __call__(self, scenes, grasps, key, *, backend):
        w = np.asarray(grasps.width)
        self.calls.append(types.SimpleNamespace(seed=np.asarray(scenes.seed).copy(), width=w.copy(), backend=backend))
        return types.SimpleNamespace(success=w > 0.03, stage=np.where(w > 0.03, 0, 1))


def _box_scenes(n):
    return Scenes([objects.make_box()], np.zeros(n, int), np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)),
                  np.arange(10, 10 + n))


def test_sim_success_counts_no_grasp_as_failure_and_never_simulates_it():
    sc = _box_scenes(5)
    width = np.array([0.05, 0.01, 0.06, 0.07, 0.02])
    grasp = Grasp6D(np.zeros((5, 3)), np.tile(np.eye(3), (5, 1, 1)), width)
    found = np.array([True, True, False, True, False])
    fake = FakeTrials()
    m = pipelines.sim_success(sc, grasp, found, jax.random.key(0), backend="c", run_trials_fn=fake)
    (call,) = fake.calls  # one call, only the scenes with a grasp, in scene order
    np.testing.assert_array_equal(call.seed, [10, 11, 13])
    np.testing.assert_array_equal(call.width, [0.05, 0.01, 0.07])
    # scenes 0 and 3 succeed; 1 fails in the simulator; 2 and 4 have no grasp: 2/5, not 2/3
    assert m["sim/trials"] == 5 and m["sim/successes"] == 2 and m["sim/success"] == 0.4
    np.testing.assert_array_equal(m["per_scene/success"], [True, False, False, True, False])
    assert list(m["per_scene/stage"]) == [STAGE_NAMES[0], STAGE_NAMES[1], "no_grasp", STAGE_NAMES[0], "no_grasp"]
    assert m["sim/stage/no_grasp"] == 2 and m[f"sim/stage/{STAGE_NAMES[1]}"] == 1
    lo, hi = m["sim/wilson95"]
    # Wilson 95 % for 2 of 5, by hand: (0.4 + z²/10 ± z·sqrt(0.048 + z²/100)) / (1 + z²/5), z = 1.96
    assert (lo, hi) == pytest.approx((0.11762, 0.76928), abs=1e-4)
    # nothing found: no simulator call at all, every scene a no_grasp failure
    fake = FakeTrials()
    m = pipelines.sim_success(sc, grasp, np.zeros(5, bool), jax.random.key(0), run_trials_fn=fake)
    assert fake.calls == [] and m["sim/success"] == 0.0 and m["sim/stage/no_grasp"] == 5
    with pytest.raises(GGError, match="found must be"):
        pipelines.sim_success(sc, grasp, found[:3], jax.random.key(0), run_trials_fn=fake)
    short = lambda s, g, k, backend: types.SimpleNamespace(success=np.ones(1, bool), stage=np.zeros(1, int))  # noqa: E731
    with pytest.raises(GGError, match="verdicts"):
        pipelines.sim_success(sc, grasp, found, jax.random.key(0), run_trials_fn=short)


def test_usable_finite_and_table_check():
    eye = np.eye(3)
    down = np.stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]], 1)  # approach -z
    pos = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, -0.05], [np.nan, 0.0, 0.05], [0.0, 0.0, 0.05]])
    g = Grasp6D(pos, np.stack([down, down, down, eye]), np.array([0.05, 0.05, 0.05, 0.05]))
    valid = np.array([True, True, True, False])
    # 1: fingertips 5 cm under the ground; 2: NaN; 3: no peak
    np.testing.assert_array_equal(pipelines.usable(g, valid), [True, False, False, False])
    np.testing.assert_array_equal(pipelines.usable(g, valid, check_table=False), [True, True, False, False])
    np.testing.assert_array_equal(pipelines.first_usable([[False, True], [False, False], [True, True]]), [1, -1, 0])


def test_planar_grasps_choice_reasons_and_width_clip(cube_scenes):
    sc, depth, poses = cube_scenes
    res = pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2)
    assert res.found.shape == (2, 2) and res.grasp.position.shape == (2, 2, 3)
    np.testing.assert_array_equal(res.choice, [0, 0])
    assert list(res.reason) == ["", ""]
    # the executor is the one of gg.sim: slot 0 equals grasps_from_pixels on the same pixels
    ref = grasps_from_pixels(depth, res.pixels.row[:, 0], res.pixels.col[:, 0], res.pixels.angle[:, 0],
                             res.pixels.width_px[:, 0], CAMERA, targets=scene_targets(sc, CAMERA))
    np.testing.assert_allclose(res.grasp.position[:, 0], ref.position, atol=1e-6)
    np.testing.assert_allclose(res.grasp.width[:, 0], ref.width, atol=1e-7)
    sg = pipelines.scene_grasps(res)
    np.testing.assert_array_equal(sg.found, [True, True])
    np.testing.assert_array_equal(sg.view, [-1, -1])
    np.testing.assert_array_equal(sg.grasp.position, res.grasp.position[:, 0])
    # a flat quality map has no peak above the threshold
    flat = pipelines.planar_grasps(HAND, hand(18.0, quality_gain=0.0), depth, poses, CAMERA)
    assert not flat.found.any() and list(flat.reason) == [pipelines.REASON_NO_PEAK] * 2
    np.testing.assert_array_equal(flat.choice, [-1, -1])
    # a negative predicted opening (the width head is linear) is clipped to 0 m, still a grasp
    neg = pipelines.planar_grasps(HAND, hand(-12.0), depth, poses, CAMERA)
    assert neg.found.all() and np.all(neg.grasp.width == 0.0)
    with pytest.raises(GGError, match="S >= 1"):
        pipelines.planar_grasps(HAND, hand(18.0), depth[:0], poses[:0], CAMERA)


def test_planar_grasps_min_height_drops_peaks_on_the_bare_table(cube_scenes):
    sc, depth, poses = cube_scenes
    res = pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2)
    z = res.grasp.position[..., 2]
    assert np.all(z[res.found] > 0.01)  # the peaks are on the cube, above the table
    low = pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2, min_height_m=0.01)
    np.testing.assert_array_equal(low.found, res.found)
    np.testing.assert_array_equal(low.choice, res.choice)
    high = pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2, min_height_m=float(z.max()) + 1e-3)
    assert not high.found.any() and list(high.reason) == [pipelines.REASON_LOW] * 2
    # a slot below the height is skipped for the next one above it
    mid = float(np.min(z[0])) + 1e-4
    if z[0, 0] < mid <= z[0, 1]:
        assert pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2, min_height_m=mid).choice[0] == 1
    with pytest.raises(GGError, match="min_height_m"):
        pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, min_height_m=float("nan"))


def test_planar_grasps_per_image_scales_match_one_scale_at_a_time(cube_scenes):
    sc, depth, poses = cube_scenes
    both = pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, k=2, scale=np.array([1.0, 0.5]))
    for i, s in enumerate((1.0, 0.5)):
        one = pipelines.planar_grasps(HAND, hand(18.0), depth[i:i + 1], poses[i:i + 1], CAMERA, k=2, scale=s)
        for a, b in zip(both.pixels, one.pixels):
            np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)[0])
        np.testing.assert_array_equal(both.grasp.position[i], one.grasp.position[0])
    with pytest.raises(GGError, match="one factor per image"):
        pipelines.planar_grasps(HAND, hand(18.0), depth, poses, CAMERA, scale=np.array([1.0, 0.5, 2.0]))


def test_execute_pixels_is_the_one_executor(cube_scenes):
    from gg.sim import baselines, executors

    # the pipelines and the baselines run the same function object (the data engine imports it too)
    assert pipelines.execute_pixels is executors.execute_pixels is baselines.execute_pixels
    assert pipelines.usable is executors.usable is baselines.usable
    _, depth, poses = cube_scenes
    rng = np.random.default_rng(0)
    row, col = rng.uniform(30, 60, (2, 2, 3)).astype(np.float32)
    angle, width = rng.uniform(-1.5, 1.5, (2, 3)).astype(np.float32), np.full((2, 3), 10.0, np.float32)
    a = executors.execute_pixels(depth, poses, row, col, angle, width, CAMERA)
    # the batched executor is the one-example executor vmapped over scenes and grasps
    b = executors.grasp_from_pixel(jnp.asarray(depth[1]), row[1, 2], col[1, 2], angle[1, 2], width[1, 2],
                                   jnp.asarray(poses[1]), camera=CAMERA)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x)[1, 2], np.asarray(y), rtol=1e-6, atol=1e-7)
    assert a.rotation.shape == (2, 3, 3, 3)
    with pytest.raises(GGError, match="poses"):
        executors.execute_pixels(depth, poses[:1], row, col, angle, width, CAMERA)


def test_ortho_to_grasp_statuses_and_placeholders():
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])  # approach -z
    r = types.SimpleNamespace(grasp=Grasp6D(position=np.array([[0.1, 0.0, 0.02]] * 4),
                                            rotation=np.stack([rot * 1.01] * 4),
                                            width=np.array([0.04, -0.01, 0.04, np.nan])),
                              status=np.array([OK, OK, NO_PLANE, OK]))
    g, found, reason = pipelines.ortho_to_grasp(r)
    np.testing.assert_array_equal(found, [True, True, False, False])
    assert list(reason) == ["", "", STATUS_NAMES[NO_PLANE], pipelines.REASON_NONFINITE]
    np.testing.assert_allclose(g.rotation[0], rot, atol=1e-6)  # re-orthonormalised
    np.testing.assert_allclose(g.width, [0.04, 0.0, 0.0, 0.0], atol=1e-7)  # clipped, placeholders 0
    np.testing.assert_array_equal(g.position[2:], 0.0)
    assert g.position.dtype == np.float32
    # one scene (no leading axis), as gg.predict_grasp_6dof returns it
    g1, f1, r1 = pipelines.ortho_to_grasp(types.SimpleNamespace(grasp=Grasp6D(*(x[0] for x in r.grasp)),
                                                                status=r.status[0]))
    assert bool(f1) and str(r1) == "" and g1.position.shape == (3,)
    np.testing.assert_array_equal(g1.rotation, g.rotation[0])


def test_ortho_grasps_batches_keys_and_keeps_failed_scenes():
    size = 200
    cam = Camera(elevation_deg=60.0, height=size, width=size)  # only its intrinsics are used
    k = intrinsics(cam)
    exts = np.stack([ortho_camera(e, size=size)[1] for e in (30, 60, 60)]).astype(np.float32)
    depth = np.stack([ortho_render(k, exts[0], size, (BOX,)), ortho_render(k, exts[1], size, (CYLINDER,)),
                      ortho_render(k, exts[2], size, ())]).astype(np.float32)
    params = {"layers": [{"kernel": -jnp.ones((1, 1, 1, 1)), "bias": jnp.full((1,), 0.5)}],
              "head": {"kernel": jnp.array([1.0, 0, 0, 0]).reshape(1, 1, 1, 4),
                       "bias": jnp.array([-0.3, 1.0, 0.0, 0.2])}}
    toy = Arch((Layer("conv", 1, 1),), head_kernel=1, name="toy")
    key = jax.random.key(3)
    sg = pipelines.ortho_grasps(toy, params, depth, exts, cam, key, batch=2)
    np.testing.assert_array_equal(sg.found, [True, True, False])  # the empty scene is kept, flagged
    assert list(sg.reason) == ["", "", STATUS_NAMES[EMPTY_OBJECT]]
    # batch i runs with fold_in(key, i); the last batch is padded with copies of its last scene
    first = jax.device_get(predict_grasp_6dof_batch(toy, params, depth[:2], k, exts[:2], jax.random.fold_in(key, 0)))
    np.testing.assert_array_equal(sg.grasp.position[:2], np.asarray(first.grasp.position, np.float32))
    np.testing.assert_array_equal(sg.view[:2], first.view)
    again = pipelines.ortho_grasps(toy, params, depth, exts, cam, key, batch=2)
    for a, b in zip(sg.grasp, again.grasp):
        np.testing.assert_array_equal(a, b)  # same key, same bits
    with pytest.raises(GGError, match="poses"):
        pipelines.ortho_grasps(toy, params, depth, exts[:2], cam, key)



def test_ortho_analytic_grasps_on_the_top_view_of_a_box():
    """The baseline off nadir: antipodal candidates on the orthographic top view of a 12 × 6 × 6 cm
    box, picked by the analytic score: the grasp comes down on the top face (approach world -z),
    closes across the narrow 6 cm side near the centre, and an empty scene keeps its status."""
    size = 200
    cam = Camera(elevation_deg=60.0, height=size, width=size)
    k = intrinsics(cam)
    exts = np.stack([ortho_camera(e, size=size)[1] for e in (30, 60, 60)]).astype(np.float32)
    depth = np.stack([ortho_render(k, exts[0], size, (BOX,)), ortho_render(k, exts[1], size, (BOX,)),
                      ortho_render(k, exts[2], size, ())]).astype(np.float32)
    sg = pipelines.ortho_analytic_grasps(depth, exts, cam, jax.random.key(0), batch=2)
    np.testing.assert_array_equal(sg.found, [True, True, False])
    assert list(sg.reason) == ["", "", STATUS_NAMES[EMPTY_OBJECT]] and list(sg.view[:2]) == [2, 2]
    for i in range(2):
        pos, rot, width = sg.grasp.position[i], sg.grasp.rotation[i], float(sg.grasp.width[i])
        np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=0.05)  # approach: straight down
        assert abs(rot[1, 0]) > 0.95  # closing along world y, the box's 6 cm side
        assert pos[2] == pytest.approx(0.06, abs=0.006) and abs(pos[0]) < 0.03 and abs(pos[1]) < 0.01
        # the chord across 6 cm, widened by the views' dilation (3 px of ~2.3 mm a side) and the 2 px margin
        assert 0.06 < width < 0.085
    again = pipelines.ortho_analytic_grasps(depth, exts, cam, jax.random.key(0), batch=2)
    np.testing.assert_array_equal(sg.grasp.position, again.grasp.position)  # same key, same bits
    with pytest.raises(GGError, match="poses"):
        pipelines.ortho_analytic_grasps(depth, exts[:2], cam, jax.random.key(0))
    with pytest.raises(GGError, match="padding"):
        pipelines.ortho_analytic_grasps(depth, exts, cam, jax.random.key(0), padding=10_000)


def test_scored_candidates_picks_the_candidate_the_network_scores_best(cube_scenes, monkeypatch):
    import gg.nets.postprocess as pp
    from gg.sim.baselines import best_candidate, sample_image_candidates

    sc, depth, poses = cube_scenes
    key = jax.random.key(3)
    ramp = np.linspace(0.0, 1.0, 96, dtype=np.float32)  # a quality that grows with the column
    real = pp.predict_maps

    def ramp_maps(arch, params, d, **kw):
        m = real(arch, params, d, **kw)
        return type(m)(np.broadcast_to(ramp, np.shape(m.quality)), m.angle, m.width_px)

    monkeypatch.setattr(pp, "predict_maps", ramp_maps)
    grasp, found, score = pipelines.scored_candidates(HAND, hand(30), depth, poses, CAMERA, key, n=16)
    cand = sample_image_candidates(depth, poses, CAMERA, key, n=16)
    col_q = ramp[np.rint(np.asarray(cand.col)).astype(int).clip(0, 95)]
    want = best_candidate(depth, poses, CAMERA, cand, np.where(np.asarray(cand.valid), col_q, -np.inf))
    assert found.all()
    np.testing.assert_array_equal(found, want[1])
    np.testing.assert_allclose(score, want[2])
    np.testing.assert_allclose(np.asarray(grasp.position), np.asarray(want[0].position))
    assert np.all(score[:, 0] > np.where(np.asarray(cand.valid), col_q, np.inf).min(1))  # not just any candidate
    monkeypatch.undo()
    # scale 1 resamples to the same image, so the same pick
    same = pipelines.scored_candidates(HAND, hand(30), depth, poses, CAMERA, key, n=16, scale=1.0)
    plain = pipelines.scored_candidates(HAND, hand(30), depth, poses, CAMERA, key, n=16)
    np.testing.assert_allclose(same[2], plain[2])
    with pytest.raises(GGError, match="needs \\(S, H, W\\) depth"):
        pipelines.scored_candidates(HAND, hand(30), depth[0], poses, CAMERA, key)


def test_candidate_quality_per_image_scales_and_the_analytic_weight(cube_scenes):
    from gg.sim.baselines import analytic_choice, analytic_scores, best_candidate, sample_image_candidates

    _, depth, poses = cube_scenes
    key = jax.random.key(3)
    cand = sample_image_candidates(depth, poses, CAMERA, key, n=16)
    one = pipelines.candidate_quality(HAND, hand(30), depth, cand, scale=1.5)
    each = pipelines.candidate_quality(HAND, hand(30), depth, cand, scale=np.array([1.5, 1.5]))
    np.testing.assert_array_equal(one, each)
    assert np.isneginf(one[~np.asarray(cand.valid)]).all() and np.isfinite(one[np.asarray(cand.valid)]).all()
    mixed = pipelines.candidate_quality(HAND, hand(30), depth, cand, scale=np.array([1.0, 1.5]))
    np.testing.assert_array_equal(mixed[1], one[1])  # image 1 at 1.5 as alone
    np.testing.assert_array_equal(mixed[0], pipelines.candidate_quality(HAND, hand(30), depth, cand)[0])
    # a weight on the analytic score: the pick maximises quality + w * analytic; a huge w is the analytic pick
    q = pipelines.candidate_quality(HAND, hand(30), depth, cand)
    a = analytic_scores(depth, poses, CAMERA, cand)
    for w in (0.5, 1e6):
        got = pipelines.scored_candidates(HAND, hand(30), depth, poses, CAMERA, key, n=16, analytic_weight=w)
        want = best_candidate(depth, poses, CAMERA, cand, q + w * a)
        np.testing.assert_allclose(np.asarray(got[0].position), np.asarray(want[0].position))
    analytic = analytic_choice(depth, poses, CAMERA, cand)[0]
    np.testing.assert_allclose(np.asarray(got[0].position), np.asarray(analytic.position))
    with pytest.raises(GGError, match="analytic_weight"):
        pipelines.scored_candidates(HAND, hand(30), depth, poses, CAMERA, key, analytic_weight=-1.0)
    with pytest.raises(GGError, match="candidate_quality needs"):
        pipelines.candidate_quality(HAND, hand(30), depth[:1], cand)


def test_with_fallback_takes_the_fallback_only_where_the_primary_has_no_grasp():
    s = 4
    primary = Grasp6D(np.zeros((s, 3)), np.tile(np.eye(3), (s, 1, 1)), np.full(s, 0.01))
    fallback = Grasp6D(np.ones((s, 3)), -np.tile(np.eye(3), (s, 1, 1)), np.full(s, 0.05))
    found = np.array([True, False, False, True])
    fallback_found = np.array([False, True, False, True])
    (g, q), f, used = pipelines.with_fallback((primary, np.arange(s)), found, (fallback, -np.arange(s)),
                                              fallback_found)
    np.testing.assert_array_equal(used, [False, True, False, False])  # scene 2: neither; scene 3: the primary's
    np.testing.assert_array_equal(f, [True, True, False, True])
    np.testing.assert_array_equal(g.position[:, 0], [0, 1, 0, 0])
    np.testing.assert_array_equal(g.rotation[:, 0, 0], [1, -1, 1, 1])
    np.testing.assert_array_equal(g.width, [0.01, 0.05, 0.01, 0.01])
    np.testing.assert_array_equal(q, [0, -1, 2, 3])
    with pytest.raises(GGError, match="one shape"):
        pipelines.with_fallback(primary, found, fallback, fallback_found[:3])
    with pytest.raises(GGError, match="equal shape"):
        pipelines.with_fallback(primary, found, fallback._replace(width=np.zeros(3)), fallback_found)
