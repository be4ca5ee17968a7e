"""Our HDF5 format: round trip, resumable writer, Jacquard export, Cornell/Jacquard conversion."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import tifffile

import gg.data.convert as convert_mod
from gg.data import (DatasetWriter, Rect, convert_cornell, convert_jacquard, corners_to_rect, export_jacquard,
                     iter_jacquard, read_dataset, rect_to_corners, write_dataset)
from gg.types import GGError


def _arrays(n=5, h=12, w=16, r=3, seed=0):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 0.8, (n, h, w)).astype(np.float32)
    rects = rng.uniform(0, 12, (n, r, 4, 2)).astype(np.float32)
    valid = rng.random((n, r)) > 0.3
    return depth, rects, valid


META = {"source": "unit test", "generator": "tests/data/test_h5.py", "command": "pytest", "seed": 7}


def test_round_trip(tmp_path):
    depth, rects, valid = _arrays()
    path = write_dataset(tmp_path / "d.h5", depth, rects, valid, meta=META, ids=[f"img{i}" for i in range(5)],
                         object_names=["mug"] * 5, seeds=range(5))
    ds = read_dataset(path)
    np.testing.assert_array_equal(ds.depth, depth)
    np.testing.assert_array_equal(ds.rects, rects)
    np.testing.assert_array_equal(ds.rect_valid, valid)
    assert ds.ids.tolist() == [f"img{i}" for i in range(5)] and ds.object_names.tolist() == ["mug"] * 5
    np.testing.assert_array_equal(ds.seeds, np.arange(5))
    assert ds.meta["seed"] == 7 and ds.meta["source"] == "unit test"
    assert "created" in ds.meta and "gg_version" in ds.meta
    with h5py.File(path) as f:  # the provenance is readable without gg
        assert f.attrs["format"] == "gg-grasp-dataset" and f.attrs["command"] == "pytest"
        assert json.loads(f.attrs["meta"])["generator"] == "tests/data/test_h5.py"
    assert not list(tmp_path.glob(".*tmp*"))


def test_write_errors(tmp_path):
    depth, rects, valid = _arrays()
    with pytest.raises(GGError, match="depth must be"):
        write_dataset(tmp_path / "d.h5", depth[0], rects, valid)
    with pytest.raises(GGError, match="rect_valid"):
        write_dataset(tmp_path / "d.h5", depth, rects, valid[:, :2])
    with pytest.raises(GGError, match="ids"):
        write_dataset(tmp_path / "d.h5", depth, rects, valid, ids=["a"])
    bad = rects.copy()
    bad[valid] = np.nan
    with pytest.raises(GGError, match="NaN"):
        write_dataset(tmp_path / "d.h5", depth, bad, valid)
    with pytest.raises(GGError, match="not found"):
        read_dataset(tmp_path / "missing.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(GGError, match="not a gg-grasp-dataset"):
        read_dataset(tmp_path / "other.h5")


def test_writer_resumes_after_interruption(tmp_path):
    depth, rects, valid = _arrays(n=7, r=2)
    path = tmp_path / "gen.h5"
    w = DatasetWriter(path, shape=(12, 16), max_rects=3, meta=META)
    w.append(depth[:3], rects[:3], valid[:3], ids=list("abc"), seeds=[0, 1, 2])
    w.append(depth[3:4], rects[3:4], valid[3:4], ids=["d"], seeds=[3])
    del w  # the job dies here, mid-way through writing the next chunk:
    (tmp_path / "gen.h5.parts" / ".part_000000004_000003.npz.tmp.npz").write_bytes(b"half")
    assert not path.exists()
    with pytest.raises(GGError, match="other settings"):
        DatasetWriter(path, shape=(12, 16), max_rects=4, meta=META)
    w = DatasetWriter(path, shape=(12, 16), max_rects=3, meta=META)
    assert w.n_written == 4
    w.append(depth[4:], rects[4:], valid[4:], ids=list("efg"), seeds=[4, 5, 6])
    w.finalize()
    assert not (tmp_path / "gen.h5.parts").exists()
    ds = read_dataset(path)
    np.testing.assert_array_equal(ds.depth, depth)
    np.testing.assert_array_equal(ds.rects[:, :2], rects)
    assert not ds.rect_valid[:, 2].any()  # padded to max_rects
    np.testing.assert_array_equal(ds.rect_valid[:, :2], valid)
    assert ds.ids.tolist() == list("abcdefg") and ds.seeds.tolist() == list(range(7))
    with pytest.raises(GGError, match="already exists"):
        DatasetWriter(path, shape=(12, 16), max_rects=3, meta=META)


def test_export_jacquard_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    rects = np.asarray(rect_to_corners(Rect(rng.uniform(10, 50, (2, 3, 2)), rng.uniform(-1.5, 1.5, (2, 3)),
                                            rng.uniform(10, 30, (2, 3)), rng.uniform(5, 10, (2, 3)))))
    valid = np.array([[True, True, False], [True, False, False]])
    depth = rng.uniform(0.5, 0.8, (2, 64, 64)).astype(np.float32)
    write_dataset(tmp_path / "d.h5", depth, rects, valid, ids=["obj/0_obj", "obj/1_obj"])
    export_jacquard(read_dataset(tmp_path / "d.h5"), tmp_path / "jq")
    samples = list(iter_jacquard(tmp_path / "jq"))
    assert [s.id for s in samples] == ["obj/0_obj", "obj/1_obj"]
    for s, d, r, v in zip(samples, depth, rects, valid):
        np.testing.assert_array_equal(s.depth, d)
        np.testing.assert_allclose(s.rects, r[v], atol=3e-3)


def _cornell_folder(tmp_path, write_pcd, cpos_text):
    root = tmp_path / "cornell"
    (root / "01").mkdir(parents=True)
    truth = {}
    for k, name in enumerate(["pcd0100", "pcd0101", "pcd0102"]):
        truth[name] = write_pcd(root / "01" / f"{name}.txt", n=300, seed=k)
        (root / "01" / f"{name}cpos.txt").write_text(cpos_text if k != 1 else cpos_text[: cpos_text.index("NaN")])
    return root, truth


def test_convert_cornell_and_resume(tmp_path, monkeypatch, write_pcd, cpos_text):
    root, truth = _cornell_folder(tmp_path, write_pcd, cpos_text)
    ref = read_dataset(convert_cornell(root, tmp_path / "ref.h5", command="gg data convert"))
    assert ref.depth.shape == (3, 300, 300) and ref.rects.shape == (3, 2, 4, 2)
    assert ref.ids.tolist() == ["01/pcd0100", "01/pcd0101", "01/pcd0102"]
    assert ref.rect_valid.sum(1).tolist() == [2, 1, 2]
    assert np.isfinite(ref.depth).all()
    # Centre crop of 480x640 starts at (90, 170): corners shift by that much.
    np.testing.assert_allclose(ref.rects[0, 0, 0], [319.7 - 90, 253 - 170], atol=1e-4)
    rows, cols, z_m, _ = truth["pcd0100"]
    inside = (rows >= 90) & (rows < 390) & (cols >= 170) & (cols < 470)
    np.testing.assert_allclose(ref.depth[0][rows[inside] - 90, cols[inside] - 170], z_m[inside], atol=2e-5)
    assert ref.meta["crop"] == "center" and ref.meta["command"] == "gg data convert"

    # Legacy crop around the GT centre: corners' mean (rows 215..., clamped) picks another window.
    gt = read_dataset(convert_cornell(root, tmp_path / "gt.h5", crop="gt"))
    c = np.mean(gt.rects[0][gt.rect_valid[0]].reshape(-1, 2), 0)
    assert np.all(np.abs(c - 150) <= 1.0)

    # Interrupt a conversion after the first image, then run it again: same file as uninterrupted.
    monkeypatch.setattr(convert_mod, "_CHUNK", 1)
    real = convert_mod.read_cornell_sample
    calls = []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(convert_mod, "read_cornell_sample", flaky)
    with pytest.raises(KeyboardInterrupt):
        convert_cornell(root, tmp_path / "resumed.h5", command="gg data convert")
    monkeypatch.setattr(convert_mod, "read_cornell_sample", real)
    resumed = read_dataset(convert_cornell(root, tmp_path / "resumed.h5", command="gg data convert"))
    for a, b in zip(resumed[:6], ref[:6]):
        np.testing.assert_array_equal(a, b)


def test_convert_jacquard(tmp_path):
    obj = tmp_path / "jq" / "abc"
    obj.mkdir(parents=True)
    depth = np.full((64, 64), 1.5, np.float32)
    depth[20:30, 30:40] = 1.4
    tifffile.imwrite(obj / "0_abc_perfect_depth.tiff", depth)
    (obj / "0_abc_grasps.txt").write_text("34.5;24.5;0;20;8\n34.5;24.5;90;20;8\n")
    ds = read_dataset(convert_jacquard(tmp_path / "jq", tmp_path / "j.h5", size=32))
    assert ds.depth.shape == (1, 32, 32) and ds.object_names.tolist() == ["abc"]
    r = corners_to_rect(ds.rects[0])
    # Pixel-centre scaling by 1/2: (24.5 + 0.5) / 2 - 0.5 = 12, (34.5 + 0.5) / 2 - 0.5 = 17; sizes halve.
    np.testing.assert_allclose(r.center, [[12, 17], [12, 17]], atol=1e-4)
    np.testing.assert_allclose(r.length, [10, 10], atol=1e-4)
    np.testing.assert_allclose(r.width, [4, 4], atol=1e-4)
    # The block of 1.4 m at rows 20..29, cols 30..39 lands on rows 10..14, cols 15..19.
    np.testing.assert_allclose(ds.depth[0, 11:14, 16:19], 1.4, atol=1e-5)
    np.testing.assert_allclose(ds.depth[0, 0, 0], 1.5, atol=1e-6)
