
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gg.nets as nets
from gg.types import GGError

# Pinned parameter counts (docs/original_code.md §1, thesis Table I). Shallow: conv 5*5*1*4+4 = 104,
# 3*3*4*2+2 = 74, T 3*3*2*2+2 = 38, T 5*5*2*4+4 = 204, heads 4*(2*2*4+1) = 68 -> 488.
# Big: 2,624 + 32,832 + 131,200 + 10 * 147,584 + T 131,136 + 32,800 + 82,976 + heads 4*(2*2*32+1) = 1,889,924.
PINNED = {"ggcnn": 62_420, "ggcnn2": 66_676, "ggcnn_plus": 67_644, "narrow": 4_508, "shallow": 488,
          "big": 1_889_924}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_param_counts_and_shapes(name):
    arch = nets.get_arch(name)
    params = nets.init(jax.random.key(0), arch)
    assert nets.count_params(params) == PINNED[name]
    out = nets.apply(arch, params, jnp.zeros((2, 300, 300, 1)))
    assert out._fields == ("quality", "cos2", "sin2", "width")
    for f in out:
        assert f.shape == (2, 300, 300)


def test_shallow_heads_on_four_channels():
    assert nets.SHALLOW.out_channels == 4
    params = nets.init(jax.random.key(0), nets.SHALLOW)
    assert params["head"]["kernel"].shape == (2, 2, 4, 4)


def test_init_is_keyed():
    a = nets.init(jax.random.key(1), nets.GGCNN)
    b = nets.init(jax.random.key(1), nets.GGCNN)
    c = nets.init(jax.random.key(2), nets.GGCNN)
    np.testing.assert_array_equal(a["layers"][0]["kernel"], b["layers"][0]["kernel"])
    assert not np.allclose(a["layers"][0]["kernel"], c["layers"][0]["kernel"])


def test_apply_vmaps_and_jits():
    arch = nets.NARROW
    params = nets.init(jax.random.key(0), arch)
    x = jax.random.normal(jax.random.key(1), (3, 1, 96, 96, 1))
    f = jax.jit(lambda p, x: nets.apply(arch, p, x))
    batched = jax.vmap(lambda xi: f(params, xi).quality)(x)
    direct = nets.apply(arch, params, x.reshape(3, 96, 96, 1)).quality
    np.testing.assert_allclose(batched.reshape(3, 96, 96), direct, atol=1e-5)


def test_arch_dict_round_trip():
    for arch in nets.ARCHS.values():
        assert nets.Arch.from_dict(arch.to_dict()) == arch


def test_check_params_names_the_layer():
    params = nets.init(jax.random.key(0), nets.GGCNN)
    with pytest.raises(GGError, match=r"layer 0 (kernel|bias) has shape"):
        nets.check_params(nets.NARROW, params)
    nets.check_params(nets.GGCNN, params)


def test_bad_input_rank():
    params = nets.init(jax.random.key(0), nets.SHALLOW)
    with pytest.raises(GGError, match="shape"):
        nets.apply(nets.SHALLOW, params, jnp.zeros((300, 300)))


def test_keras_import_reproduces_keras(shared_weights):
    arch, params = nets.load_keras(shared_weights / "ggcnn_rss_epoch29.hdf5")
    assert arch is nets.GGCNN
    assert nets.count_params(params) == 62_420
    ref = np.load(shared_weights / "ggcnn_rss_reference.npz")
    out = nets.apply(arch, params, jnp.asarray(ref["net_input"]))
    for key, got in zip(("pos", "cos", "sin", "width"), out):
        err = float(np.abs(np.asarray(got) - ref[key][..., 0]).max())
        assert err <= 1e-4, (key, err)


def test_keras_import_errors(tmp_path):
    with pytest.raises(GGError, match="not found"):
        nets.load_keras(tmp_path / "missing.hdf5")
    bad = tmp_path / "bad.hdf5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(GGError, match="HDF5"):
        nets.load_keras(bad)


def test_keras_import_reference_path_too(shared_weights):
    # The plain lax.conv_transpose path (subpixel=False) reproduces Keras as well.
    arch, params = nets.load_keras(shared_weights / "ggcnn_rss_epoch29.hdf5")
    ref = np.load(shared_weights / "ggcnn_rss_reference.npz")
    out = nets.apply(arch, params, jnp.asarray(ref["net_input"]), subpixel=False)
    for key, got in zip(("pos", "cos", "sin", "width"), out):
        assert float(np.abs(np.asarray(got) - ref[key][..., 0]).max()) <= 1e-4, key


def test_he_init_keeps_the_activation_scale_through_ggcnn_plus():
    # Glorot's limit √(6 / (fan_in + fan_out)) shrinks the signal at every ReLU layer, and a transposed
    # conv of stride s sees only k²·C / s² taps per output pixel, not its fan_in k²·C: through GG-CNN+'s
    # nine layers the output's std falls by orders of magnitude. He-uniform, √(6 / taps), keeps it
    # within a small factor (a ReLU halves the second moment, the uniform's variance is limit² / 3 =
    # 2 / taps: the two cancel).
    from gg.nets.arch import get_arch, init, layer_forward

    arch = get_arch("ggcnn_plus")
    x = jax.random.normal(jax.random.key(9), (2, 120, 120, 1))
    ratios = {}
    for scheme in ("glorot", "he"):
        h = x
        for layer, p in zip(arch.layers, init(jax.random.key(0), arch, scheme=scheme)["layers"]):
            h = layer_forward(layer, p, h)
        ratios[scheme] = float(h.std() / x.std())
    assert 0.1 < ratios["he"] < 10.0, ratios
    assert ratios["glorot"] < 0.01, ratios
    with pytest.raises(GGError, match="unknown init scheme 'xavier'"):
        init(jax.random.key(0), arch, scheme="xavier")
