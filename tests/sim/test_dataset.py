"""Sim-validated dataset generation: candidate sampling, storage of the successful grasps, resume."""

from __future__ import annotations

import functools
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from gg.data.h5 import read_dataset
from gg.data.rect import corners_to_rect
from gg.sim import dataset
from gg.sim.camera import Camera, intrinsics
from gg.sim.render import render_depth
from gg.sim.types import Scenes, SimObject
from gg.types import GGError

CAM = Camera(height=96, width=96, fov_y_deg=15.0)


def _box(half=(0.025, 0.04, 0.02)) -> SimObject:
    h = np.asarray(half, np.float32)
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32) * h
    hull = trimesh.convex.convex_hull(v)
    return SimObject("box", ((np.asarray(hull.vertices, np.float32), np.asarray(hull.faces, np.int32)),), 0.1)


@pytest.fixture(scope="module")
def scenes() -> Scenes:
    # Three scenes of a 5 × 8 × 4 cm box resting flat at different places (axis-aligned: the box's
    # 5 cm side is world x).
    return Scenes([_box()], np.zeros(3, int), np.array([[0, 0, 0.02], [0.02, -0.01, 0.02], [-0.03, 0.01, 0.02]]),
                  np.tile([1.0, 0, 0, 0], (3, 1)), np.array([11, 12, 13]))


def _fake_trials(calls=None, fail_on_call=None):
    """A physics-free verdict: success iff the jaws close along the box's 5 cm side (world x, within
    15°) and the grasp point is within 4 mm of the box's centre along that axis."""

    def run(sc, grasps, key, backend):
        if calls is not None:
            calls.append(len(sc))
            if fail_on_call is not None and len(calls) == fail_on_call:
                raise RuntimeError("interrupted")
        closing = np.asarray(grasps.rotation)[:, :, 0]
        offset = np.asarray(grasps.position)[:, 0] - np.asarray(sc.position)[:, 0]
        ok = (np.abs(closing[:, 0]) > math.cos(math.radians(15))) & (np.abs(offset) < 0.004)
        return SimpleNamespace(success=ok, stage=np.where(ok, 0, 2))

    return run


def test_sampled_chords_span_the_silhouette():
    # A 20 (cols) × 30 (rows) px rectangle of height 4 cm at depth 1.46 m.
    height = jnp.zeros((64, 64)).at[10:40, 20:40].set(0.04)
    depth = jnp.full((64, 64), 1.46)
    kw = dict(n=64, focal_px=400.0, max_steps=60, margin_px=2.0)
    sample = jax.jit(functools.partial(dataset.sample_candidates, **kw), static_argnames=("sampler",))
    for sampler in ("chord", "antipodal"):
        c = sample(jax.random.key(1), height, depth, sampler=sampler, max_width_m=0.2)
        v = np.asarray(c.valid)
        assert v.sum() > 20 and np.all(v[: v.sum()])  # valid slots come first
        row, col, ang, wpx = (np.asarray(x)[v] for x in (c.row, c.col, c.angle, c.width_px))
        half = (wpx - 2.0) / 2
        for s in (1.0, -1.0):  # both chord ends sit on the rectangle's boundary (to a pixel)
            r_end, c_end = row + s * half * -np.sin(ang), col + s * half * np.cos(ang)
            dist = np.minimum.reduce([np.abs(r_end - 9.5), np.abs(r_end - 39.5), np.abs(c_end - 19.5),
                                      np.abs(c_end - 39.5)])
            assert np.all(dist < 1.0)
        # Deviation of the closing direction from the nearest edge normal (the rectangle's axes).
        dev = np.degrees(np.abs((ang + np.pi / 4) % (np.pi / 2) - np.pi / 4))
        if sampler == "antipodal":
            assert dev.max() <= math.degrees(math.atan(0.8)) + 5.0  # within the friction cone (+ pixel slack)
        else:
            assert dev.max() > 40.0  # without the antipodal test, oblique chords are kept
    # Openings beyond the gripper's are rejected: the rectangle's 20 px side is 20 · 1.46 / 400 = 7.3 cm.
    wide = sample(jax.random.key(1), height, depth, sampler="chord", max_width_m=0.2)
    narrow = sample(jax.random.key(1), height, depth, sampler="chord", max_width_m=0.05)
    width_m = lambda c: np.asarray(c.width_px)[np.asarray(c.valid)] * 1.46 / 400.0
    assert width_m(wide).max() > 0.07 and 0 < width_m(narrow).max() <= 0.05


def test_generate_stores_the_successful_grasps(scenes, tmp_path):
    calls = []
    out = tmp_path / "sim.h5"
    summary = dataset.generate_dataset(scenes, CAM, out, jax.random.key(0), n_candidates=24, scenes_per_chunk=2,
                                       run_trials_fn=_fake_trials(calls))
    ds = read_dataset(out)
    assert ds.depth.shape == (3, 96, 96) and ds.rects.shape == (3, 24, 4, 2)
    np.testing.assert_array_equal(ds.depth, render_depth(scenes, CAM))
    assert list(ds.ids) == ["scene_000000", "scene_000001", "scene_000002"]
    assert list(ds.seeds) == [11, 12, 13] and list(ds.object_names) == ["box"] * 3
    assert calls and sum(calls) == summary["data/trials"] and len(calls) == 2  # one batched run per chunk
    assert summary["data/rects"] == int(ds.rect_valid.sum()) > 0
    assert summary["data/rects"] == round(summary["sim/success"] * summary["data/trials"])
    assert summary["data/rects"] < summary["data/trials"]  # the fake physics rejected some
    rect = corners_to_rect(ds.rects[ds.rect_valid])
    # Closing along world x = image columns at the nadir (image right = -x), so θ ≈ 0 mod π, and the
    # opening spans the 5 cm side: 0.05 · f / 1.46 px + 2 px margin (± a pixel of quantisation).
    f = intrinsics(CAM).fx
    assert np.all(np.degrees(np.abs(np.asarray(rect.angle))) < 15.0 + 1e-3)
    np.testing.assert_allclose(np.asarray(rect.length), 0.05 * f / 1.46 + 2.0, atol=1.5)
    np.testing.assert_allclose(np.asarray(rect.width), np.asarray(rect.length) / 2, rtol=1e-5)
    # The stored centres are the grasps' pixels: within 4 mm (in px) of the box centre along x.
    centre_col = (CAM.width - 1) / 2  # the camera aims at each box's centre
    assert np.all(np.abs(np.asarray(rect.center)[:, 1] - centre_col) < 0.004 * f / 1.46 + 1e-3)
    # Rerunning the finished job is a no-op; other settings are refused.
    again = dataset.generate_dataset(scenes, CAM, out, jax.random.key(0), n_candidates=24, scenes_per_chunk=2,
                                     run_trials_fn=_fake_trials())
    assert again["data/scenes_run"] == 0 and again["data/rects"] == summary["data/rects"]
    with pytest.raises(GGError, match="other settings"):
        dataset.generate_dataset(scenes, CAM, out, jax.random.key(1), n_candidates=24, scenes_per_chunk=2,
                                 run_trials_fn=_fake_trials())


def test_a_changed_simulator_refuses_the_stored_labels(scenes, tmp_path, monkeypatch):
    # labels made by one simulator are not reused by another (a new step or protocol changes
    # gg.provenance.simulator_digest): the stored file is refused instead of silently kept
    out = tmp_path / "sim.h5"
    kw = dict(n_candidates=24, scenes_per_chunk=2, run_trials_fn=_fake_trials())
    dataset.generate_dataset(scenes, CAM, out, jax.random.key(0), **kw)
    monkeypatch.setattr(dataset, "simulator_digest", lambda: "another simulator")
    with pytest.raises(GGError, match="other settings"):
        dataset.generate_dataset(scenes, CAM, out, jax.random.key(0), **kw)


def test_resume_after_interruption_gives_the_same_file(scenes, tmp_path):
    kw = dict(n_candidates=24, scenes_per_chunk=2)  # as above: the compiled functions are reused
    full = tmp_path / "full.h5"
    dataset.generate_dataset(scenes, CAM, full, jax.random.key(5), run_trials_fn=_fake_trials(), **kw)
    out = tmp_path / "resumed.h5"
    calls = []
    with pytest.raises(RuntimeError, match="interrupted"):
        dataset.generate_dataset(scenes, CAM, out, jax.random.key(5), run_trials_fn=_fake_trials(calls, 2), **kw)
    assert not out.exists() and len(calls) == 2
    summary = dataset.generate_dataset(scenes, CAM, out, jax.random.key(5), run_trials_fn=_fake_trials(), **kw)
    assert summary["data/scenes_run"] == 1  # the first chunk (scenes 0, 1) was stored before the interruption
    a, b = read_dataset(full), read_dataset(out)
    for field in ("depth", "rects", "rect_valid", "ids", "seeds"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_bad_input(scenes, tmp_path):
    with pytest.raises(GGError, match="nadir"):
        dataset.generate_dataset(scenes, Camera(elevation_deg=45.0), tmp_path / "x.h5", jax.random.key(0),
                                 run_trials_fn=_fake_trials())
    with pytest.raises(GGError, match="sampler"):
        dataset.generate_dataset(scenes, CAM, tmp_path / "x.h5", jax.random.key(0), sampler="grid",
                                 run_trials_fn=_fake_trials())


def test_with_mujoco_c_trials(scenes, tmp_path):
    # The real trial protocol on MuJoCo C: the pipeline stores exactly the grasps the simulator accepted.
    from gg.sim.trials import run_trials

    verdicts = []

    def recording(sc, grasps, key, backend):
        res = run_trials(sc, grasps, key, backend=backend)
        verdicts.append(np.asarray(res.success))
        return res

    sc = scenes.take(np.array([0, 1]))
    summary = dataset.generate_dataset(sc, CAM, tmp_path / "c.h5", jax.random.key(2), n_candidates=24,
                                       scenes_per_chunk=2, backend="c", run_trials_fn=recording)
    assert summary["data/trials"] == sum(len(v) for v in verdicts) > 24
    assert summary["data/rects"] == int(np.concatenate(verdicts).sum()) >= 1
