"""Scene generation: drops come to rest, seeds are reproducible, HDF5 round trip, resume."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

from gg.sim import mjcf, objects, scenes
from gg.types import GGError


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    objs = [objects.make_box()] + objects.load_objects("test", indices=[1])
    path = str(tmp_path_factory.mktemp("scenes") / "scenes.h5")
    sc = scenes.make_scenes(objs, 2, jax.random.key(3), out=path)
    return objs, sc, path


def test_scenes_rest_on_the_ground(generated):
    objs, sc, _ = generated
    assert len(sc) == 4
    np.testing.assert_array_equal(sc.object_index, [0, 0, 1, 1])
    np.testing.assert_allclose(np.linalg.norm(sc.quaternion, axis=1), 1.0, atol=1e-9)
    assert (np.linalg.norm(sc.position[:, :2], axis=1) < 0.5).all()
    # the 5 x 4 x 6 cm box rests on one of its faces: COM height is a half extent
    assert min(abs(sc.position[0, 2] - h) for h in (0.02, 0.025, 0.03)) < 1e-3


def test_same_key_same_scenes(generated):
    objs, sc, _ = generated
    again = scenes.make_scenes(objs[:1], 2, jax.random.key(3))
    np.testing.assert_array_equal(again.seed, sc.seed[:2])
    np.testing.assert_allclose(again.position, sc.position[:2], atol=1e-12)
    other = scenes.make_scenes(objs[:1], 2, jax.random.key(4))
    assert not np.array_equal(other.seed, sc.seed[:2])


def test_hdf5_round_trip_and_depth(generated, tmp_path):
    objs, sc, _ = generated
    sc.depth = {"top": np.random.default_rng(0).random((4, 8, 8)).astype(np.float32)}
    path = str(tmp_path / "s.h5")
    scenes.save_scenes(path, sc)
    back = scenes.load_scenes(path)
    sc.depth = {}
    np.testing.assert_array_equal(back.position, sc.position)
    np.testing.assert_array_equal(back.quaternion, sc.quaternion)
    np.testing.assert_array_equal(back.seed, sc.seed)
    assert [o.mesh_hash for o in back.objects] == [o.mesh_hash for o in objs]
    assert back.objects[1].pieces[0][0].tobytes() == objs[1].pieces[0][0].tobytes()
    assert back.depth["top"].shape == (4, 8, 8)
    assert back.settings == sc.settings


def test_stored_scene_stays_at_rest(generated):
    _, _, path = generated
    sc = scenes.load_scenes(path)
    for i in range(len(sc)):
        m = mjcf.build_model(sc.objects[sc.object_index[i]], with_gripper=False)
        d = mujoco.MjData(m)
        d.qpos[:3], d.qpos[3:7] = sc.position[i], sc.quaternion[i]
        for _ in range(int(1.0 / m.opt.timestep)):
            mujoco.mj_step(m, d)
        assert np.linalg.norm(d.qpos[:3] - sc.position[i]) < 1e-3  # < 1 mm in 1 s
        assert abs(abs(np.dot(d.qpos[3:7], sc.quaternion[i])) - 1.0) < 1e-4


def test_resume_skips_finished_objects(generated, monkeypatch):
    objs, sc, path = generated

    def boom(*a, **k):
        raise AssertionError("regenerated a finished object")

    monkeypatch.setattr(scenes, "_generate_object", boom)
    again = scenes.make_scenes(objs, 2, jax.random.key(3), out=path)
    np.testing.assert_array_equal(again.position, sc.position)


def test_bad_inputs(tmp_path):
    with pytest.raises(GGError, match="n_per_object"):
        scenes.make_scenes([objects.make_box()], 0, jax.random.key(0))
    with pytest.raises(GGError, match="missing"):
        scenes.load_scenes(str(tmp_path / "none.h5"))


def test_take_picks_rows_of_every_per_scene_field():
    from gg.sim.types import Scenes

    sc = Scenes([objects.make_box()], np.zeros(3, int), np.arange(9.0).reshape(3, 3), np.eye(4)[:3],
                np.array([7, 8, 9]), {"rule": "x"}, {"nadir": np.arange(12.0).reshape(3, 2, 2)})
    sub = sc.take([2, 0, 2])
    assert len(sub) == 3 and sub.objects is sc.objects and sub.settings == {"rule": "x"}
    np.testing.assert_array_equal(sub.position[:, 0], [6.0, 0.0, 6.0])
    np.testing.assert_array_equal(sub.quaternion, np.eye(4)[[2, 0, 2]])
    assert sub.seed.tolist() == [9, 7, 9]
    np.testing.assert_array_equal(sub.depth["nadir"][:, 0, 0], [8.0, 0.0, 8.0])
