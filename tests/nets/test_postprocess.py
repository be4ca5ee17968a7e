import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
from jax import lax
from skimage.feature import peak_local_max as sk_peak_local_max
from skimage.filters import gaussian as sk_gaussian

import gg.nets as nets
from gg import image
from gg.nets import postprocess as pp
from gg.nets.subpixel import conv_transpose_subpixel
from gg.types import GGError, GraspMaps

# --------------------------------------------------------------------------- network


@pytest.mark.parametrize("k,s,n,padding", [(9, 3, 20, "SAME"), (5, 2, 13, "SAME"), (3, 2, 7, "SAME"),
                                           (4, 2, 9, "SAME"), (2, 3, 5, "SAME"), (9, 3, 6, "VALID"),
                                           (3, 2, 7, "VALID")])
def test_subpixel_conv_transpose_matches_lax(k, s, n, padding):
    rng = np.random.default_rng(k * 10 + s)
    x = jnp.asarray(rng.normal(size=(2, n, n + 1, 3)), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=(k, k, 4, 3)), jnp.float32)
    want = lax.conv_transpose(x, kernel, (s, s), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"),
                              transpose_kernel=True)
    got = conv_transpose_subpixel(x, kernel, s, padding)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=2e-5 * float(jnp.abs(want).max()))


@pytest.mark.parametrize("name", ["ggcnn", "ggcnn_valid_head", "shallow"])
def test_subpixel_apply_equals_reference_apply(name):
    # ggcnn: last transposed conv fused with the heads; shallow: 4 channels, not fused.
    arch = (dataclasses.replace(nets.GGCNN, head_padding="VALID") if name == "ggcnn_valid_head"
            else nets.get_arch(name))
    params = nets.init(jax.random.key(1), arch)
    x = jax.random.normal(jax.random.key(2), (2, 60, 60, 1))
    fast = jax.jit(lambda p, x: nets.apply(arch, p, x))(params, x)
    slow = jax.jit(lambda p, x: nets.apply(arch, p, x, subpixel=False))(params, x)
    assert fast.quality.shape == slow.quality.shape
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("k,s,hk,shape,cells", [(9, 3, 2, (1, 20, 20), 5000), (9, 3, 2, (3, 13, 17), 40),
                                                (5, 2, 3, (2, 11, 9), 30), (3, 2, 1, (1, 16, 8), 20),
                                                (4, 2, 4, (2, 10, 12), 25)])
def test_row_blocks_equal_the_whole_image_form(k, s, hk, shape, cells, monkeypatch):
    # The CPU's blocked last layer + heads against the one-conv form (the GPU's), with halos above and
    # below (hk 3, 4), none (hk 1), blocks that do not divide the rows, and one block.
    from gg.nets import subpixel as sp

    monkeypatch.setattr(sp, "CELLS_PER_BLOCK", cells)
    rng = np.random.default_rng(k * 100 + hk)
    x = jnp.asarray(rng.normal(size=(*shape, 5)), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=(k, k, 6, 5)), jnp.float32)
    bias = jnp.asarray(rng.normal(size=(6,)), jnp.float32)
    head = {"kernel": jnp.asarray(rng.normal(size=(hk, hk, 6, 4)), jnp.float32),
            "bias": jnp.asarray(rng.normal(size=(4,)), jnp.float32)}
    whole = sp._fused_whole(kernel, bias, s, "SAME", head, hk, "SAME", x)
    blocks = jax.jit(lambda x: sp._fused_row_blocks(kernel, bias, s, "SAME", head, hk, x))(x)
    assert blocks.shape == whole.shape == (shape[0], shape[1] * s, shape[2] * s, 4)
    np.testing.assert_allclose(blocks, whole, atol=1e-4 * float(jnp.abs(whole).max()))


# --------------------------------------------------------------------------- smoothing and peaks


def _peaks_np(pk):
    return np.stack([np.asarray(pk.row), np.asarray(pk.col)], 1)[np.asarray(pk.valid)]


@pytest.fixture(scope="module")
def jit_peaks():
    return jax.jit(pp.peak_local_max, static_argnames=("k", "min_distance", "threshold", "border"))


@pytest.mark.parametrize("seed", range(6))
def test_peaks_match_skimage_on_random_maps(seed, jit_peaks):
    rng = np.random.default_rng(seed)
    img = ndi.gaussian_filter(rng.normal(size=(150, 170)), 3.0 + seed % 3).astype(np.float32)
    img = img / img.max()
    if seed % 2:  # quantise: plateaus and ties between separate maxima, the tricky part of skimage
        img = np.round(img * 8) / 8
    md, thr = (20, 0.2) if seed < 3 else (7, 0.1)
    want = sk_peak_local_max(img, min_distance=md, threshold_abs=thr, num_peaks=12, exclude_border=True)
    got = _peaks_np(jit_peaks(jnp.asarray(img), k=12, min_distance=md, threshold=thr))
    assert len(want) > 1
    np.testing.assert_array_equal(got, want)


def test_peaks_border_argument_matches_skimage(jit_peaks):
    img = ndi.gaussian_filter(np.random.default_rng(7).normal(size=(80, 80)), 2.0).astype(np.float32)
    for border in (0, 3):
        want = sk_peak_local_max(img, min_distance=5, threshold_abs=0.0, num_peaks=30, exclude_border=border)
        got = _peaks_np(jit_peaks(jnp.asarray(img), k=30, min_distance=5, threshold=0.0, border=border))
        np.testing.assert_array_equal(got, want)


def _bump(h, w, r0, c0, amp=1.0, s=4.0):
    yy, xx = np.mgrid[:h, :w]
    return (amp * np.exp(-((yy - r0) ** 2 + (xx - c0) ** 2) / (2 * s * s))).astype(np.float32)


def test_single_bump_one_peak_and_valid_mask(jit_peaks):
    # One Gaussian bump at (37, 52): its centre is the only pixel equal to its 41x41 window max
    # and above 0.2; the two other slots are invalid.
    pk = jit_peaks(jnp.asarray(_bump(100, 120, 37, 52, 0.9)), k=3)
    np.testing.assert_array_equal(pk.valid, [True, False, False])
    assert (int(pk.row[0]), int(pk.col[0])) == (37, 52)
    np.testing.assert_allclose(pk.value[0], 0.9, rtol=1e-6)
    np.testing.assert_array_equal(pk.value[1:], 0.0)


def test_peak_threshold_border_and_flat(jit_peaks):
    # Below the (strict) threshold: nothing. Exactly at the threshold: nothing (skimage uses >).
    assert not jit_peaks(jnp.asarray(_bump(100, 100, 50, 50, 0.19)), k=1).valid.any()
    assert not jit_peaks(jnp.asarray(_bump(100, 100, 50, 50, 0.2)), k=1).valid.any()
    # A peak 19 px from the border is excluded (exclude_border = min_distance = 20), 20 px is kept.
    assert not jit_peaks(jnp.asarray(_bump(100, 100, 19, 50)), k=1).valid.any()
    pk = jit_peaks(jnp.asarray(_bump(100, 100, 20, 79)), k=1)
    assert bool(pk.valid[0]) and (int(pk.row[0]), int(pk.col[0])) == (20, 79)
    # A flat image has no peak (skimage: every pixel equals its window max -> trivial image).
    assert not jit_peaks(jnp.full((100, 100), 0.5), k=1).valid.any()


def test_two_bumps_sorted_by_value(jit_peaks):
    img = _bump(120, 120, 30, 30, 0.5) + _bump(120, 120, 80, 90, 0.8)
    pk = jit_peaks(jnp.asarray(img), k=2)
    assert [(int(r), int(c)) for r, c in zip(pk.row, pk.col)] == [(80, 90), (30, 30)]


def test_angle_and_width_from_constructed_maps():
    # quality: a bump at (40, 45); cos/sin of 2θ0 with θ0 = 0.6 and width 0.4 everywhere, so the
    # smoothed angle is θ0 and the width 0.4·150 = 60 px at every pixel.
    h = w = 96
    theta0, q = 0.6, _bump(h, w, 40, 45, 0.7)
    maps = GraspMaps(jnp.asarray(q), jnp.full((h, w), np.cos(2 * theta0)), jnp.full((h, w), np.sin(2 * theta0)),
                     jnp.full((h, w), 0.4))
    extract = jax.jit(lambda m, k: pp.grasps_from_maps(pp.smooth_maps(m), k=k), static_argnums=1)
    g = extract(maps, 2)
    np.testing.assert_array_equal(g.valid, [True, False])
    assert (int(g.row[0]), int(g.col[0])) == (40, 45)
    np.testing.assert_allclose([g.angle[0], g.width_px[0]], [theta0, 60.0], rtol=1e-5)
    # A negative angle, near -π/2: atan2 branch, no wrap artefact from the constant map.
    theta1 = -1.5
    maps = maps._replace(cos2=jnp.full((h, w), np.cos(2 * theta1)), sin2=jnp.full((h, w), np.sin(2 * theta1)))
    np.testing.assert_allclose(extract(maps, 2).angle[0], theta1, rtol=1e-5)


# --------------------------------------------------------------------------- preprocessing


def test_preprocess_matches_reference_npz(shared_weights):
    ref = np.load(shared_weights / "ggcnn_rss_reference.npz")
    f = jax.jit(pp.preprocess_depth)
    for d, want in zip(ref["depth_m"], ref["net_input"][..., 0]):
        out = f(jnp.asarray(d))
        assert bool(out.ok)
        np.testing.assert_allclose(out.net_input, want, atol=1e-6)


def test_preprocess_fills_holes():
    rng = np.random.default_rng(0)
    bad = (0.6 + 0.1 * ndi.gaussian_filter(rng.random((64, 80)), 4)).astype(np.float32)
    bad[10:30, 20:50] = np.nan
    bad[0, 0], bad[5, 5], bad[6, 6] = 0.0, np.inf, -1.0
    pre = jax.jit(pp.preprocess_depth)(jnp.asarray(bad))
    assert bool(pre.ok) and np.isfinite(np.asarray(pre.net_input)).all()


def test_image_ops_keep_their_postprocess_names():
    # gg.image holds them; gg.nets.postprocess.<name> is the same function.
    for name in ("atan2", "fill_holes", "gaussian_filter", "invalid_mask", "max_filter"):
        assert getattr(pp, name) is getattr(image, name)


def test_preprocess_all_invalid_status():
    out = jax.jit(pp.preprocess_depth)(jnp.full((20, 30), jnp.nan))
    assert not bool(out.ok)
    np.testing.assert_array_equal(out.net_input, 0.0)


# --------------------------------------------------------------------------- predict_grasp


@pytest.fixture(scope="module")
def keras_model(shared_weights):
    return nets.load_keras(shared_weights / "ggcnn_rss_epoch29.hdf5")


def _reference_grasps(pos, cos, sin, width, k):
    # dougsm/ggcnn models/common.py post_process_output + peak_local_max, in numpy.
    q = sk_gaussian(pos, 2.0, preserve_range=True)
    ang = sk_gaussian(np.arctan2(sin, cos) / 2.0, 2.0, preserve_range=True)
    w = sk_gaussian(width * 150.0, 1.0, preserve_range=True)
    peaks = sk_peak_local_max(q, min_distance=20, threshold_abs=0.2, num_peaks=k)
    return peaks, ang[tuple(peaks.T)], w[tuple(peaks.T)], q[tuple(peaks.T)]


def test_predict_grasp_reproduces_original_pipeline(keras_model, shared_weights):
    # Our pipeline on depth_m vs the original post-processing applied to Keras's own outputs.
    arch, params = keras_model
    ref = np.load(shared_weights / "ggcnn_rss_reference.npz")
    g = pp.predict_grasp(arch, params, ref["depth_m"], k=3)
    assert g.row.shape == (3, 3)
    for i in range(3):
        peaks, ang, w, q = _reference_grasps(*(ref[n][i, ..., 0] for n in ("pos", "cos", "sin", "width")), k=3)
        n = len(peaks)
        assert n >= 1
        np.testing.assert_array_equal(np.asarray(g.valid[i]), np.arange(3) < n)
        np.testing.assert_array_equal(np.stack([g.row[i, :n], g.col[i, :n]], 1), peaks)
        np.testing.assert_allclose(g.quality[i, :n], q, atol=1e-4)
        np.testing.assert_allclose(g.angle[i, :n], ang, atol=1e-4)
        np.testing.assert_allclose(g.width_px[i, :n], w, atol=1e-2)
    # One image at a time gives the same grasps with fields (k,).
    g0 = pp.predict_grasp(arch, params, ref["depth_m"][1], k=3)
    assert g0.row.shape == (3,)
    for a, b in zip(g0, g):
        np.testing.assert_allclose(a, b[1], atol=1e-5)


def test_predict_maps_and_find_grasps_agree(keras_model, shared_weights):
    arch, params = keras_model
    d = np.load(shared_weights / "ggcnn_rss_reference.npz")["depth_m"]
    maps = pp.predict_maps(arch, params, d)
    assert maps.quality.shape == (3, 300, 300)
    for a, b in zip(pp.find_grasps(maps, k=3), pp.predict_grasp(arch, params, d, k=3)):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def small_model():
    return nets.SHALLOW, nets.init(jax.random.key(0), nets.SHALLOW)


def _compile_count(caplog, fn):
    caplog.clear()
    with jax.log_compiles(True), caplog.at_level(logging.DEBUG):
        fn()
    return sum("_predict_grasp_jit" in r.getMessage() and "ompil" in r.getMessage() for r in caplog.records)


def test_no_recompile(small_model, caplog):
    arch, params = small_model
    d1 = 0.7 + 0.01 * np.random.default_rng(0).random((64, 64), np.float32)
    d2 = 0.5 + 0.02 * np.random.default_rng(1).random((64, 64), np.float32)
    first = _compile_count(caplog, lambda: pp.predict_grasp(arch, params, d1, k=2, min_distance=5))
    second = _compile_count(caplog, lambda: pp.predict_grasp(arch, params, d2, k=2, min_distance=5))
    new_params = nets.init(jax.random.key(5), arch)
    third = _compile_count(caplog, lambda: pp.predict_grasp(arch, new_params, jnp.asarray(d1), k=2, min_distance=5))
    other = _compile_count(caplog, lambda: pp.predict_grasp(arch, params, d1, k=3, min_distance=5))
    assert first >= 1 and other >= 1  # the counter sees compilations ...
    assert second == 0 and third == 0  # ... and the same shapes and settings reuse them


def test_batch_with_invalid_image(small_model):
    arch, params = small_model
    rng = np.random.default_rng(3)
    d = (0.7 + 0.05 * ndi.gaussian_filter(rng.random((3, 64, 64)), (0, 3, 3))).astype(np.float32)
    d[1] = np.nan
    d[2, 10:20, 10:30] = 0.0
    g = pp.predict_grasp(arch, params, d, k=2, min_distance=5, threshold=-1e9)
    assert g.valid.shape == (3, 2)
    assert not g.valid[1].any() and g.valid[0].all() and g.valid[2].all()
    m = pp.predict_maps(arch, params, d)
    assert np.isnan(np.asarray(m.quality[1])).all() and np.isfinite(np.asarray(m.quality)[[0, 2]]).all()
    single = pp.predict_grasp(arch, params, d[0], k=2, min_distance=5, threshold=-1e9)
    for a, b in zip(single, g):
        np.testing.assert_allclose(a, b[0], atol=1e-5)


def test_bad_inputs(small_model):
    arch, params = small_model
    good = np.full((64, 64), 0.7, np.float32)
    with pytest.raises(GGError, match="dtype"):
        pp.predict_grasp(arch, params, np.full((64, 64), 700, np.uint16))
    with pytest.raises(GGError, match="shape"):
        pp.predict_grasp(arch, params, good[None, None])
    with pytest.raises(GGError, match="empty"):
        pp.predict_grasp(arch, params, np.zeros((0, 64), np.float32))
    with pytest.raises(GGError, match="no valid pixel"):
        pp.predict_grasp(arch, params, np.full((64, 64), np.nan, np.float32))
    with pytest.raises(GGError, match="no valid pixel"):
        pp.predict_maps(arch, params, np.zeros((64, 64), np.float32))
    with pytest.raises(GGError, match="66x66"):
        pp.predict_grasp(arch, params, np.full((66, 66), 0.7, np.float32))
    with pytest.raises(GGError, match="params|weights"):
        pp.predict_grasp(nets.NARROW, params, good)
    with pytest.raises(GGError, match="shape"):
        pp.find_grasps(pp.SmoothedMaps(jnp.zeros((8, 8)), jnp.zeros((8, 9)), jnp.zeros((8, 8))))
