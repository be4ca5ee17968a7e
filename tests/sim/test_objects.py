"""Object library: random_urdfs split, convex pieces within MJX's vertex guidance, user meshes."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from gg.sim import objects
from gg.types import GGError


@pytest.fixture(scope="module")
def three():
    return objects.load_objects("test", max_objects=3)


def test_split_is_pybullet_grasping_env_split():
    test, train = objects.random_urdfs_paths("test"), objects.random_urdfs_paths("train")
    assert len(test) == 100 and len(train) == 900
    assert all(os.path.basename(os.path.dirname(p)).endswith("0") for p in test)
    assert not any(os.path.basename(os.path.dirname(p)).endswith("0") for p in train)


def test_library_objects_are_small_centred_hulls(three):
    assert [o.name for o in three] == ["random_urdfs/000", "random_urdfs/010", "random_urdfs/020"]
    for o in three:
        assert o.mass == pytest.approx(0.1)  # URDF <mass value="0.1"/>
        assert 1 <= len(o.pieces) <= 8
        vols, cents = [], []
        for v, f in o.pieces:
            assert v.dtype == np.float32 and f.dtype == np.int32
            assert 4 <= len(v) <= 32
            m = trimesh.Trimesh(v, f)
            assert m.is_convex
            vols.append(m.volume)
            cents.append(m.center_mass)
        com = (np.array(cents) * np.array(vols)[:, None]).sum(0) / sum(vols)
        np.testing.assert_allclose(com, 0.0, atol=1e-6)
        # URDF scale 0.015 on OBJ units of ~3-8: objects of 5-20 cm
        assert 0.05 < o.extent < 0.25


def test_mesh_hash_is_stable_and_distinct(three):
    again = objects.load_objects("test", indices=[0])[0]
    assert again.mesh_hash == three[0].mesh_hash
    assert len({o.mesh_hash for o in three}) == 3


def test_reduce_hull_caps_vertices_and_keeps_volume():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(300, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    hull, ratio = objects.reduce_hull(p, 32)
    assert len(hull.vertices) <= 32
    # 32 well-spread points on a unit sphere keep most of its 4.19 volume
    assert 0.75 < ratio <= 1.0
    assert hull.volume == pytest.approx(ratio * trimesh.convex.convex_hull(p).volume, rel=1e-6)


def test_merge_caps_piece_count():
    path = [p for p in objects.random_urdfs_paths("test") if p.endswith("110.urdf")][0]
    o = objects.load_objects([path], max_pieces=8)[0]
    assert len(o.pieces) == 8 and "merged" in o.notes


def test_user_box_mesh_density(tmp_path):
    path = str(tmp_path / "box.stl")
    trimesh.creation.box((0.1, 0.05, 0.02)).export(path)
    o = objects.load_objects([path], density=1000.0)[0]
    assert len(o.pieces) == 1
    assert o.mass == pytest.approx(1000.0 * 0.1 * 0.05 * 0.02)
    assert o.extent == pytest.approx(0.1, abs=1e-6)


def test_user_nonconvex_mesh_is_decomposed(tmp_path):
    path = str(tmp_path / "ring.obj")
    trimesh.creation.annulus(r_min=0.03, r_max=0.05, height=0.02, sections=16).export(path)
    o = objects.load_objects([path], mass=0.2)[0]
    assert len(o.pieces) >= 3  # a ring is not one convex piece
    assert "coacd" in o.notes and "hull volume" in o.notes
    assert o.mass == 0.2


def test_bad_inputs():
    with pytest.raises(GGError, match="missing"):
        objects.load_objects(["/nonexistent/thing.obj"])
    with pytest.raises(GGError, match="index"):
        objects.load_objects("test", indices=[1000])
    nan_obj = [p for p in objects.random_urdfs_paths("train") if p.endswith("168.urdf")]
    with pytest.raises(GGError, match="no valid convex piece"):
        objects.load_objects(nan_obj)  # random_urdfs/168 holds only NaN vertices
    with pytest.raises(GGError, match="mass"):
        objects.make_object("x", [np.eye(4)[:, :3]], mass=0.0)
