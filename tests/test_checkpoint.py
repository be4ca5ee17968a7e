import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import serialization

import gg.nets as nets
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.types import GGError


def _opt():
    return optax.rmsprop(1e-3, decay=0.9, eps=1e-8, eps_in_sqrt=False)


def _trained_state(arch, seed=0):
    """Random params and a random (non-zero) RMSProp state, from a seeded numpy Generator
    (eager `init` / `update` compile one op per shape: slow on a loaded CPU)."""
    rng = np.random.default_rng(seed)
    fill = lambda s: jnp.asarray(rng.normal(size=s.shape), jnp.float32)
    params = jax.tree.map(fill, jax.eval_shape(lambda: nets.init(jax.random.key(0), arch)))
    state = jax.tree.map(fill, jax.eval_shape(_opt().init, params))
    return params, state


def _assert_tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("arch", [nets.NARROW, nets.GGCNN2], ids=lambda a: a.name)
def test_round_trip_arch_params_opt_state(tmp_path, arch):
    params, state = _trained_state(arch)
    config = {"lr": 1e-3, "arch": arch.name}
    meta = {"epoch": 3, "history": [{"train/loss": 1.5}], "rng_key": [1, 2]}
    path = save_checkpoint(tmp_path / "ck.msgpack", arch=arch, params=params, opt_state=state,
                           config=config, meta=meta)
    ck = load_checkpoint(path, optimizer=_opt())
    assert ck.arch == arch
    _assert_tree_equal(ck.params, params)
    _assert_tree_equal(ck.opt_state, state)  # same optax NamedTuple structure and values
    assert type(ck.opt_state[0]) is type(state[0])
    assert ck.config == config and ck.meta == meta
    # The restored params run.
    out = nets.apply(ck.arch, ck.params, jnp.zeros((1, 48, 48, 1)))
    assert out.quality.shape == (1, 48, 48)


def test_params_only_is_small_and_loads_without_optimizer(tmp_path):
    params, state = _trained_state(nets.GGCNN)
    small = save_checkpoint(tmp_path / "w.msgpack", arch=nets.GGCNN, params=params)
    full = save_checkpoint(tmp_path / "f.msgpack", arch=nets.GGCNN, params=params, opt_state=state)
    # 62,420 float32 = 249,680 bytes of payload; the overhead (keys, arch JSON) stays small.
    assert 249_680 < small.stat().st_size < 249_680 + 8_000
    assert full.stat().st_size > 2 * 249_680
    ck = load_checkpoint(small)
    assert ck.opt_state is None and ck.config is None and ck.meta == {}
    ck = load_checkpoint(full)  # no optimizer given: the raw state dict comes back
    assert isinstance(ck.opt_state, dict)


def test_atomic_write_leaves_no_temporaries(tmp_path):
    params, _ = _trained_state(nets.SHALLOW)
    for _ in range(2):  # overwriting goes through os.replace too
        save_checkpoint(tmp_path / "a.msgpack", arch=nets.SHALLOW, params=params)
    assert [p.name for p in tmp_path.iterdir()] == ["a.msgpack"]


def test_bad_files_raise_gg_error(tmp_path):
    with pytest.raises(GGError, match="not found"):
        load_checkpoint(tmp_path / "missing.msgpack")
    junk = tmp_path / "junk.msgpack"
    junk.write_bytes(b"\x00\x01not msgpack at all")
    with pytest.raises(GGError, match="gg checkpoint.*damaged or was not written by gg.*save_checkpoint"):
        load_checkpoint(junk)
    junk.write_bytes(serialization.msgpack_serialize({"format": "other"}))  # msgpack, but not ours
    with pytest.raises(GGError, match="not a gg checkpoint.*damaged or was not written by gg.*save_checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(GGError, match="do not match"):
        save_checkpoint(tmp_path / "x.msgpack", arch=nets.GGCNN, params=_trained_state(nets.NARROW)[0])
    assert not (tmp_path / "x.msgpack").exists()
