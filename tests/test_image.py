"""gg.image: the generic image ops (filters as scipy.ndimage's, atan2, the depth-hole mask and fill)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage as ndi
from jax import lax
from skimage.filters import gaussian as sk_gaussian

from gg import image
from gg.types import GGError


def test_atan2_matches_numpy_with_ieee_special_values():
    rng = np.random.default_rng(0)
    y = rng.normal(size=20000).astype(np.float32) * np.float32(10.0) ** rng.integers(-6, 6, 20000)
    x = rng.normal(size=20000).astype(np.float32) * np.float32(10.0) ** rng.integers(-6, 6, 20000)
    special = [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (1.0, 0.0), (-1.0, -0.0), (np.inf, np.inf),
               (-np.inf, 1.0), (np.inf, -np.inf), (2.0, -np.inf), (np.nan, 1.0), (1.0, np.nan), (3.0, 3.0),
               (-2.0, 2.0)]
    y = np.concatenate([y, np.float32([a for a, _ in special])])
    x = np.concatenate([x, np.float32([b for _, b in special])])
    got = np.asarray(jax.jit(image.atan2)(y, x))
    want = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(want)], want[~np.isnan(want)], rtol=0, atol=3e-7)
    np.testing.assert_array_equal(np.signbit(got[-len(special):]), np.signbit(want[-len(special):]))


@pytest.mark.parametrize("mode", ["nearest", "reflect"])
@pytest.mark.parametrize("sigma", [1.0, 2.0, 5.0])
def test_gaussian_matches_scipy(mode, sigma):
    img = np.random.default_rng(0).normal(size=(40, 53)).astype(np.float32)
    got = np.asarray(jax.jit(lambda x: image.gaussian_filter(x, sigma, mode=mode))(jnp.asarray(img)))
    np.testing.assert_allclose(got, ndi.gaussian_filter(img.astype(np.float64), sigma, mode=mode), atol=1e-5)


def test_gaussian_default_mode_is_skimage_filters_gaussian():
    # The original post-processing calls skimage.filters.gaussian(…, preserve_range=True).
    img = np.random.default_rng(1).normal(size=(30, 30)).astype(np.float32)
    np.testing.assert_allclose(jax.jit(lambda x: image.gaussian_filter(x, 2.0))(jnp.asarray(img)),
                               sk_gaussian(img, 2.0, preserve_range=True), atol=1e-5)
    np.testing.assert_array_equal(image.gaussian_filter(jnp.asarray(img), 0.0), img)


@pytest.mark.parametrize("radius", [1, 3, 20])
def test_max_filter_matches_scipy(radius):
    img = np.random.default_rng(radius).normal(size=(47, 61)).astype(np.float32)
    np.testing.assert_array_equal(jax.jit(lambda x: image.max_filter(x, radius))(jnp.asarray(img)),
                                  ndi.maximum_filter(img, size=2 * radius + 1, mode="nearest"))

def test_max_filter_equals_reduce_window_with_empty_pixels():
    # The orthographic views dilate z-buffers whose empty pixels are -inf.
    rng = np.random.default_rng(3)
    img = rng.normal(size=(40, 33)).astype(np.float32)
    img[rng.random(img.shape) < 0.7] = -np.inf
    img[:12, :12] = -np.inf
    want = lax.reduce_window(jnp.asarray(img), -jnp.inf, lax.max, (7, 7), (1, 1), ((3, 3), (3, 3)))
    np.testing.assert_array_equal(jax.jit(lambda x: image.max_filter(x, 3))(jnp.asarray(img)), want)


def test_gaussian_refuses_bad_settings():
    with pytest.raises(GGError, match="sigma"):
        image.gaussian_filter(jnp.zeros((5, 5)), -1.0)
    with pytest.raises(GGError, match="border mode"):
        image.gaussian_filter(jnp.zeros((5, 5)), 1.0, mode="edge")


def test_gaussian_kernel_is_scipys():
    for sigma in (0.5, 1.0, 2.0, 3.3):
        k = image.gaussian_kernel1d(sigma)
        assert len(k) == 2 * int(4 * sigma + 0.5) + 1
        np.testing.assert_allclose(k, ndi.gaussian_filter1d(np.eye(len(k))[len(k) // 2], sigma, mode="constant"),
                                   atol=1e-12)


def test_fill_holes():
    rng = np.random.default_rng(0)
    d = (0.6 + 0.1 * ndi.gaussian_filter(rng.random((64, 80)), 4)).astype(np.float32)
    holes = np.zeros_like(d, bool)
    holes[10:30, 20:50] = True
    holes[rng.random(d.shape) < 0.05] = True
    bad = d.copy()
    bad[holes] = np.nan
    bad[0, 0], bad[5, 5], bad[6, 6] = 0.0, np.inf, -1.0
    holes[0, 0] = holes[5, 5] = holes[6, 6] = True
    np.testing.assert_array_equal(image.invalid_mask(jnp.asarray(bad)), holes)
    fill = jax.jit(image.fill_holes)
    filled = np.asarray(fill(jnp.asarray(bad), jnp.asarray(holes)))
    np.testing.assert_array_equal(filled[~holes], d[~holes])  # valid pixels untouched
    assert np.isfinite(filled).all()
    assert d[~holes].min() <= filled[holes].min() and filled[holes].max() <= d[~holes].max()
    # The surface is smooth, so the fill is close to the truth (Laplace fill of a smooth field).
    assert np.abs(filled - d)[holes].max() < 0.02
    # A constant image is filled exactly.
    c = np.where(holes, np.nan, 0.7).astype(np.float32)
    np.testing.assert_allclose(fill(jnp.asarray(c), jnp.asarray(holes)), 0.7, rtol=1e-6)
