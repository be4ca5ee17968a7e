"""The new commands end to end on the shipped samples: predict6d, convert, export onnx, samples; the light install."""

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

import gg.samples
from gg import cli

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
OBLIQUE = gg.samples.path("oblique_640x480")
OBLIQUE_K = gg.samples.path("oblique_640x480.json")
OBLIQUE_T = gg.samples.path("oblique_640x480.extrinsics.json")


def _run(capsys, argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _ok(capsys, argv) -> dict:
    rc, out, err = _run(capsys, argv)
    assert rc == 0, err
    return json.loads(out)


def _fails(capsys, argv, *words):
    rc, out, err = _run(capsys, argv)
    lines = err.strip().splitlines()
    assert rc == 2 and lines and lines[-1].startswith("gg: error:"), (rc, err)
    assert "Traceback" not in err
    for w in words:
        assert w in lines[-1], (w, lines[-1])


def _python(code: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=600, **kw)


# ----------------------------------------------------------------------------- samples

def test_samples_are_small_consistent_and_copyable(capsys, tmp_path):
    files = gg.samples.files()
    cornell = gg.samples.cornell_files()
    frames = files[: len(files) - len(cornell)]
    assert len(frames) == 3 * len(gg.samples.NAMES) and all(f.is_file() for f in files)
    assert sum(f.stat().st_size for f in frames) < 300_000
    assert gg.samples.path("cornell") == gg.samples.CORNELL and files[len(frames):] == cornell
    assert sorted(f.relative_to(gg.samples.CORNELL).as_posix() for f in cornell) == [
        f"01/pcd01{i:02d}{s}" for i in range(6) for s in (".txt", "cpos.txt")]
    assert sum(f.stat().st_size for f in cornell) < 600_000
    for name in gg.samples.NAMES:
        depth = iio.imread(gg.samples.path(name))
        k = json.loads(gg.samples.path(f"{name}.json").read_text())
        assert depth.dtype == np.uint16 and depth.shape == (k["height"], k["width"])
        assert 300 < np.median(depth) < 1500  # millimetres
        cli.check_extrinsics(json.loads(gg.samples.path(f"{name}.extrinsics.json").read_text())["camera_to_world"],
                             name)
    assert iio.imread(OBLIQUE).shape == (480, 640)
    with pytest.raises(ValueError, match="no sample"):
        gg.samples.path("nope")
    with pytest.raises(ValueError, match="no sample"):
        gg.samples.path("../__init__.py")
    rc, out, _ = _run(capsys, ["samples"])
    assert rc == 0 and out.split() == [str(f) for f in files]
    rc, out, _ = _run(capsys, ["samples", "--copy", tmp_path / "s"])
    assert rc == 0 and out.split() == [str(tmp_path / "s" / f.relative_to(gg.samples.FOLDER)) for f in files]
    assert (tmp_path / "s" / "nadir_300_a.png").read_bytes() == gg.samples.path("nadir_300_a").read_bytes()
    assert (tmp_path / "s" / "cornell" / "01" / "pcd0105cpos.txt").read_bytes() == cornell[-1].read_bytes()


def test_cornell_sample_converts_to_the_engine_images_and_successful_grasps(capsys, tmp_path):
    # The shipped Cornell folder (tools/make_samples.py): its centre crop is a data-engine image, its
    # rectangles the candidates that succeeded in their MuJoCo trial, inside the crop.
    from gg.data import read_dataset

    a = _ok(capsys, ["convert", "cornell", gg.samples.path("cornell"), tmp_path / "c.h5", "--no-progress"])
    ds = read_dataset(tmp_path / "c.h5")
    assert a["images"] == 6 and ds.depth.shape == (6, 300, 300) and np.isfinite(ds.depth).all()
    assert list(ds.ids) == [f"01/pcd01{i:02d}" for i in range(6)]
    assert 0.8 < float(np.median(ds.depth)) < 1.2  # the engine's cameras: 0.9-1.1 m from the object
    n = ds.rect_valid.sum(1)
    assert n.min() >= 50 and a["max_rects"] == n.max() == 64
    corners = ds.rects[ds.rect_valid]
    assert corners.min() > 0 and corners.max() < 300


def test_predict_on_a_shipped_sample_with_a_packaged_name(capsys, tmp_path):
    # The README's first example: a shipped frame, its intrinsics, a packaged model by name.
    a = _ok(capsys, ["predict", gg.samples.path("nadir_300_a"), "--intrinsics", gg.samples.path("nadir_300_a.json"),
                     "--weights", "ggcnn_plus", "--out", tmp_path / "a.png"])
    assert a["frame"] == "camera_optical" and a["grasps"] and a["weights"].endswith("ggcnn_plus.msgpack")
    g = a["grasps"][0]
    assert 0.4 < g["position"][2] < 0.55 and 0 < g["opening_m"] < 0.2  # on the object, 0.5 m below the camera
    _fails(capsys, ["predict", gg.samples.path("nadir_300_a"), "--weights", "ggcnn_huge", "--out", tmp_path / "b.png"],
           "ggcnn_huge", "packaged model name")


# ----------------------------------------------------------------------------- predict6d

def test_predict6d_three_ways_to_the_pose_agree(capsys, tmp_path):
    base = ["predict6d", OBLIQUE, "--intrinsics", OBLIQUE_K, "--weights", "ggcnn_plus"]
    auto = _ok(capsys, [*base, "--table-auto", "--out", tmp_path / "auto.png"])
    world = _ok(capsys, [*base, "--extrinsics", OBLIQUE_T, "--out", tmp_path / "world.png"])
    elev = _ok(capsys, [*base, "--camera-elevation", "60", "--out", tmp_path / "elev.png"])
    cam = _ok(capsys, [*base, "--out", tmp_path / "cam.png"])
    assert (tmp_path / "auto.png").stat().st_size > 10_000
    for r, frame in ((auto, "table"), (world, "world"), (elev, "table"), (cam, "camera_optical")):
        assert r["schema"] == "gg.predict6d/1" and r["status"] == "ok" and r["frame"] == frame
        assert r["view"] in ("front", "side", "top") and set(r["scores"]) == {"front", "side", "top"}
        (g,) = r["grasps"]
        m = np.array(g["pose_matrix"])
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-9)
        np.testing.assert_allclose(m[:3, 3], g["position"])
        np.testing.assert_allclose(m[:3, 0], g["closing"]) and np.testing.assert_allclose(m[:3, 2], g["approach"])
        q = np.array(g["quaternion_xyzw"])
        assert abs(np.linalg.norm(q) - 1) < 1e-5 and q[3] >= 0
        assert 0 < g["opening_m"] < 0.2 and g["frame"] == frame
    # The pipeline runs in the camera frame; the extrinsics only move its result.
    cam_pose = np.array(cam["grasps"][0]["pose_matrix"])
    for r in (auto, world, elev):
        np.testing.assert_allclose(np.array(r["extrinsics"]) @ cam_pose, r["grasps"][0]["pose_matrix"], atol=2e-4)
    # The sample was rendered at 60° elevation with no roll: the fitted table agrees with that
    # and with the simulator's pose (table x, y = world -x, -y; table z = world z).
    t_auto, t_elev, t_world = (np.array(r["extrinsics"]) for r in (auto, elev, world))
    np.testing.assert_allclose(t_auto[:3, :3], t_elev[:3, :3], atol=2e-3)
    np.testing.assert_allclose(np.diag([-1, -1, 1]) @ t_world[:3, :3], t_auto[:3, :3], atol=2e-3)
    assert abs(t_auto[2, 3] - t_world[2, 3]) < 5e-3  # camera height above the ground
    assert "table plane fit" in elev["extrinsics_source"]


def test_predict6d_rss_keras_weights(capsys, tmp_path, shared_weights):
    r = _ok(capsys, ["predict6d", gg.samples.path("oblique_300"), "--intrinsics", gg.samples.path("oblique_300.json"),
                     "--weights", shared_weights / "ggcnn_rss_epoch29.hdf5", "--camera-elevation", "60",
                     "--camera-height", "0.7", "--view", "top", "--out", tmp_path / "rss.png"])
    assert r["view"] == "top" and r["arch"] and r["extrinsics"][2][3] == pytest.approx(0.7)
    assert r["status"] == "ok" or r["grasps"] == []


def test_predict6d_bad_inputs(capsys, tmp_path):
    base = ["predict6d", OBLIQUE, "--intrinsics", OBLIQUE_K]
    out = ["--out", tmp_path / "o.png"]
    _fails(capsys, ["predict6d", OBLIQUE, *out], "needs the camera intrinsics")
    _fails(capsys, [*base, "--camera-height", "0.5", *out], "--camera-elevation")
    _fails(capsys, [*base, "--camera-elevation", "120", *out], "(0, 90]")
    _fails(capsys, [*base, "--out", tmp_path / "missing" / "o.png"], "does not exist", "mkdir -p")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    _fails(capsys, [*base, "--extrinsics", bad, *out], "not orthonormal")
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"x")
    _fails(capsys, [*base, "--weights", weights, *out], "unknown weights format")
    picture = tmp_path / "rgb.png"
    iio.imwrite(picture, np.zeros((480, 640), np.uint8))
    _fails(capsys, ["predict6d", picture, "--intrinsics", OBLIQUE_K, *out], "8-bit")
    small = tmp_path / "small.npy"
    np.save(small, np.full((240, 320), 0.7, np.float32))
    _fails(capsys, ["predict6d", small, "--intrinsics", OBLIQUE_K, *out], "320x240")
    empty = tmp_path / "empty.npy"
    np.save(empty, np.zeros((480, 640), np.float32))
    _fails(capsys, ["predict6d", empty, "--intrinsics", OBLIQUE_K, *out], "no valid depth pixel")


def test_elevation_frame_is_the_simulators_camera_pose():
    from gg.predict6d import elevation_extrinsics

    sim_camera = pytest.importorskip("gg.sim.camera")
    for e in (30.0, 60.0, 90.0):
        cam = sim_camera.Camera(elevation_deg=e, distance_m=0.8)
        sim = np.asarray(sim_camera.camera_pose(cam, np.zeros(3)), np.float64)  # aims at the world origin
        ours = elevation_extrinsics(e, 0.8 * np.sin(np.radians(e)))
        np.testing.assert_allclose(np.diag([-1, -1, 1, 1]) @ sim, ours, atol=1e-6)


# ----------------------------------------------------------------------------- convert

def _pinhole_points(depth_m, step, fx=600.0, fy=600.0):
    """Points (mm, camera frame) and pixel indices of every `step`-th pixel of a 480×640 frame."""
    h, w = depth_m.shape
    rows, cols = np.mgrid[0:h:step, 0:w:step]
    z = depth_m[rows, cols]
    x = (cols - (w - 1) / 2) * z / fx
    y = (rows - (h - 1) / 2) * z / fy
    return np.stack([x, y, z], -1).reshape(-1, 3) * 1000.0, (rows * w + cols).ravel()


def _write_cornell(folder: Path, n: int = 3) -> None:
    """n Cornell-format images: PCD v0.7 ASCII clouds (every 4th pixel: the rest are holes),
    GG-CNN-style float range TIFFs (LZW), cpos rectangles (one with a NaN, skipped by the reader)."""
    sub = folder / "01"
    sub.mkdir(parents=True)
    for i in range(n):
        depth = np.full((480, 640), 0.7, np.float64)
        depth[200:260, 300 + 10 * i:360 + 10 * i] = 0.65
        xyz, index = _pinhole_points(depth, 4)
        lines = [f"{x:.3f} {y:.3f} {z:.3f} 4.2108e+06 {j}" for (x, y, z), j in zip(xyz, index)]
        header = ("# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\n"
                  f"TYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH {len(lines)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
                  f"POINTS {len(lines)}\nDATA ascii\n")
        (sub / f"pcd010{i}.txt").write_text(header + "\n".join(lines) + "\n")
        tifffile.imwrite(sub / f"pcd010{i}d.tiff", depth.astype(np.float32), compression="lzw")
        rects = [[(330, 200), (390, 200), (390, 260), (330, 260)]] * (i + 1) + [[(1, 1), (np.nan, 2), (3, 3), (4, 4)]]
        (sub / f"pcd010{i}cpos.txt").write_text("".join(f"{x} {y}\n" for r in rects for x, y in r))


def _write_jacquard(folder: Path) -> None:
    """Three Jacquard-format images in two object folders: 1024×1024 float32 LZW depth TIFFs
    (as the real files) and grasp files with 2, 5 and 9 rectangles."""
    for i, (obj, count) in enumerate((("1a2b", 2), ("1a2b", 5), ("3c4d", 9))):
        d = folder / obj
        d.mkdir(parents=True, exist_ok=True)
        depth = np.full((1024, 1024), 1.5, np.float32)
        depth[400:600, 450 + 20 * i:600 + 20 * i] = 1.4
        tifffile.imwrite(d / f"{i}_{obj}_perfect_depth.tiff", depth, compression="lzw", predictor=True)
        lines = [f"{512 + j:.1f};{500 - j:.1f};{10.0 * j - 40:.2f};{40 + j:.1f};{20.0:.1f}\n" for j in range(count)]
        (d / f"{i}_{obj}_grasps.txt").write_text("".join(lines))


class _Tty(io.StringIO):
    """A stderr that says it is a terminal, so that gg.progress.make_bar draws into it."""

    def isatty(self):
        return True


def test_convert_cornell_and_jacquard(capsys, monkeypatch, tmp_path):
    pytest.importorskip("imagecodecs")
    from gg.data import read_dataset

    _write_cornell(tmp_path / "cornell")
    rc, out, err = _run(capsys, ["convert", "cornell", tmp_path / "cornell", tmp_path / "c.h5"])
    assert rc == 0 and "convert cornell" not in err, err  # stderr is not a terminal: no bar
    a = json.loads(out)
    ds = read_dataset(tmp_path / "c.h5")
    assert a["images"] == 3 and ds.depth.shape == (3, 300, 300) and a["max_rects"] == 3
    assert np.isfinite(ds.depth).all() and abs(float(np.median(ds.depth)) - 0.7) < 1e-3  # z-depth, holes filled
    assert ds.rect_valid.sum() == 1 + 2 + 3
    b = _ok(capsys, ["convert", "cornell", tmp_path / "cornell", tmp_path / "t.h5", "--source", "tiff", "--size",
                     "240", "--no-progress"])
    assert b["shape"] == [240, 240]

    _write_jacquard(tmp_path / "jacquard")
    monkeypatch.setattr(sys, "stderr", tty := _Tty())
    rc, out, err = _run(capsys, ["convert", "jacquard", tmp_path / "jacquard", tmp_path / "j.h5"])
    monkeypatch.undo()
    assert rc == 0, err
    assert "convert jacquard" in tty.getvalue() and "3/3" in tty.getvalue()  # the bar, on a terminal's stderr
    j = json.loads(out)
    ds = read_dataset(tmp_path / "j.h5")
    assert j["images"] == 3 and ds.depth.shape == (3, 300, 300) and ds.rects.shape[1] == 9
    assert list(ds.object_names) == ["1a2b", "1a2b", "3c4d"]
    _fails(capsys, ["convert", "jacquard", tmp_path / "jacquard", tmp_path / "j.h5"], "already exists")
    _fails(capsys, ["convert", "jacquard", tmp_path / "nope", tmp_path / "k.h5"], "not found")
    _fails(capsys, ["convert", "jacquard", tmp_path / "jacquard", tmp_path / "no" / "k.h5"], "does not exist")
    _fails(capsys, ["convert", "jacquard", tmp_path / "jacquard", tmp_path / "k.npz"], ".h5")
    _fails(capsys, ["convert", "cornell", tmp_path / "jacquard", tmp_path / "k.h5"], "no pcd*cpos.txt")


def test_jacquard_grasps_in_numpy_match_rect_to_corners(tmp_path):
    from gg.data.jacquard import read_jacquard_grasps
    from gg.data.rect import Rect, rect_to_corners

    p = tmp_path / "g.txt"
    p.write_text("512.5;400.25;-33.7;41.0;20.5\n100;90;95;10;5\n\n7;8;0;30;12\n")
    got = read_jacquard_grasps(p)
    x, y, t, w, h = np.array([[512.5, 400.25, -33.7, 41.0, 20.5], [100, 90, 95, 10, 5], [7, 8, 0, 30, 12]],
                             np.float32).T
    want = np.asarray(rect_to_corners(Rect(np.stack([y, x], -1), -np.deg2rad(t), w, h)))
    assert got.dtype == np.float32 and got.shape == (3, 4, 2)
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_lzw_tiff_without_imagecodecs_says_how_to_install_it(tmp_path):
    pytest.importorskip("imagecodecs")
    depth = np.full((60, 72), 0.6, np.float32)
    tifffile.imwrite(tmp_path / "d.tiff", depth, compression="lzw")
    code = ("import sys; sys.modules['imagecodecs'] = None\n"
            "from gg import cli\n"
            f"sys.exit(cli.main(['predict', {str(tmp_path / 'd.tiff')!r}, '--out', {str(tmp_path / 'o.png')!r}]))")
    r = _python(code)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "pip install imagecodecs" in lines[0] and "reinstalling gg" in lines[0], lines[0]
    from gg.data.cornell import read_depth_tiff  # with imagecodecs the same file reads

    np.testing.assert_array_equal(read_depth_tiff(tmp_path / "d.tiff"), depth)


# ----------------------------------------------------------------------------- export onnx

def test_export_onnx_parity_dynamic_batch_and_postprocessing(capsys, tmp_path):
    pytest.importorskip("jax2onnx")
    pytest.importorskip("onnxruntime")
    from gg.export import postprocess_outputs, run_onnx
    from gg.nets import load_pretrained
    from gg.nets.postprocess import predict_grasp, preprocess_depth

    r = _ok(capsys, ["export", "onnx", "--weights", "ggcnn", "--out", tmp_path / "g.onnx"])
    assert r["parity_max_abs"] <= 1e-4 and r["parity_batch"] == 2 and r["input"]["shape"] == ["B", 300, 300, 1]
    # Batch 3 through the dynamic batch, then gg's post-processing: the grasps of predict_grasp.
    depth = np.stack([iio.imread(gg.samples.path(n)).astype(np.float32) / 1000 for n in ("nadir_300_a",
                                                                                         "nadir_300_b")] * 2)[:3]
    x = np.stack([np.asarray(preprocess_depth(d).net_input) for d in depth])[..., None]
    g = postprocess_outputs(run_onnx(tmp_path / "g.onnx", x), k=2)
    arch, params = load_pretrained("ggcnn")
    ref = predict_grasp(arch, params, depth, k=2)
    np.testing.assert_array_equal(np.asarray(g.row), np.asarray(ref.row))
    np.testing.assert_array_equal(np.asarray(g.col), np.asarray(ref.col))
    np.testing.assert_allclose(np.asarray(g.quality), np.asarray(ref.quality), atol=1e-4)
    _fails(capsys, ["export", "onnx", "--out", tmp_path / "no" / "g.onnx"], "does not exist")
    _fails(capsys, ["export", "onnx", "--out", tmp_path / "g.pt"], ".onnx")
    _fails(capsys, ["export", "onnx", "--size", "300", "310", "--out", tmp_path / "h.onnx"], "multiples of 12")


def test_export_without_the_extra_names_it(tmp_path):
    code = ("import sys; sys.modules['jax2onnx'] = None\nfrom gg import cli\n"
            f"sys.exit(cli.main(['export', 'onnx', '--out', {str(tmp_path / 'm.onnx')!r}]))")
    r = _python(code)
    assert r.returncode == 2 and "gg[onnx]" in r.stderr and "Traceback" not in r.stderr, r.stderr


# ----------------------------------------------------------------------------- light install

BLOCK_SIM = """
import importlib.abc, sys
BLOCKED = ("mujoco", "trimesh", "pybullet", "pybullet_data", "coacd", "warp", "jax2onnx")
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked (not installed in a base install)")
sys.meta_path.insert(0, Block())
"""


def test_import_gg_and_predict_need_no_sim_extras(tmp_path):
    # A base install has no simulator or jax2onnx: gg predict must not touch gg.sim;
    # gg.ortho / gg.predict6d must import (gg.ortho.grasp takes its default jaw sizes from gg.geometry).
    sample, k = gg.samples.path("nadir_300_b"), gg.samples.path("nadir_300_b.json")
    code = BLOCK_SIM + f"""
import gg, gg.nets, gg.data, gg.export, gg.samples, gg.nets.checkpoint, gg.nets.train
from gg import cli
rc = cli.main(['predict', {str(sample)!r}, '--intrinsics', {str(k)!r}, '--out', {str(tmp_path / 'o.png')!r}])
print('RESULT', rc, sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED or m.startswith('gg.sim')))
import gg.ortho, gg.predict6d
print('ORTHO', sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED))
"""
    r = _python(code)
    lines = [l for l in r.stdout.splitlines() if l.startswith(("RESULT", "ORTHO"))]
    assert lines == ["RESULT 0 []", "ORTHO []"], (r.stdout[-2000:], r.stderr[-2000:])


def test_broken_pipe_and_missing_folder_on_new_commands(tmp_path):
    read, write = os.pipe()
    os.close(read)
    try:
        r = subprocess.run([sys.executable, "-m", "gg.cli", "samples"], stdout=write, stderr=subprocess.PIPE,
                           text=True, env=ENV, timeout=300)
    finally:
        os.close(write)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "broken pipe" in lines[0], r.stderr
    (tmp_path / "f").write_text("")
    r = subprocess.run([sys.executable, "-m", "gg.cli", "samples", "--copy", tmp_path / "f" / "x"],
                       capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 2 and r.stderr.startswith("gg: error: cannot copy") and "Traceback" not in r.stderr
