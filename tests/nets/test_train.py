"""Training: the loss by hand, RMSProp steps that learn, no recompilation, IoU wiring, kill/resume."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.nets.checkpoint import load_checkpoint
from gg.data.h5 import write_dataset
from gg.data.rect import grasps_to_corners
from gg.nets import train as T
from gg.nets.arch import SHALLOW, Arch, init
from gg.nets.postprocess import predict_grasp
from gg.types import GGError, GraspMaps
from helpers import box_images

# Tiny but real: the thesis's "shallow" net (488 params, strided convs and transposed convs as
# GG-CNN) on 64 px images. tests/test_cli.py trains the same arch on the same shapes, so the
# compiled epoch / evaluation functions are shared when both files run in one session.
TINY = SHALLOW
SIZE = 64


def _np_params(arch, seed, scale=0.3):
    """Params from a seeded numpy Generator (much faster than eager `init` on a loaded CPU)."""
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(lambda: init(jax.random.key(0), arch))
    return jax.tree.map(lambda s: jnp.asarray(rng.uniform(-scale, scale, s.shape), jnp.float32), shapes)


def _scene(rng, n):
    return T.Data(*map(jnp.asarray, box_images(rng, n, SIZE)))


@pytest.fixture(scope="module")
def data():
    return _scene(np.random.default_rng(0), 10)


def test_loss_by_hand():
    # No hidden layers and a zero 1×1 head kernel: the heads output their biases everywhere,
    # (quality, cos2, sin2, width) = (0.5, 1, 0, 0.2).
    arch = Arch((), head_kernel=1, name="bias_only")
    params = {"layers": [], "head": {"kernel": jnp.zeros((1, 1, 1, 4)), "bias": jnp.array([0.5, 1.0, 0.0, 0.2])}}
    x = jnp.zeros((2, 4, 4, 1))
    region = np.zeros((2, 4, 4), bool)
    region[:, :2, :2] = True  # a quarter of the pixels hold a grasp
    # Targets: quality 1 in the region; θ = π/2 there, so cos 2θ = -1, sin 2θ = 0; width 0.6.
    targets = GraspMaps(quality=jnp.asarray(region, jnp.float32),
                        cos2=jnp.where(region, -1.0, 1.0), sin2=jnp.zeros((2, 4, 4)),
                        width=jnp.where(region, 0.6, 0.0))
    loss, per_head = T.loss_fn(arch, params, x, targets)
    # quality: (0.5-1)² = (0.5-0)² = 0.25 everywhere            -> 0.25
    # cos2: (1-(-1))² = 4 on 1/4 of the pixels, 0 elsewhere     -> 1.0
    # sin2: 0                                                    -> 0.0
    # width: (0.2-0.6)² = 0.16 on 1/4, (0.2-0)² = 0.04 on 3/4   -> 0.04 + 0.03 = 0.07
    expected = {"quality": 0.25, "cos2": 1.0, "sin2": 0.0, "width": 0.07}
    for k, v in expected.items():
        assert float(per_head[k]) == pytest.approx(v, abs=1e-6), k
    assert float(loss) == pytest.approx(1.32, abs=1e-6)


def test_loss_shape_mismatch_is_gg_error():
    params = _np_params(TINY, 0)
    t = GraspMaps(*(jnp.zeros((1, 32, 32)),) * 4)
    with pytest.raises(GGError, match="does not match label maps"):  # raised while tracing
        jax.eval_shape(lambda: T.loss_fn(TINY, params, jnp.zeros((1, 64, 64, 1)), t))


def test_optimizer_is_keras_rmsprop():
    # Keras 2: a ← ρa + (1-ρ)g²; p ← p - lr·g / (sqrt(a) + ε), a starting at 0.
    # One step with g = 2: a = 0.1·4 = 0.4, update = -1e-3·2 / (sqrt(0.4) + 1e-8).
    opt = T.make_optimizer(1e-3)
    p = {"w": jnp.zeros(())}
    upd, _ = opt.update({"w": jnp.asarray(2.0)}, opt.init(p), p)
    assert float(upd["w"]) == pytest.approx(-2e-3 / (np.sqrt(0.4) + 1e-8), rel=1e-6)


def test_train_step_learns_and_compiles_once(data):
    params = _np_params(TINY, 1)
    opt_state = T.make_optimizer().init(params)
    from gg.data.labels import make_training_batch
    x, targets = make_training_batch(data.depth[:4], data.rects[:4], data.rect_valid[:4])
    losses = []
    for _ in range(30):
        params, opt_state, loss = T.train_step(TINY, params, opt_state, x, targets)
        losses.append(float(loss))
    assert np.all(np.isfinite(losses))
    assert losses[-1] < 0.6 * losses[0], losses
    assert T._step_fn(TINY, 1e-3)._cache_size() == 1


def test_fit_decreases_loss_deterministic_no_recompile(data):
    params0 = _np_params(TINY, 2)
    before = T.evaluate(TINY, params0, data, chunk=3)["val/loss"]
    key = jax.random.key(3)
    p1, s1, hist = T.fit(TINY, params0, data, epochs=20, key=key)
    assert [h["epoch"] for h in hist] == list(range(1, 21))
    after = T.evaluate(TINY, p1, data, chunk=3)["val/loss"]
    assert after < 0.85 * before, (before, after)
    # Same key, same result; another child with the same arch reuses the compiled epoch.
    p2, _, hist2 = T.fit(TINY, params0, data, epochs=20, key=key)
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
        np.testing.assert_array_equal(a, b)
    T.fit(TINY, _np_params(TINY, 4), data, epochs=1, key=jax.random.key(5))
    assert T._batch_step_fn(TINY, 1e-3, False)._cache_size() == 1
    # A different key shuffles differently.
    p3, _, _ = T.fit(TINY, params0, data, epochs=1, key=jax.random.key(4))
    p4, _, _ = T.fit(TINY, params0, data, epochs=1, key=key)
    assert not np.allclose(p3["head"]["kernel"], p4["head"]["kernel"])


def test_fit_with_augmentation_is_keyed(data):
    params0 = _np_params(TINY, 2)
    a, _, ha = T.fit(TINY, params0, data, epochs=1, key=jax.random.key(7), augment=True)
    b, _, hb = T.fit(TINY, params0, data, epochs=1, key=jax.random.key(7), augment=True)
    c, _, hc = T.fit(TINY, params0, data, epochs=1, key=jax.random.key(7), augment=False)
    assert np.isfinite(ha[0]["train/loss"])
    np.testing.assert_array_equal(a["head"]["kernel"], b["head"]["kernel"])
    assert ha[0]["train/loss"] != hc[0]["train/loss"]  # augmentation changed what was seen


def test_evaluate_iou_against_self_labels(data):
    # A net with a high quality bias predicts valid grasps; using its own top-1 grasps as the
    # ground truth must score IoU 1, and the same rectangles turned by 90° must score 0.
    params = _np_params(TINY, 5, scale=0.05)
    params["head"]["bias"] = jnp.array([1.0, 1.0, 0.0, 0.2])
    g = predict_grasp(TINY, params, data.depth, k=1)
    found = np.asarray(g.valid[:, 0])  # images without a peak (away from the border) cannot match
    assert found.sum() >= 7
    own = grasps_to_corners(g)  # (10, 1, 4, 2)
    same = T.Data(data.depth, own, jnp.ones((10, 1), bool))
    turned = T.Data(data.depth, jnp.roll(own, 1, axis=-2), jnp.ones((10, 1), bool))  # corner 0->1 now across
    assert T.evaluate(TINY, params, same, chunk=3)["val/iou"] == found.mean()  # chunks 3+3+3+1 (padded)
    assert T.evaluate(TINY, params, turned, chunk=3)["val/iou"] == 0.0
    half = T.Data(data.depth, jnp.concatenate([own[:5], jnp.roll(own[5:], 1, axis=-2)]), same.rect_valid)
    assert T.evaluate(TINY, params, half, chunk=3)["val/iou"] == found[:5].sum() / 10


def test_bad_data_is_gg_error(data):
    params = _np_params(TINY, 0)
    with pytest.raises(GGError, match="fewer than one batch"):
        T.fit(TINY, params, T.Data(data.depth[:3], data.rects[:3], data.rect_valid[:3]), epochs=1,
              key=jax.random.key(0))
    with pytest.raises(GGError, match=r"\(N, H, W\)"):
        T.fit(TINY, params, (data.depth[0], data.rects, data.rect_valid), epochs=1, key=jax.random.key(0))


def tiny_dataset(path):
    """13 images, val_fraction 0.2 -> 10 train + 3 val: the shapes the tests above compiled for."""
    d = _scene(np.random.default_rng(1), 13)
    return write_dataset(path, np.asarray(d.depth), np.asarray(d.rects), np.asarray(d.rect_valid),
                         meta={"source": "synthetic test boxes"})


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny.h5")


def test_kill_and_resume_gives_same_params(tmp_path, dataset_file):
    cfg = dict(data=str(dataset_file), arch=TINY, epochs=3, seed=11)
    full = T.train(T.TrainConfig(out_dir=str(tmp_path / "a"), **cfg))
    assert full.meta["epoch"] == 3 and len(full.meta["history"]) == 3
    assert "val/iou" in full.meta["history"][0]

    class Killed(Exception):
        pass

    def kill_after_first(metrics):
        if metrics["epoch"] == 1:
            raise Killed

    resumed_cfg = T.TrainConfig(out_dir=str(tmp_path / "b"), **cfg)
    with pytest.raises(Killed):
        T.train(resumed_cfg, callback=kill_after_first)
    assert load_checkpoint(tmp_path / "b" / T.LAST).meta["epoch"] == 1
    seen = []
    resumed = T.train(resumed_cfg, callback=lambda m: seen.append(m["epoch"]))
    assert seen == [2, 3]  # epoch 1 was not redone
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    assert resumed.meta["history"] == full.meta["history"]
    ck = load_checkpoint(tmp_path / "b" / T.LAST, optimizer=T.make_optimizer())
    for a, b in zip(jax.tree.leaves(ck.opt_state), jax.tree.leaves(full.opt_state)):
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    assert (tmp_path / "b" / T.BEST).is_file()
    # Extending a finished run continues it; changing what defines the run is refused.
    with pytest.raises(GGError, match="different settings.*seed"):
        T.train(T.TrainConfig(out_dir=str(tmp_path / "b"), **{**cfg, "seed": 12}))


@pytest.mark.slow
def test_kill_9_of_gg_train_resumes_to_the_same_bits(tmp_path):
    # `gg train` in a subprocess, killed by a real SIGKILL at a random point of a random epoch (after
    # that epoch's JSON line: mid-epoch, mid-evaluation or mid-checkpoint-write), then resumed with the
    # same settings: the final params, optimizer state and history are bit for bit those of an
    # uninterrupted run. (The reference and the resume run in this process: one compile for both.)
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time

    epochs = 7
    depth, rects, valid = box_images(np.random.default_rng(5), 30, 32)
    data = write_dataset(tmp_path / "d.h5", depth, rects, valid, meta={"source": "kill test"})
    cfg = dict(data=str(data), arch="shallow", epochs=epochs, seed=3, batch_size=2)
    rng = np.random.default_rng()
    kill_after = int(rng.integers(2, epochs - 2))  # the epoch whose line is awaited: 2 .. epochs - 3 (a margin
    # of epochs for the random delay below; from 2 so that the delay is one ordinary epoch, not the first one's
    # compile)
    argv = ["train", "--data", str(data), "--arch", "shallow", "--epochs", str(epochs), "--batch-size", "2",
            "--seed", "3", "--no-progress", "--out", str(tmp_path / "killed")]
    proc = subprocess.Popen([sys.executable, "-m", "gg.cli", *argv], env={**os.environ, "JAX_PLATFORMS": "cpu"},
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    killed_early = []

    def kill_at_random_point():  # a thread: the reference run below must not delay the kill
        stamps = {}  # epoch -> when its line arrived
        for line in proc.stdout:
            record = json.loads(line)
            if "train/loss" in record:
                stamps[record["epoch"]] = time.monotonic()
            if record.get("epoch") == kill_after and "train/loss" in record:
                break
        gap = stamps[kill_after] - stamps[kill_after - 1]  # one epoch after the first (the compile is in that one)
        time.sleep(float(rng.uniform(0, gap)))
        killed_early.append(proc.poll() is None)
        proc.send_signal(signal.SIGKILL)

    killer = threading.Thread(target=kill_at_random_point)
    killer.start()
    try:  # nothing else runs in this process meanwhile: a busy interpreter would delay the kill past the run's end
        killer.join(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert killed_early == [True], "the run ended before the kill"
    full = T.train(T.TrainConfig(out_dir=str(tmp_path / "full"), **cfg))  # the uninterrupted reference
    assert proc.returncode == -signal.SIGKILL
    assert kill_after <= load_checkpoint(tmp_path / "killed" / T.LAST).meta["epoch"] < epochs
    T.train(T.TrainConfig(out_dir=str(tmp_path / "killed"), **cfg))
    resumed = load_checkpoint(tmp_path / "killed" / T.LAST, optimizer=T.make_optimizer())
    assert resumed.meta["history"] == full.meta["history"] and resumed.meta["epoch"] == epochs
    for name, a, b in (("params", full.params, resumed.params), ("opt_state", full.opt_state, resumed.opt_state)):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    names = lambda d: sorted(p.name for p in (tmp_path / d).iterdir() if not p.name.startswith("."))  # noqa: E731
    assert names("killed") == names("full")
    # a kill inside a checkpoint write leaves that writer's hidden temporary behind, never a partial checkpoint
    left = [p.name for p in (tmp_path / "killed").iterdir() if p.name.startswith(".")]
    assert all(n.startswith((f".{T.LAST}.", f".{T.BEST}.")) and n.endswith(".tmp") for n in left), left
