"""Verdict label maps, crop windows and their exact flips / quarter turns, and resumable runs."""

import jax
import numpy as np
import pytest

from gg.data.labels import verdict_label_maps
from gg.nets import GGCNN
from gg.nets.verdict_train import VerdictData, _augment, candidate_corners, crop_example, run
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
        xa, ma = augment(jax.random.key(i), x, maps)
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
    xw, mw = crop_example(key, x, rects, np.array([True]), np.array([True]), crop=48, max_shift=10)
    assert xw.shape == (48, 48) and mw.quality.shape == (48, 48)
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
