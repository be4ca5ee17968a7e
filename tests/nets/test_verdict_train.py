"""Verdict label maps, crop windows and their exact flips / quarter turns, and resumable runs."""

import jax
import numpy as np
import pytest

from gg.data.labels import verdict_label_maps, verdict_masked_maps
from gg.nets import GGCNN
from gg.nets.verdict_train import (VerdictData, _augment, candidate_corners, crop_example, make_optimizer,
                                   masked_loss, run)
from gg.types import GGError


def _rects(rows, cols, angles, widths):
    return candidate_corners(np.array(rows), np.array(cols), np.array(angles), np.array(widths))


def test_quality_is_the_local_success_rate():
    # Two horizontal candidates 30 px long (centre third: 10 px along the opening, jaw 15 px), centres 4 px
    # apart along the rows: pixels covered by both read 1/2, by the success only 1, by the failure only 0.
    rects = _rects([20.3, 24.3], [30.3, 30.3], [0.0, 0.0], [30.0, 30.0])
    m = verdict_label_maps(rects, np.array([True, True]), np.array([True, False]), shape=(48, 64))
    q = np.asarray(m.quality)
    assert q[14, 30] == 1.0  # rows 13..27 are the success's jaw extent, 17..31 the failure's
    assert q[22, 30] == 0.5
    assert q[30, 30] == 0.0 and q[30, 30] == q[0, 0]
    assert set(np.unique(q)) == {0.0, 0.5, 1.0}
    # An invalid slot draws nothing.
    m2 = verdict_label_maps(rects, np.array([True, False]), np.array([True, True]), shape=(48, 64))
    assert np.asarray(m2.quality)[22, 30] == 1.0


def test_successful_candidates_set_the_angle_where_they_overlap_failures():
    rects = _rects([24.2, 24.2], [24.2, 24.2], [0.0, np.pi / 4], [30.0, 30.0])
    for order in ([True, False], [False, True]):
        success = np.array(order)
        m = verdict_label_maps(rects, np.array([True, True]), success, shape=(48, 48))
        won = 0.0 if order[0] else np.pi / 4
        np.testing.assert_allclose(float(m.cos2[24, 24]), np.cos(2 * won), atol=1e-6)
        np.testing.assert_allclose(float(m.sin2[24, 24]), np.sin(2 * won), atol=1e-6)


def test_masked_maps_learn_angle_and_width_only_from_successes():
    # A success at 0° overlapping a failure at 45°, and a second success at 90° overlapping the first.
    rects = _rects([24.2, 24.2, 24.2], [24.2, 24.2, 24.2], [0.0, np.pi / 4, np.pi / 2], [30.0, 30.0, 20.0])
    valid = np.array([True, True, True])
    maps, mask = verdict_masked_maps(rects, valid, np.array([True, False, False]), shape=(48, 48))
    dense = verdict_label_maps(rects, valid, np.array([True, False, False]), shape=(48, 48))
    np.testing.assert_array_equal(np.asarray(maps.quality), np.asarray(dense.quality))
    mask = np.asarray(mask)
    assert mask[24, 24] and not mask[0, 0]
    # Pixels covered by the failure only are not in the mask; inside it the angle is the success's.
    only_failure = (np.asarray(dense.quality) == 0) & (np.asarray(verdict_label_maps(
        rects, np.array([False, True, False]), np.array([False, False, False]), shape=(48, 48)).quality) == 0)
    assert not (mask & ~np.asarray(verdict_masked_maps(rects, np.array([True, False, False]), np.ones(3, bool),
                                                       shape=(48, 48))[1])).any()
    assert only_failure.any()
    np.testing.assert_allclose(np.asarray(maps.cos2)[mask], 1.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(maps.width)[mask], 30 / 150, atol=1e-6)
    # Two successes: the mean of their (cos 2θ, sin 2θ) and widths where both cover, whatever their order.
    for order in ([0, 2], [2, 0]):
        r2, ok = rects[order], np.array([True, True])
        m2, k2 = verdict_masked_maps(r2, ok, ok, shape=(48, 48))
        assert bool(np.asarray(k2)[24, 24])
        np.testing.assert_allclose(float(m2.cos2[24, 24]), 0.0, atol=1e-6)  # (cos 0 + cos π) / 2
        np.testing.assert_allclose(float(m2.width[24, 24]), 25 / 150, atol=1e-6)
    # "success_mean" trains every head on every pixel with these maps; "masked" with their mask.
    from gg.nets.verdict_train import training_maps

    for loss, want_mask in (("success_mean", np.ones((48, 48), bool)), ("masked", mask)):
        m_l, k_l = training_maps(rects, valid, np.array([True, False, False]), shape=(48, 48), loss=loss)
        np.testing.assert_array_equal(np.asarray(k_l), want_mask)
        np.testing.assert_array_equal(np.asarray(m_l.cos2), np.asarray(maps.cos2))
    with pytest.raises(GGError, match="loss must be one of"):
        training_maps(rects, valid, valid, shape=(48, 48), loss="l1")
    # No success: an empty mask and background angle and width.
    m0, k0 = verdict_masked_maps(rects, valid, np.zeros(3, bool), shape=(48, 48))
    assert not np.asarray(k0).any() and float(np.asarray(m0.quality).max()) == 0.0
    assert float(np.asarray(m0.cos2).min()) == 1.0 and float(np.asarray(m0.width).max()) == 0.0


def test_masked_loss_with_a_full_mask_is_the_dense_loss_and_ignores_unmasked_angles():
    from gg.nets import init
    from gg.nets.train import loss_fn
    from gg.types import GraspMaps

    rng = np.random.default_rng(1)
    params = init(jax.random.key(0), GGCNN)
    x = rng.normal(scale=0.01, size=(2, 36, 36, 1)).astype(np.float32)
    t = GraspMaps(*(rng.uniform(-1, 1, (2, 36, 36)).astype(np.float32) for _ in range(4)))
    dense, _ = loss_fn(GGCNN, params, x, t)
    full, _ = masked_loss(GGCNN, params, x, t, np.ones((2, 36, 36), bool))
    np.testing.assert_allclose(float(full), float(dense), rtol=1e-5)
    mask = np.zeros((2, 36, 36), bool)
    mask[:, 10:20, 10:20] = True
    base, heads = masked_loss(GGCNN, params, x, t, mask)
    moved = t._replace(cos2=np.where(mask, t.cos2, 5.0), width=np.where(mask, t.width, -3.0))
    same, _ = masked_loss(GGCNN, params, x, moved, mask)
    assert float(same) == float(base)
    _, none = masked_loss(GGCNN, params, x, t, np.zeros((2, 36, 36), bool))
    assert float(none["cos2"]) == 0.0 and float(none["quality"]) == float(heads["quality"])


def test_cosine_schedule_decays_to_a_tenth():
    import optax

    sched = optax.cosine_decay_schedule(1e-3, 10, alpha=0.1)
    assert float(sched(0)) == pytest.approx(1e-3) and float(sched(10)) == pytest.approx(1e-4)
    with pytest.raises(GGError, match="schedule must be one of"):
        make_optimizer(1e-3, "linear", 10)


def _transform_points(pts, flip, turns, size):
    # The pixel map of _augment: a left-right flip (col -> size-1-col), then `turns` counter-clockwise
    # quarter turns as jnp.rot90 ((r, c) -> (size-1-c, r)).
    r, c = pts[..., 0], pts[..., 1]
    if flip:
        c = size - 1 - c
    for _ in range(turns):
        r, c = size - 1 - c, r
    return np.stack([r, c], -1)


def test_flips_and_quarter_turns_transform_labels_exactly():
    size = 48
    rects = _rects([20.37], [26.61], [0.4], [22.3])
    valid, success = np.array([True]), np.array([True])
    maps = verdict_label_maps(rects, valid, success, shape=(size, size))
    x = np.arange(size * size, dtype=np.float32).reshape(size, size)  # every pixel unique: shows the transform
    augment = jax.jit(_augment)
    draw = jax.jit(lambda r: verdict_label_maps(r, valid, success, shape=(size, size)))
    seen = set()
    for i in range(200):
        if len(seen) == 8:
            break
        mask = np.asarray(maps.quality) > 0
        xa, ma, mask_a = augment(jax.random.key(i), x, maps, mask)
        xa = np.asarray(xa)
        combos = [(f, t) for f in (False, True) for t in range(4)
                  if np.array_equal(np.rot90(x[:, ::-1] if f else x, t), xa)]
        assert len(combos) == 1
        if combos[0] in seen:
            continue
        seen.add(combos[0])
        flip, turns = combos[0]
        # Labels drawn from the transformed rectangle equal the transformed labels.
        expect = draw(_transform_points(rects, flip, turns, size))
        np.testing.assert_array_equal(np.asarray(ma.quality), np.asarray(expect.quality))
        np.testing.assert_array_equal(np.asarray(mask_a), np.asarray(expect.quality) > 0)
        inside = np.asarray(expect.quality) > 0
        for name in ("cos2", "sin2", "width"):
            np.testing.assert_allclose(np.asarray(getattr(ma, name))[inside], np.asarray(getattr(expect, name))[inside],
                                       atol=1e-5, err_msg=f"{name} flip={flip} turns={turns}")
    assert len(seen) == 8


def test_crop_window_moves_the_labels_with_the_input():
    h = 96
    x = np.random.default_rng(0).normal(size=(h, h)).astype(np.float32)
    rects = _rects([48.3], [47.7], [0.2], [20.0])
    key = jax.random.key(3)
    xw, mw, maskw = crop_example(key, x, rects, np.array([True]), np.array([True]), crop=48, max_shift=10)
    assert xw.shape == (48, 48) and mw.quality.shape == (48, 48) and bool(np.asarray(maskw).all())
    assert 0 < float(np.asarray(mw.quality).sum()) < 48 * 48
    # The window is a (possibly turned / flipped) crop of x: its values all come from x.
    assert np.isin(np.asarray(xw), x).all()


def test_run_resumes_and_refuses_other_settings(tmp_path):
    rng = np.random.default_rng(0)
    n = 4
    x = rng.normal(scale=0.01, size=(n, 48, 48)).astype(np.float32)
    rects = _rects(rng.uniform(20, 28, (n, 3)), rng.uniform(20, 28, (n, 3)), rng.uniform(-1, 1, (n, 3)),
                   rng.uniform(8, 16, (n, 3)))
    data = VerdictData(x, rects, np.ones((n, 3), bool), rng.uniform(size=(n, 3)) < 0.5)
    kw = dict(seed=0, batch_size=2, lr=1e-3, crop=36, max_shift=4, settings={"data": "x"},
              evaluate_fn=lambda a, p, e: {"val/score": float(-e)}, select="val/score", progress=False)
    full = run(GGCNN, data, tmp_path / "a", epochs=2, **kw)
    part = run(GGCNN, data, tmp_path / "b", epochs=1, **kw)
    assert part["best_epoch"] == 1
    resumed = run(GGCNN, data, tmp_path / "b", epochs=2, **kw)
    assert [h["train/loss"] for h in resumed["history"]] == [h["train/loss"] for h in full["history"]]
    assert full["best_epoch"] == 1  # the select metric is highest at epoch 1
    from gg.nets.checkpoint import load_checkpoint

    a = load_checkpoint(tmp_path / "a" / "last.msgpack").params
    b = load_checkpoint(tmp_path / "b" / "last.msgpack").params
    for la, lb in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))
    with pytest.raises(GGError, match="other settings.*lr"):
        run(GGCNN, data, tmp_path / "b", epochs=3, **{**kw, "lr": 2e-3})
    with pytest.raises(GGError, match="other settings.*loss"):
        run(GGCNN, data, tmp_path / "b", epochs=3, **{**kw, "loss": "masked"})
    cos = {**kw, "loss": "masked", "schedule": "cosine"}
    full_c = run(GGCNN, data, tmp_path / "ca", epochs=2, **cos)
    with pytest.raises(GGError, match="other settings.*total_steps"):  # a cosine run's length is fixed
        run(GGCNN, data, tmp_path / "ca", epochs=3, **cos)
    # Interrupted after epoch 1 (the evaluation of epoch 2 fails), then resumed: the same bits as `ca`.
    def fail_at_2(a, p, e):
        if e == 2:
            raise RuntimeError("interrupted")
        return {"val/score": float(-e)}

    with pytest.raises(RuntimeError, match="interrupted"):
        run(GGCNN, data, tmp_path / "cb", epochs=2, **{**cos, "evaluate_fn": fail_at_2})
    resumed_c = run(GGCNN, data, tmp_path / "cb", epochs=2, **cos)
    assert resumed_c["history"] == full_c["history"]
    a, b = (load_checkpoint(tmp_path / d / "last.msgpack").params for d in ("ca", "cb"))
    for la, lb in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))
    assert full_c["history"][0]["train/loss"] != full["history"][0]["train/loss"]  # another loss
    with pytest.raises(GGError, match="loss must be one of"):
        run(GGCNN, data, tmp_path / "cd", epochs=1, **{**kw, "loss": "huber"})
    with pytest.raises(GGError, match="batch_size"):
        run(GGCNN, data, tmp_path / "c", epochs=1, **{**kw, "batch_size": 0})


@pytest.mark.slow
def test_kill_9_mid_training_resumes_to_the_same_bits(tmp_path):
    # A real SIGKILL at a random point of the second epoch; the rerun ends with the params of an
    # uninterrupted run (one checkpoint per epoch, written atomically).
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time
    from pathlib import Path

    from gg.nets.checkpoint import load_checkpoint

    root = Path(__file__).resolve().parents[2]
    script = textwrap.dedent(f"""
        import sys, numpy as np
        sys.path.insert(0, {str(root)!r})
        from gg.nets import GGCNN
        from gg.nets.verdict_train import VerdictData, candidate_corners, run
        rng = np.random.default_rng(0)
        n = 8
        x = rng.normal(scale=0.01, size=(n, 48, 48)).astype(np.float32)
        rects = candidate_corners(rng.uniform(20, 28, (n, 3)), rng.uniform(20, 28, (n, 3)),
                                  rng.uniform(-1, 1, (n, 3)), rng.uniform(8, 16, (n, 3)))
        data = VerdictData(x, rects, np.ones((n, 3), bool), rng.uniform(size=(n, 3)) < 0.5)
        run(GGCNN, data, sys.argv[1], epochs=3, seed=0, batch_size=2, lr=1e-3, crop=36, max_shift=4,
            settings={{}}, evaluate_fn=lambda a, p, e: {{"val/score": 0.0}}, select="val/score", progress=False)
    """)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    subprocess.run([sys.executable, "-c", script, str(tmp_path / "full")], env=env, check=True)
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "killed")], env=env)
    t0 = time.time()
    while not (tmp_path / "killed" / "epoch_001.msgpack").is_file() and time.time() - t0 < 300:
        time.sleep(0.02)
    time.sleep(float(np.random.default_rng().uniform(0, 0.5)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert load_checkpoint(tmp_path / "killed" / "last.msgpack").meta["epoch"] in (1, 2, 3)
    subprocess.run([sys.executable, "-c", script, str(tmp_path / "killed")], env=env, check=True)
    a = load_checkpoint(tmp_path / "full" / "last.msgpack")
    b = load_checkpoint(tmp_path / "killed" / "last.msgpack")
    assert a.meta["history"] == b.meta["history"]
    for la, lb in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))


def test_rescale_keeps_each_candidate_on_its_pixels():
    from gg.nets.verdict_train import rescale_verdict_data

    x = np.zeros((3, 90, 90), np.float32)
    x[:, 30:34, 50:54] = 1.0  # a 4 px marker centred on (31.5, 51.5), inside every kept window
    rects = _rects([[31.5]] * 3, [[51.5]] * 3, [[0.0]] * 3, [[8.0]] * 3)
    data = VerdictData(x, rects, np.ones((3, 1), bool), np.array([[True], [False], [True]]))
    out = rescale_verdict_data(data, [2.0, 0.5, 1.0], 72)
    assert out.x.shape == (3, 72, 72)
    np.testing.assert_array_equal(out.valid, data.valid)
    np.testing.assert_array_equal(out.success, data.success)
    for i, s in enumerate((2.0, 0.5, 1.0)):
        c = out.rects[i, 0].mean(0)
        assert np.ptp(out.rects[i, 0, :, 1]) == pytest.approx(8.0 * s, abs=1e-4)  # the opening scales
        r, q = int(round(c[0])), int(round(c[1]))
        assert out.x[i, r, q] == 1.0  # the candidate's centre still sits on the marker
        rows, cols = np.nonzero(out.x[i] == 1.0)  # the resampled marker's centre, independently
        np.testing.assert_allclose(c, [rows.mean(), cols.mean()], atol=0.1)  # the half-pixel convention
        assert out.x[i].sum() == pytest.approx(16.0 * s * s, rel=0.3)  # the marker's area scales by s²
    # scale 1 and the full size is the identity
    same = rescale_verdict_data(data, [1.0, 1.0, 1.0], 90)
    np.testing.assert_array_equal(same.x, x)
    np.testing.assert_allclose(same.rects, rects, atol=1e-5)
    with pytest.raises(GGError, match="one scale per image"):
        rescale_verdict_data(data, [1.0, 1.0], 72)
    with pytest.raises(GGError, match="finite"):
        rescale_verdict_data(data, [1.0, float("nan"), 1.0], 72)
