"""Cornell and Jacquard readers on tiny fixture files written in the real formats."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile

from gg.data import (corners_to_rect, iter_cornell, iter_jacquard, read_cpos, read_depth_tiff, read_jacquard_grasps,
                     read_pcd, write_jacquard_grasps)
from gg.types import GGError

def test_read_pcd_z_and_range(tmp_path, write_pcd):
    rows, cols, z_m, base = write_pcd(tmp_path / "pcd0100.txt")
    z = read_pcd(tmp_path / "pcd0100.txt")  # default: z-depth of the fitted camera
    assert z.shape == (480, 640) and z.dtype == np.float32
    np.testing.assert_allclose(z[rows, cols], z_m, atol=2e-5)
    assert np.isnan(z).sum() == 480 * 640 - len(rows)
    rng = read_pcd(tmp_path / "pcd0100.txt", depth="range")
    np.testing.assert_allclose(rng[rows, cols], np.linalg.norm(base, axis=1) / 1000, rtol=1e-6)


def test_read_pcd_errors(tmp_path):
    with pytest.raises(GGError, match="nope.txt"):
        read_pcd(tmp_path / "nope.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("FIELDS x y z rgb index\nDATA ascii\n1 2 3 0 5\n1 2 three 0 6\n")
    with pytest.raises(GGError, match="unparsable"):
        read_pcd(bad)
    bad.write_text("FIELDS x y z rgb index\nDATA ascii\n1 2 3 0\n")
    with pytest.raises(GGError, match="columns"):
        read_pcd(bad)
    bad.write_text("FIELDS x y z rgb index\nDATA binary\n")
    with pytest.raises(GGError, match="ASCII"):
        read_pcd(bad)
    bad.write_text("FIELDS x y z rgb index\nDATA ascii\n1 2 3 0 999999\n")
    with pytest.raises(GGError, match="outside"):
        read_pcd(bad, depth="range")
    # Points that no pinhole camera could have seen (random pixels) are refused for z-depth.
    rng = np.random.default_rng(0)
    pts = rng.uniform(-500, 500, (200, 3))
    idx = rng.choice(480 * 640, 200, replace=False)
    lines = "".join(f"{a} {b} {c} 0 {i}\n" for (a, b, c), i in zip(pts, idx))
    bad.write_text("FIELDS x y z rgb index\nDATA ascii\n" + lines)
    with pytest.raises(GGError, match="pinhole"):
        read_pcd(bad)


def test_read_cpos(tmp_path, cpos_text):
    (tmp_path / "pcd0100cpos.txt").write_text(cpos_text)
    rects = read_cpos(tmp_path / "pcd0100cpos.txt")
    assert rects.shape == (2, 4, 2)  # the NaN rectangle is skipped
    np.testing.assert_allclose(rects[0, 0], [319.7, 253])  # "x y" = (col, row) -> [row, col]
    r = corners_to_rect(rects[1])
    # Second box: p0 -> p1 goes +40 columns: angle 0, length 40, jaw 30, centre (215, 320.5).
    np.testing.assert_allclose([r.angle, r.length, r.width], [0, 40, 30], atol=1e-5)
    np.testing.assert_allclose(r.center, [215, 320.5], atol=1e-4)


def test_read_cpos_errors(tmp_path):
    p = tmp_path / "pcd0101cpos.txt"
    p.write_text("1 2\n3 4\n5 6\n")
    with pytest.raises(GGError, match="multiple of 4"):
        read_cpos(p)
    p.write_text("1 2\n3 4\n5 x\n7 8\n")
    with pytest.raises(GGError, match=r"pcd0101cpos.txt:3"):
        read_cpos(p)
    with pytest.raises(GGError, match="cannot read"):
        read_cpos(tmp_path / "missing.txt")


def test_iter_cornell(tmp_path, write_pcd, cpos_text):
    sub = tmp_path / "01"
    sub.mkdir()
    rows, cols, z_m, _ = write_pcd(sub / "pcd0100.txt", n=300, seed=1)
    (sub / "pcd0100cpos.txt").write_text(cpos_text)
    tiff = np.full((480, 640), 0.7, np.float32)
    tifffile.imwrite(sub / "pcd0100d.tiff", tiff)
    samples = list(iter_cornell(tmp_path))
    assert [s.id for s in samples] == ["01/pcd0100"]
    np.testing.assert_allclose(samples[0].depth[rows, cols], z_m, atol=2e-5)
    assert samples[0].rects.shape == (2, 4, 2)
    from_tiff = next(iter_cornell(tmp_path, source="tiff"))
    np.testing.assert_array_equal(from_tiff.depth, tiff)
    (sub / "pcd0100d.tiff").unlink()
    with pytest.raises(GGError, match="pcd0100d.tiff"):
        next(iter_cornell(tmp_path, source="tiff"))
    with pytest.raises(GGError, match="not found"):
        next(iter_cornell(tmp_path / "missing_dir"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(GGError, match="no pcd"):
        next(iter_cornell(tmp_path / "empty"))


def test_read_depth_tiff_errors(tmp_path):
    tifffile.imwrite(tmp_path / "rgb.tiff", np.zeros((8, 8, 3), np.float32), photometric="rgb")
    with pytest.raises(GGError, match="one"):
        read_depth_tiff(tmp_path / "rgb.tiff")
    (tmp_path / "junk.tiff").write_bytes(b"not a tiff")
    with pytest.raises(GGError, match="junk.tiff"):
        read_depth_tiff(tmp_path / "junk.tiff")


def test_jacquard_grasps(tmp_path):
    p = tmp_path / "0_abc_grasps.txt"
    p.write_text("100;50;0;40;10\n512.5;300;30;80;20\n\n")
    rects = read_jacquard_grasps(p)
    assert rects.shape == (2, 4, 2)
    # theta 0: centre (row 50, col 100), opening 40 along the columns, jaw 10.
    np.testing.assert_allclose(rects[0], [[45, 80], [45, 120], [55, 120], [55, 80]], atol=1e-4)
    r = corners_to_rect(rects[1])
    np.testing.assert_allclose(r.center, [300, 512.5], atol=1e-3)
    np.testing.assert_allclose([r.angle, r.length, r.width], [-np.pi / 6, 80, 20], atol=1e-4)  # angle = -theta
    # Writing them back gives the same grasps.
    q = tmp_path / "back_grasps.txt"
    write_jacquard_grasps(q, rects)
    np.testing.assert_allclose(read_jacquard_grasps(q), rects, atol=2e-3)
    p.write_text("100;50;0;40\n")
    with pytest.raises(GGError, match=r"0_abc_grasps.txt:1"):
        read_jacquard_grasps(p)


def test_iter_jacquard(tmp_path):
    obj = tmp_path / "abc"
    obj.mkdir()
    depth = np.random.default_rng(0).uniform(1.4, 1.6, (64, 64)).astype(np.float32)
    tifffile.imwrite(obj / "0_abc_perfect_depth.tiff", depth)
    (obj / "0_abc_grasps.txt").write_text("32;30;10;20;8\n")
    (obj / "1_abc_grasps.txt").write_text("32;30;10;20;8\n")  # its depth file is missing
    it = iter_jacquard(tmp_path)
    s = next(it)
    assert (s.id, s.object_name) == ("abc/0_abc", "abc")
    np.testing.assert_array_equal(s.depth, depth)
    assert s.rects.shape == (1, 4, 2)
    with pytest.raises(GGError, match="1_abc_perfect_depth.tiff"):
        next(it)
