"""predict_grasp on the CPU runs a batch in chunks of CPU_CHUNK images (postprocess._per_chunk): a batch gives
each image's one-image grasps, with and without a remainder chunk, with and without TTA."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from gg import nets
from gg.nets import postprocess as pp
from gg.types import GGError


@pytest.fixture(scope="module")
def model():
    return nets.SHALLOW, nets.init(jax.random.key(1), nets.SHALLOW)


def _depths(n: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(n * 1000 + size)
    return (0.6 + 0.03 * rng.random((n, size, size))).astype(np.float32)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the chunked path is the CPU's")
@pytest.mark.parametrize("tta", [False, True])
def test_batch_equals_each_image_alone_bit_for_bit(model, tta):
    arch, params = model
    d = _depths(3, 48)
    g = pp.predict_grasp(arch, params, d, k=2, min_distance=4, tta=tta)
    for i in range(3):
        gi = pp.predict_grasp(arch, params, d[i], k=2, min_distance=4, tta=tta)
        for a, b in zip(g, gi):
            np.testing.assert_array_equal(np.asarray(a)[i], b)


def test_chunks_with_a_remainder_give_the_same_grasps(model, monkeypatch):
    arch, params = model
    d = _depths(5, 40)  # a shape of its own: CPU_CHUNK is read when the function is traced
    monkeypatch.setattr(pp, "CPU_CHUNK", 2)  # chunks of 2, 2 and a remainder of 1
    chunked = pp.predict_grasp(arch, params, d, k=2, min_distance=4)
    alone = [pp.predict_grasp(arch, params, d[i], k=2, min_distance=4) for i in range(5)]
    assert chunked.row.shape == (5, 2)
    for i in range(5):
        np.testing.assert_array_equal(np.asarray(chunked.row)[i], alone[i].row)
        np.testing.assert_array_equal(np.asarray(chunked.col)[i], alone[i].col)
        np.testing.assert_allclose(np.asarray(chunked.quality)[i], alone[i].quality, atol=1e-6)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the concurrent calls are the CPU's")
def test_concurrent_parts_join_to_one_calls_result(model, monkeypatch):
    # An odd batch as two concurrent calls (the last part padded) against one call; the value checks
    # of the joined parts name the image by its index in the whole batch.
    arch, params = model
    assert pp.CPU_SPLIT_MIN_BATCH <= 5
    d = _depths(5, 44)
    split = pp.predict_grasp(arch, params, d, k=2, min_distance=4)
    maps = pp.predict_maps(arch, params, d)
    monkeypatch.setattr(pp, "CPU_PARALLEL_CALLS", 1)
    one = pp.predict_grasp(arch, params, d, k=2, min_distance=4)
    for a, b in zip(split, one):
        assert np.asarray(a).shape == np.asarray(b).shape
        np.testing.assert_array_equal(a, b)
    # maps: the network runs on each part as a batch of its own, and XLA's convolutions may sum in another
    # order for another batch size (on a Zen 3 EPYC: up to 1.22e-7 of the map's largest magnitude, one float32
    # ulp of it), so they agree to float32 rounding, within 3x that; the grasps above are bit for bit
    for a, b in zip(maps, pp.predict_maps(arch, params, d)):
        np.testing.assert_allclose(a, b, rtol=0, atol=3.6e-7 * float(np.abs(np.asarray(b)).max()))
    monkeypatch.setattr(pp, "CPU_PARALLEL_CALLS", 2)
    d[4] *= 1000.0
    with pytest.raises(GGError, match="depth image 4 of the batch"):
        pp.predict_grasp(arch, params, d)
    bad = jax.tree.map(lambda a: a, params)
    bad["head"]["bias"] = bad["head"]["bias"].at[0].set(np.nan)
    with pytest.raises(GGError, match="NaN or inf"):
        pp.predict_maps(arch, bad, _depths(4, 44))
