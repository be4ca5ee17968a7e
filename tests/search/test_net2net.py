"""Net2Net operators: exact function preservation, the GG-CNN+ derivation, noise, optimizer state."""

import dataclasses

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hypothesis import given, settings

from gg.nets import GGCNN, GGCNN2, GGCNN_PLUS, NARROW, Arch, Layer, apply, check_params, count_params, init
from gg.search.net2net import (Op, apply_op, child_arch, deepen, expansion_ops, map_opt_state, widen,
                               widen_map)
from gg.types import GGError

# Input sizes that the strides allow: GG-CNN-family strides 3·2·2 need H % 12 == 0, GG-CNN2's two
# 2× pools need H % 4 == 0.
NETS = {"ggcnn": (GGCNN, 24), "ggcnn_plus": (GGCNN_PLUS, 24), "narrow": (NARROW, 24), "ggcnn2": (GGCNN2, 16)}


def _random_params(arch, seed):
    """Glorot-scale kernels and non-zero biases (so every ReLU has both signs), from a seeded numpy
    Generator: much faster than eager `init` on a loaded CPU."""
    rng = np.random.default_rng(seed)

    def draw(s):
        if len(s.shape) == 1:
            return jnp.asarray(rng.normal(0.0, 0.05, s.shape), jnp.float32)
        k = s.shape[0]
        limit = np.sqrt(6.0 / (k * k * (s.shape[2] + s.shape[3])))
        return jnp.asarray(rng.uniform(-limit, limit, s.shape), jnp.float32)

    return jax.tree.map(draw, jax.eval_shape(lambda: init(jax.random.key(0), arch)))


@pytest.fixture(scope="module")
def nets():
    out = {}
    for name, (arch, hw) in NETS.items():
        params = _random_params(arch, 0)
        x = jnp.asarray(np.random.default_rng(7).normal(size=(2, hw, hw, 1)), jnp.float32)
        out[name] = (arch, params, x, apply(arch, params, x))
    return out


def _max_err(a, b):
    return max(float(jnp.abs(u - v).max()) for u, v in zip(a, b))


@settings(max_examples=12, deadline=None)
@given(name=st.sampled_from(sorted(NETS)), data=st.data(), factor=st.sampled_from([2, 3, 1.5]),
       seed=st.integers(0, 2**20), subpixel=st.booleans())
def test_every_operator_preserves_the_function(nets, name, data, factor, seed, subpixel):
    arch, params, x, y0 = nets[name]
    op = data.draw(st.sampled_from(expansion_ops(arch, transpose=True, factor=factor)))
    with jax.default_matmul_precision("float32"):
        child, child_params = apply_op(arch, params, op, jax.random.key(seed))
        check_params(child, child_params)
        assert child == child_arch(arch, op)
        y1 = apply(child, child_params, x, subpixel=subpixel)  # fast and reference transposed convs
    assert all(u.shape == v.shape for u, v in zip(y0, y1))
    assert _max_err(y0, y1) <= 1e-5
    # the outputs are small with Glorot init; relative to them the error is still float rounding
    assert _max_err(y0, y1) <= 1e-4 * max(float(jnp.abs(v).max()) for v in y0)


def test_every_layer_of_every_net_is_expandable():
    # conv and transposed layers of each net (pools/upsamples excluded), two operators each
    for arch, _ in NETS.values():
        weighted = [i for i, l in enumerate(arch.layers) if l.has_params]
        ops = expansion_ops(arch, transpose=True)
        assert sorted({o.layer for o in ops}) == weighted
        assert len(ops) == 2 * len(weighted)
    assert {o.layer for o in expansion_ops(GGCNN)} == {0, 1, 2}  # conv only by default


def test_deeper_deeper_wider_deeper_gives_ggcnn_plus():
    # Thesis (1-based Keras indices): deeper(3), deeper(4), wider(3), deeper(3) -> our 0-based 2, 3, 2, 2.
    arch, params = GGCNN, _random_params(GGCNN, 0)
    for op in (Op("deepen", 2), Op("deepen", 3), Op("widen", 2, 2), Op("deepen", 2)):
        arch, params = apply_op(arch, params, op, jax.random.key(1))
    assert dataclasses.replace(arch, name="ggcnn_plus") == GGCNN_PLUS
    assert count_params(params) == 67_644
    check_params(GGCNN_PLUS, params)


def test_widen_copies_filters_and_divides_outgoing_weights():
    arch, params = NARROW, _random_params(NARROW, 3)
    key = jax.random.key(11)
    child, cp = widen(arch, params, 1, key, factor=2)
    wm = widen_map(arch, 1, key, factor=2)
    assert child.layers[1].features == 8 and list(wm.src[:4]) == [0, 1, 2, 3]
    k_parent, k_child = params["layers"][1]["kernel"], cp["layers"][1]["kernel"]
    np.testing.assert_array_equal(k_child, k_parent[..., wm.src])
    # next layer is conv: kernel (k, k, in, out), in-channels divided by the count of their donor
    nxt = cp["layers"][2]["kernel"]
    np.testing.assert_allclose(nxt, params["layers"][2]["kernel"][:, :, wm.src, :] / wm.counts[None, None, :, None])
    # each donor's outgoing weights sum back to the parent's
    summed = jax.ops.segment_sum(jnp.moveaxis(nxt, 2, 0), wm.src, num_segments=4)
    np.testing.assert_allclose(jnp.moveaxis(summed, 0, 2), params["layers"][2]["kernel"], rtol=1e-6, atol=1e-7)


def test_widen_last_hidden_layer_feeds_the_heads():
    arch, params = GGCNN, _random_params(GGCNN, 4)
    child, cp = widen(arch, params, 5, jax.random.key(2), factor=2)
    assert cp["head"]["kernel"].shape == (2, 2, 64, 4)
    assert cp["layers"][5]["kernel"].shape == (9, 9, 64, 16)  # transposed layout (k, k, out, in)


def test_operators_are_deterministic_in_the_key():
    arch, params = GGCNN, _random_params(GGCNN, 0)
    a = widen(arch, params, 0, jax.random.key(5), factor=3)[1]
    b = widen(arch, params, 0, jax.random.key(5), factor=3)[1]
    c = widen(arch, params, 0, jax.random.key(6), factor=3)[1]
    assert all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert not bool(jnp.array_equal(a["layers"][0]["kernel"], c["layers"][0]["kernel"]))


def test_bad_operators_raise_ggerror():
    params = _random_params(GGCNN2, 0)
    with pytest.raises(GGError, match="max_pool"):
        widen(GGCNN2, params, 2, jax.random.key(0))
    with pytest.raises(GGError, match="out of range"):
        deepen(GGCNN2, params, 99)
    with pytest.raises(GGError, match="factor"):
        widen(GGCNN2, params, 0, jax.random.key(0), factor=1)
    with pytest.raises(GGError, match="noise"):
        widen(GGCNN2, params, 0, jax.random.key(0), noise=-1.0)
    even = Arch((Layer("conv", 4, 4, 2), Layer("conv_transpose", 4, 4, 2)), name="even")
    with pytest.raises(GGError, match="even"):
        deepen(even, _random_params(even, 0), 0)
    assert [o.kind for o in expansion_ops(even, transpose=True)] == ["widen", "widen"]
    assert Op.from_code("w2x3") == Op("widen", 2, 3.0) and Op.from_code(Op("deepen", 4).code) == Op("deepen", 4)


# --- symmetry-breaking noise -----------------------------------------------------------------

def _make_train(arch, x, target):
    """RMSProp on a regression to `target`; returns the params after each of `checkpoints` steps."""
    opt = optax.rmsprop(1e-3)

    def loss(p):
        return jnp.mean((jnp.stack(apply(arch, p, x), -1) - target) ** 2)

    @jax.jit
    def step(p, s):
        u, s = opt.update(jax.grad(loss)(p), s, p)
        return optax.apply_updates(p, u), s

    def train(params, checkpoints):
        s, out = opt.init(params), []
        for i in range(max(checkpoints)):
            params, s = step(params, s)
            if i + 1 in checkpoints:
                out.append(params)
        return out

    return train


def test_noise_changes_the_function_by_its_scale(nets):
    arch, params, x, y0 = nets["narrow"]
    scale = max(float(jnp.abs(v).max()) for v in y0)
    errs = [_max_err(y0, apply(*widen(arch, params, 1, jax.random.key(3), noise=n), x)) for n in (1e-3, 1e-2)]
    assert 0 < errs[0] <= 10 * 1e-3 * scale and errs[1] <= 10 * 1e-2 * scale
    assert 3 < errs[1] / errs[0] < 30  # linear in the noise scale


def test_replicas_diverge_only_with_noise():
    # Without noise a copy and its donor get identical gradients, hence identical RMSProp updates:
    # they stay copies forever, up to float rounding (the thesis code's widening). With noise their
    # updates differ, the gap grows with training, and more so for more noise.
    arch, params = NARROW, _random_params(NARROW, 0)
    x = jnp.asarray(np.random.default_rng(2).normal(size=(2, 24, 24, 1)), jnp.float32)
    target = jnp.asarray(np.random.default_rng(5).normal(size=(2, 24, 24, 4)), jnp.float32)
    wm = widen_map(arch, 0, jax.random.key(3))
    train = _make_train(widen(arch, params, 0, jax.random.key(3))[0], x, target)

    def update_gaps(noise):
        _, cp = widen(arch, params, 0, jax.random.key(3), noise=noise)
        gaps = []
        for p in train(cp, (20, 40)):
            delta = p["layers"][0]["kernel"] - cp["layers"][0]["kernel"]
            gaps.append(float(jnp.abs(delta[..., 8:] - delta[..., wm.src[8:]]).max()))
        return gaps, float(jnp.abs(delta).max())

    (g0, moved), (g1, _), (g2, _) = update_gaps(0.0), update_gaps(1e-2), update_gaps(1e-1)
    # trained, yet the copies did not move apart: at most a few float32 ulps of the ~0.1 weights
    # (2**-27 = 7.5e-9 seen with XLA CPU's reordered sums), 1e-4 of the 1e-2 noise's gap (2.6e-4)
    assert max(g0) <= 3e-8 and moved > 1e-2
    assert 1e-5 < g1[0] < g1[1] and g2[0] < g2[1]  # the gap grows with training
    assert g1[0] < g2[0]


# --- optimizer state -------------------------------------------------------------------------

def _grads(arch, params, x, target):
    return jax.grad(lambda p: jnp.sum((jnp.stack(apply(arch, p, x), -1) - target) ** 2))(params)


@pytest.mark.parametrize("op", [Op("widen", 1, 2), Op("widen", 5, 3), Op("deepen", 4)])
@pytest.mark.parametrize("make_opt", [lambda: optax.rmsprop(1e-3, momentum=0.9, eps=1e-20),
                                      lambda: optax.adam(1e-3), lambda: optax.sgd(1e-3, momentum=0.9)],
                         ids=["rmsprop_momentum", "adam", "sgd_momentum"])
def test_mapped_opt_state_equals_the_childs_moments(nets, op, make_opt):
    # One optimizer step from a fresh state holds moments of the gradient (nu = (1-ρ)g², mu = (1-β)g,
    # trace = update). The child's gradient at the transferred params is the parent's re-indexed and
    # scaled (module docstring), so mapping the parent's state must give the child's state exactly.
    arch, params, x, _ = nets["narrow"]
    target = jax.random.normal(jax.random.key(9), x.shape[:3] + (4,))
    key = jax.random.key(4)
    child, cp = apply_op(arch, params, op, key)
    opt = make_opt()
    _, s_parent = opt.update(_grads(arch, params, x, target), opt.init(params), params)
    _, s_child = opt.update(_grads(child, cp, x, target), opt.init(cp), cp)
    mapped = map_opt_state(arch, s_parent, op, key)
    assert jax.tree_util.tree_structure(mapped) == jax.tree_util.tree_structure(s_child)
    for (path, got), want in zip(jax.tree_util.tree_leaves_with_path(mapped), jax.tree.leaves(s_child)):
        assert got.shape == want.shape
        if op.kind == "deepen" and _in_layer(path, op.layer + 1):
            want = jnp.zeros_like(want)  # the inserted layer has no history: its moments start at zero
        np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-5 * float(jnp.abs(want).max()) + 1e-20)


def _in_layer(path, index):
    keys = [getattr(k, "key", getattr(k, "idx", None)) for k in path]
    return any(a == "layers" and b == index for a, b in zip(keys, keys[1:]))


def test_map_opt_state_needs_the_widen_key(nets):
    arch, params, _, _ = nets["narrow"]
    with pytest.raises(GGError, match="key"):
        map_opt_state(arch, optax.rmsprop(1e-3).init(params), Op("widen", 0, 2))


def test_grow_ggcnn_plus_is_ggcnn_plus_and_exact():
    # GG-CNN+ is GG-CNN grown by the thesis's four Net2Net operators (§5.2.1); the growth is exact.
    from gg.nets import GGCNN, GGCNN_PLUS, apply, init
    from gg.search.net2net import grow_ggcnn_plus

    params = init(jax.random.key(0), GGCNN)
    arch, child = grow_ggcnn_plus(GGCNN, params, jax.random.key(1))
    assert arch == GGCNN_PLUS
    x = jax.random.uniform(jax.random.key(2), (1, 48, 48, 1), minval=-0.05, maxval=0.05)
    for a, b in zip(apply(GGCNN, params, x), apply(arch, child, x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
