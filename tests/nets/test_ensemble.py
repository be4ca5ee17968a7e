"""gg.nets.ensemble: stacked members run as one network (the mean of their raw maps), everywhere params go."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gg.nets import apply, ensemble, get_arch, init
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.nets.postprocess import predict_grasp, predict_maps, preprocess_depth
from gg.types import GGError

ARCH = get_arch("ggcnn")
NO_SMOOTH = dict(sigma_quality=0.0, sigma_angle=0.0, sigma_width=0.0)


@pytest.fixture(scope="module")
def members():
    return [init(jax.random.key(i), ARCH) for i in range(3)]


def _depth():
    d = np.full((48, 48), 0.5, np.float32)
    d[18:30, 10:38] = 0.44
    return d


def test_stack_members_unstack(members):
    e = ensemble.stack(members)
    assert ensemble.members(ARCH, e) == 3 and ensemble.members(ARCH, members[0]) == 0
    assert ensemble.check_network(ARCH, e) == 3
    for got, want in zip(ensemble.unstack(ARCH, e), members):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_maps_are_the_members_mean(members):
    # Raw maps (no smoothing): quality and width are the members' means; the angle is read from the
    # mean angle vector, ½·atan2(mean sin 2θ, mean cos 2θ) (the circular mean, as in test-time augmentation).
    d = _depth()
    got = predict_maps(ARCH, ensemble.stack(members), d, **NO_SMOOTH)
    x = jnp.asarray(preprocess_depth(jnp.asarray(d)).net_input)[None, ..., None]
    raw = [apply(ARCH, p, x) for p in members]
    mean = lambda f: np.mean([np.asarray(getattr(r, f))[0] for r in raw], 0)
    np.testing.assert_allclose(np.asarray(got.quality), mean("quality"), atol=1e-5)
    np.testing.assert_allclose(np.asarray(got.width_px), 150.0 * mean("width"), atol=1e-3)  # WIDTH_SCALE_PX
    np.testing.assert_allclose(np.asarray(got.angle), 0.5 * np.arctan2(mean("sin2"), mean("cos2")), atol=1e-4)


def test_one_member_is_the_network_and_tta_runs_per_member(members):
    d = _depth()
    for tta in (False, True):
        one = predict_maps(ARCH, ensemble.stack(members[:1]), d, tta=tta)
        net = predict_maps(ARCH, members[0], d, tta=tta)
        for a, b in zip(one, net):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    g = predict_grasp(ARCH, ensemble.stack(members), np.stack([d, d]), k=2, tta=True)
    assert g.row.shape == (2, 2)


def test_checkpoint_round_trip(members, tmp_path):
    e = ensemble.stack(members)
    ck = load_checkpoint(save_checkpoint(tmp_path / "e.msgpack", arch=ARCH, params=e))
    assert ensemble.members(ck.arch, ck.params) == 3
    for a, b in zip(jax.tree.leaves(ck.params), jax.tree.leaves(e)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    one = load_checkpoint(save_checkpoint(tmp_path / "one.msgpack", arch=ARCH, params=members[0]))
    assert ensemble.members(one.arch, one.params) == 0


def test_damaged_member_count_is_refused(members, tmp_path):
    from flax import serialization

    path = save_checkpoint(tmp_path / "e.msgpack", arch=ARCH, params=ensemble.stack(members))
    for bad, match in ((2, "says 2 ensemble members but its params hold 3"), (0, "says 0 ensemble members"),
                       (-1, "member count"), ("3", "member count")):
        state = serialization.msgpack_restore(path.read_bytes())
        state["members"] = bad
        p = tmp_path / f"bad{bad}.msgpack"
        p.write_bytes(serialization.msgpack_serialize(state))
        with pytest.raises(GGError, match=match):
            load_checkpoint(p)


def test_bad_ensembles_are_refused(members):
    with pytest.raises(GGError, match="non-empty list"):
        ensemble.stack([])
    with pytest.raises(GGError, match="same architecture"):
        ensemble.stack([members[0], init(jax.random.key(0), get_arch("ggcnn_plus"))])
    e = ensemble.stack(members)
    ragged = jax.tree.map(lambda a: a, e)
    ragged["layers"][0]["kernel"] = ragged["layers"][0]["kernel"][:2]
    with pytest.raises(GGError, match="3 members on every leaf"):
        predict_grasp(ARCH, ragged, _depth())
    wrong = jax.tree.map(lambda a: a, e)
    wrong["layers"][1]["kernel"] = wrong["layers"][1]["kernel"][:, :1]
    with pytest.raises(GGError, match="ensemble member: .*layer 1 kernel"):
        predict_grasp(ARCH, wrong, _depth())


def test_average_is_one_network_of_the_members_mean_weights(members):
    params_list = members
    avg = ensemble.average(params_list)
    assert ensemble.members(ARCH, avg) == 0 and ensemble.check_network(ARCH, avg) == 0  # one network
    for leaf, *leaves in zip(jax.tree.leaves(avg), *(jax.tree.leaves(p) for p in params_list)):
        assert leaf.shape == leaves[0].shape
        np.testing.assert_allclose(leaf, sum(np.asarray(x, np.float64) for x in leaves) / len(leaves), rtol=1e-6,
                                   atol=1e-7)
    one = ensemble.average(params_list[:1])
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(params_list[0])))
    with pytest.raises(GGError, match="same architecture"):
        ensemble.average([params_list[0], init(jax.random.key(9), get_arch("ggcnn_plus"))])
