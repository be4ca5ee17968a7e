"""The `gg` command line, in-process through `main([...])` and once as a subprocess."""

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

from gg import cli
from gg.nets.checkpoint import load_checkpoint
from gg.types import GGError
from helpers import box_images

REPO = Path(__file__).resolve().parents[1]
KERAS = "ggcnn_rss_epoch29.hdf5"


@pytest.fixture(scope="module")
def keras_weights(shared_weights):
    return shared_weights / KERAS


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """A 0.60 m table with a 60×30 px box 5 cm high and a small hole, as .npy and float TIFF (m) and
    16-bit PNG (mm)."""
    d = tmp_path_factory.mktemp("img")
    depth = np.full((300, 300), 0.6, np.float32)
    depth[120:180, 135:165] = 0.55
    depth[10:14, 10:20] = np.nan
    np.save(d / "depth.npy", depth)
    iio.imwrite(d / "depth_mm.png", np.nan_to_num(depth * 1000).round().astype(np.uint16))
    tifffile.imwrite(d / "depth.tiff", depth)
    return d


def _run(capsys, argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _predict(capsys, args):
    rc, out, err = _run(capsys, ["predict", *args])
    assert rc == 0, err
    return json.loads(out)


def test_predict_npy_and_png_mm(capsys, tmp_path, images, keras_weights):
    a = _predict(capsys, [images / "depth.npy", "--weights", keras_weights, "--k", "3", "--out", tmp_path / "a.png"])
    b = _predict(capsys, [images / "depth_mm.png", "--units", "mm", "--weights", keras_weights, "--k", "3",
                          "--out", tmp_path / "b.png"])
    c = _predict(capsys, [images / "depth_mm.png", "--scale", "0.001", "--weights", keras_weights, "--k", "3",
                          "--out", tmp_path / "c.png"])
    t = _predict(capsys, [images / "depth.tiff", "--weights", keras_weights, "--k", "3", "--out", tmp_path / "t.png"])
    assert a["arch"] == "ggcnn" and a["shape"] == [300, 300]
    assert 1 <= len(a["grasps"]) <= 3
    best = a["grasps"][0]
    # The best grasp sits on the box (rows 120-179, cols 135-164) and closes across its short
    # side, i.e. along the column axis: angle near 0 (mod π).
    assert 120 <= best["row"] < 180 and 135 <= best["col"] < 165, best
    assert abs(best["angle_rad"]) < 0.35, best
    # The same scene in millimetres gives the same grasps.
    for other in (b, c, t):
        assert [(g["row"], g["col"]) for g in other["grasps"]] == [(g["row"], g["col"]) for g in a["grasps"]]
        np.testing.assert_allclose([g["quality"] for g in other["grasps"]], [g["quality"] for g in a["grasps"]],
                                   atol=1e-4)
    pic = iio.imread(tmp_path / "a.png")
    assert pic.ndim == 3 and pic.shape[0] > 200 and pic.shape[1] > 400
    assert pic[..., :3].std() > 10  # not a blank picture


def test_predict_with_intrinsics_gives_metric_pose(capsys, tmp_path, images, keras_weights):
    r = _predict(capsys, [images / "depth.npy", "--weights", keras_weights, "--fx", 400, "--fy", 400,
                          "--cx", 149.5, "--cy", 149.5, "--out", tmp_path / "p.png"])
    g = pose = r["grasps"][0]
    assert r["frame"] == g["frame"] == "camera_optical"
    # z of the position is the depth at the grasp pixel (on the box: 0.55 m); x = (col - cx) z / fx.
    assert pose["position"][2] == pytest.approx(0.55, abs=1e-6)
    assert pose["position"][0] == pytest.approx((g["col"] - 149.5) * 0.55 / 400, abs=1e-6)
    # opening = width_px · z / f for square pixels.
    assert pose["opening_m"] == pytest.approx(g["width_px"] * 0.55 / 400, rel=1e-4)
    assert np.linalg.norm(pose["approach"]) == pytest.approx(1.0, abs=1e-5)


def test_import_keras_then_predict_with_checkpoint(capsys, tmp_path, images, keras_weights):
    rc, out, err = _run(capsys, ["import-keras", keras_weights, "--out", tmp_path / "ggcnn.msgpack"])
    assert rc == 0, err
    info = json.loads(out)
    assert info["params"] == 62_420 and info["bytes"] < 262_144  # params only: small
    ck = load_checkpoint(tmp_path / "ggcnn.msgpack")
    assert ck.arch.name == "ggcnn" and ck.opt_state is None and len(ck.meta["source_sha256"]) == 64
    a = _predict(capsys, [images / "depth.npy", "--weights", keras_weights, "--out", tmp_path / "a.png"])
    b = _predict(capsys, [images / "depth.npy", "--weights", tmp_path / "ggcnn.msgpack", "--arch", "ggcnn",
                          "--out", tmp_path / "b.png"])
    assert a["grasps"] == b["grasps"]


def _bad(capsys, argv, match):
    rc, out, err = _run(capsys, argv)
    assert rc == 2, (rc, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gg: error:"), err
    assert match in lines[0], lines[0]
    assert "Traceback" not in err


def test_bad_inputs_one_line_errors(capsys, tmp_path, images, keras_weights):
    o = ["--out", tmp_path / "x.png"]
    w = ["--weights", keras_weights]
    np.save(tmp_path / "nan.npy", np.full((300, 300), np.nan, np.float32))
    np.save(tmp_path / "rgb.npy", np.zeros((300, 300, 3), np.float32))
    np.save(tmp_path / "odd.npy", np.full((301, 300), 0.6, np.float32))
    np.save(tmp_path / "mm_float.npy", np.full((300, 300), 600.0, np.float32))
    (tmp_path / "junk.png").write_bytes(b"not a png")
    (tmp_path / "junk.msgpack").write_bytes(b"\x93garbage")
    _bad(capsys, ["predict", tmp_path / "missing.npy", *w, *o], "not found")
    _bad(capsys, ["predict", tmp_path / "nan.npy", *w, *o], "no valid depth pixel")
    _bad(capsys, ["predict", tmp_path / "rgb.npy", *w, *o], "single channel")
    _bad(capsys, ["predict", tmp_path / "junk.png", *w, *o], "cannot read depth image")
    _bad(capsys, ["predict", tmp_path / "mm_float.npy", *w, *o], "looks like millimetres, pass --units mm")
    _bad(capsys, ["predict", images / "depth_mm.png", "--units", "m", *w, *o], "looks like millimetres")
    _bad(capsys, ["predict", images / "depth.npy", "--weights", tmp_path / "none.hdf5", *o], "not found")
    _bad(capsys, ["predict", images / "depth.npy", "--weights", tmp_path / "junk.msgpack", *o], "gg checkpoint")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--arch", "narrow", *o], "do not match")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--arch", "nope", *o], "unknown architecture")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--fx", 400, *o], "all four intrinsics")
    _bad(capsys, ["predict", tmp_path / "odd.npy", *w, "--crop", 400, *o], "does not fit")
    _bad(capsys, ["import-keras", tmp_path / "junk.png", "--out", tmp_path / "k.msgpack"], "")
    _bad(capsys, ["train", "--data", tmp_path / "none.h5", "--epochs", 1, "--out", tmp_path / "run"], "not found")
    # argparse's own errors keep its usage text but also exit with 2.
    assert cli.main(["predict"]) == 2
    capsys.readouterr()


def test_crop_reports_full_image_pixels(capsys, tmp_path, keras_weights):
    depth = np.full((320, 340), 0.6, np.float32)
    depth[130:190, 155:185] = 0.55  # the box of the 300×300 test image, shifted by (10, 20)
    np.save(tmp_path / "big.npy", depth)
    r = _predict(capsys, [tmp_path / "big.npy", "--weights", keras_weights, "--crop", 300, "--out", tmp_path / "c.png"])
    assert r["crop"] == [10, 20, 300, 300]
    g = r["grasps"][0]
    assert 130 <= g["row"] < 190 and 155 <= g["col"] < 185, g


def test_exr_depth_round_trip_and_bad_exr(tmp_path):
    import OpenEXR
    depth = np.full((30, 40), 0.6, np.float32)
    depth[10:20, 15:25] = 0.55
    path = tmp_path / "d.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Z": depth}) as f:
        f.write(str(path))
    np.testing.assert_array_equal(cli.read_depth(path), depth)
    # Several channels and none of them named like depth: a message naming the channels.
    many = tmp_path / "rgb.exr"
    with OpenEXR.File(header, {"G": depth, "B": depth}) as f:
        f.write(str(many))
    with pytest.raises(GGError, match="expected one depth channel"):
        cli.read_depth(many)
    # Not an EXR at all behind the magic number: a one-line error naming the file.
    broken = tmp_path / "broken.exr"
    broken.write_bytes(b"\x76\x2f\x31\x01\x02\x00\x00\x00" + b"\x00" * 64)
    with pytest.raises(GGError, match="cannot read depth image"):
        cli.read_depth(broken)


def test_train_command_runs_and_resumes(capsys, tmp_path):
    from gg.data.h5 import write_dataset

    data = write_dataset(tmp_path / "d.h5", *box_images(np.random.default_rng(2), 13), meta={"source": "test"})
    args = ["train", "--data", data, "--arch", "shallow", "--out", tmp_path / "run"]
    rc, out, err = _run(capsys, [*args, "--epochs", 1])
    assert rc == 0, err
    lines = [json.loads(l) for l in out.splitlines()]
    assert lines[0]["epoch"] == 1 and "val/iou" in lines[0] and lines[-1]["epoch"] == 1
    rc, out, err = _run(capsys, [*args, "--epochs", 2])  # resumes: only epoch 2 runs
    assert rc == 0, err
    lines = [json.loads(l) for l in out.splitlines()]
    assert [l["epoch"] for l in lines] == [2, 2]
    ck = load_checkpoint(tmp_path / "run" / "last.msgpack")
    assert ck.meta["epoch"] == 2 and ck.arch.name == "shallow" and ck.opt_state is not None


def test_subprocess_predict_and_error(tmp_path, images, keras_weights):
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    ok = subprocess.run([sys.executable, "-m", "gg.cli", "predict", str(images / "depth.npy"), "--weights",
                         str(keras_weights), "--out", str(tmp_path / "s.png")],
                        capture_output=True, text=True, env=env, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["grasps"] and (tmp_path / "s.png").stat().st_size > 1000
    bad = subprocess.run([sys.executable, "-m", "gg.cli", "predict", str(tmp_path / "nope.tiff"), "--weights",
                          str(keras_weights), "--out", str(tmp_path / "t.png")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2
    assert bad.stderr.strip().startswith("gg: error:") and len(bad.stderr.strip().splitlines()) == 1
    assert "Traceback" not in bad.stderr and "nope.tiff" in bad.stderr


def test_predict_defaults_to_the_packaged_weights(capsys, tmp_path, images):
    r = _predict(capsys, [images / "depth.npy", "--out", tmp_path / "d.png"])
    assert r["arch"] == "ggcnn_plus" and r["grasps"], r


# ----------------------------------------------------------------------------- a RealSense-style frame

FX, FY, CX, CY = 600.0, 600.0, 319.5, 239.5
BOX_ROWS, BOX_COLS = (200, 280), (380, 420)  # a 80×40 px box 5 cm high, right of centre


def _frame_mm(h=480, w=640, rows=BOX_ROWS, cols=BOX_COLS) -> np.ndarray:
    """(h, w) uint16 millimetres: a table at 0.70 m, a box top at 0.65 m, a small hole (0)."""
    d = np.full((h, w), 700, np.uint16)
    d[rows[0]:rows[1], cols[0]:cols[1]] = 650
    d[100:104, 50:60] = 0
    return d


@pytest.fixture(scope="module")
def camera(tmp_path_factory):
    """A 640×480 uint16-mm PNG frame, its intrinsics as RealSense JSON and as ROS camera_info
    YAML (as `rostopic echo` writes it), and a camera-to-world transform 0.70 m above the table."""
    d = tmp_path_factory.mktemp("camera")
    iio.imwrite(d / "frame.png", _frame_mm())
    (d / "cam.json").write_text(json.dumps({"fx": FX, "fy": FY, "ppx": CX, "ppy": CY, "width": 640, "height": 480,
                                            "model": "brown_conrady", "coeffs": [0, 0, 0, 0, 0]}))
    (d / "camera_info.yaml").write_text(
        "header:\n  seq: 7\n  frame_id: camera_depth_optical_frame\nheight: 480\nwidth: 640\n"
        "distortion_model: plumb_bob\nD: [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        f"K: [{FX}, 0.0, {CX}, 0.0, {FY}, {CY}, 0.0, 0.0, 1.0]\n"
        "R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n---\n")
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down
    t[:3, 3] = [0.1, 0.2, 0.7]
    (d / "ext.json").write_text(json.dumps({"camera_to_world": t.tolist()}))
    return d


def _strict_json(text: str) -> dict:
    def no_constant(name):
        raise AssertionError(f"invalid JSON constant {name}")
    return json.loads(text, parse_constant=no_constant)


def _predict_strict(capsys, args) -> dict:
    rc, out, err = _run(capsys, ["predict", *args])
    assert rc == 0, err
    return _strict_json(out)


def _on_box(g, rows=BOX_ROWS, cols=BOX_COLS) -> bool:
    return rows[0] <= g["row"] < rows[1] and cols[0] <= g["col"] < cols[1]


def _check_standard_pose(g, approach_tol=1e-5):
    m = np.asarray(g["pose_matrix"])
    assert m.shape == (4, 4)
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])
    r = m[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-5)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(m[:3, 3], g["position"], atol=1e-7)
    np.testing.assert_allclose(r[:, 0], g["closing"], atol=approach_tol)
    np.testing.assert_allclose(r[:, 2], g["approach"], atol=approach_tol)
    from scipy.spatial.transform import Rotation
    q, ref = np.asarray(g["quaternion_xyzw"]), Rotation.from_matrix(r).as_quat()
    np.testing.assert_allclose(q * np.sign(q @ ref), ref, atol=1e-5)
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-6)


def test_predict_native_frame_with_intrinsics_json(capsys, tmp_path, camera):
    # 640×480 is no multiple of 12: the frame is edge-padded to 480×648 and the grasp reported
    # in the frame's own pixels; uint16 is read as millimetres without --units.
    r = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "cam.json", "--k", "3",
                                 "--scale-reference", "0", "--out", tmp_path / "o.png"])
    assert r["schema"] == "gg.predict/1" and r["shape"] == [480, 640] and r["depth_scale_m"] == 0.001
    assert r["crop"] == [0, 0, 480, 640] and r["pad"] == [0, 0, 4, 4] and r["net_input_shape"] == [480, 648]
    assert r["frame"] == "camera_optical" and r["extrinsics"] is None
    assert r["intrinsics"] == {"fx": FX, "fy": FY, "cx": CX, "cy": CY, "width": 640, "height": 480,
                               "source": str(camera / "cam.json")}
    best = r["grasps"][0]
    assert _on_box(best), best
    assert all(0 <= g["row"] < 480 and 0 <= g["col"] < 640 for g in r["grasps"])
    assert best["frame"] == "camera_optical"
    # Position: the box top back-projected with the file's intrinsics.
    z = best["position"][2]
    assert z == pytest.approx(0.65, abs=1e-5)
    np.testing.assert_allclose(best["position"][:2], [(best["col"] - CX) * z / FX, (best["row"] - CY) * z / FY],
                               atol=1e-6)
    assert best["opening_m"] == pytest.approx(best["width_px"] * z / FX, rel=1e-4)
    _check_standard_pose(best)
    assert (tmp_path / "o.png").stat().st_size > 1000


def test_predict_ros_camera_info_and_flags_agree(capsys, tmp_path, camera):
    a = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "cam.json",
                                 "--out", tmp_path / "a.png"])
    b = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "camera_info.yaml",
                                 "--out", tmp_path / "b.png"])
    c = _predict_strict(capsys, [camera / "frame.png", "--fx", FX, "--fy", FY, "--cx", CX, "--cy", CY,
                                 "--out", tmp_path / "c.png"])
    assert a["grasps"] == b["grasps"] == c["grasps"]
    assert b["intrinsics"]["width"] == 640 and c["intrinsics"]["width"] is None


def test_predict_with_extrinsics_gives_world_poses(capsys, tmp_path, camera):
    cam = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "cam.json",
                                   "--out", tmp_path / "a.png"])
    world = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "cam.json",
                                     "--extrinsics", camera / "ext.json", "--out", tmp_path / "b.png"])
    t = np.asarray(json.loads((camera / "ext.json").read_text())["camera_to_world"])
    assert world["frame"] == "world" and world["grasps"][0]["frame"] == "world"
    np.testing.assert_allclose(world["extrinsics"], t, atol=1e-12)
    g_cam, g_world = cam["grasps"][0], world["grasps"][0]
    assert (g_cam["row"], g_cam["col"]) == (g_world["row"], g_world["col"])
    np.testing.assert_allclose(g_world["pose_matrix"], t @ np.asarray(g_cam["pose_matrix"]), atol=1e-5)
    assert g_world["position"][2] == pytest.approx(0.05, abs=1e-5)  # the box top, 5 cm above the table
    assert g_world["opening_m"] == pytest.approx(g_cam["opening_m"])
    _check_standard_pose(g_world)


def test_predict_any_size_and_crop(capsys, tmp_path, camera):
    # An odd float-metre frame (301×307 -> padded to 312×312) and the 300×300 centre crop of the
    # 640×480 frame: grasps on the box, in the full frame's pixels.
    depth = _frame_mm(301, 307, rows=(120, 190), cols=(140, 175)).astype(np.float32) / 1000
    np.save(tmp_path / "odd.npy", depth)
    r = _predict_strict(capsys, [tmp_path / "odd.npy", "--scale-reference", 0, "--out", tmp_path / "odd.png"])
    assert r["shape"] == [301, 307] and r["net_input_shape"] == [312, 312] and r["pad"] == [5, 6, 2, 3]
    assert r["depth_scale_m"] == 1.0 and r["frame"] is None and "pose_matrix" not in r["grasps"][0]
    assert _on_box(r["grasps"][0], (120, 190), (140, 175)), r["grasps"][0]
    c = _predict_strict(capsys, [camera / "frame.png", "--crop", 300, "--intrinsics", camera / "cam.json",
                                 "--scale-reference", 0, "--out", tmp_path / "crop.png"])
    assert c["crop"] == [90, 170, 300, 300] and c["pad"] == [0, 0, 0, 0]
    assert _on_box(c["grasps"][0]), c["grasps"][0]
    # The pose uses the full frame's intrinsics at full-frame pixels.
    g = c["grasps"][0]
    assert g["position"][0] == pytest.approx((g["col"] - CX) * 0.65 / FX, abs=1e-6)


def test_predict_scale_reference_resamples_and_maps_back(capsys, tmp_path, camera):
    # The frame seen as from 1 m: resampled by 0.70 / 1 (median depth: the table), grasps still on the
    # box in the frame's pixels; scale 1 (distance = reference) is the frame as it is.
    args = [camera / "frame.png", "--intrinsics", camera / "cam.json", "--no-tta", "--threshold", 0.2]
    r = _predict_strict(capsys, [*args, "--scale-reference", 1.0, "--out", tmp_path / "s.png"])
    inf = r["inference"]
    assert inf["camera_distance_m"] == pytest.approx(0.70) and inf["scale"] == pytest.approx(0.70)
    assert r["net_input_shape"] == [336, 456]  # 480×640 · 0.7 = 336×448, padded to multiples of 12
    assert _on_box(r["grasps"][0]), r["grasps"][0]
    same = _predict_strict(capsys, [*args, "--scale-reference", 0.7, "--camera-distance", 0.7,
                                    "--out", tmp_path / "t.png"])
    plain = _predict_strict(capsys, [*args, "--scale-reference", 0, "--out", tmp_path / "u.png"])
    assert same["inference"]["scale"] == 1.0 and plain["inference"]["scale"] is None
    assert same["grasps"] == plain["grasps"]
    tta = _predict_strict(capsys, [*args[:3], "--tta", "--scale-reference", 0, "--out", tmp_path / "v.png"])
    assert tta["inference"]["tta"] is True and _on_box(tta["grasps"][0]) and tta["grasps"] != plain["grasps"]
    rc = cli.main(["predict", str(camera / "frame.png"), "--scale-reference", "-1", "--out", str(tmp_path / "w.png")])
    assert rc == 2 and "--scale-reference must be 0 (off) or a distance" in capsys.readouterr().err


def test_predict_hole_at_the_grasp_pixel_gets_a_finite_pose(capsys, tmp_path, camera):
    first = _predict_strict(capsys, [camera / "frame.png", "--intrinsics", camera / "cam.json",
                                     "--out", tmp_path / "a.png"])["grasps"][0]
    frame = _frame_mm()
    frame[first["row"] - 3:first["row"] + 4, first["col"] - 3:first["col"] + 4] = 0  # a 7×7 hole there
    iio.imwrite(tmp_path / "holey.png", frame)
    r = _predict_strict(capsys, [tmp_path / "holey.png", "--intrinsics", camera / "cam.json", "--k", 3,
                                 "--out", tmp_path / "b.png"])
    for g in r["grasps"]:
        assert all(np.isfinite(g["position"])) and np.isfinite(g["opening_m"]), g
    # Holes are filled from the box top around them, so any grasp in (or next to) the hole has
    # the box's depth.
    near = [g for g in r["grasps"] if abs(g["row"] - first["row"]) <= 4 and abs(g["col"] - first["col"]) <= 4]
    for g in near:
        assert g["position"][2] == pytest.approx(0.65, abs=2e-3), g


def test_predict_camera_bad_inputs(capsys, tmp_path, camera):
    o = ["--out", tmp_path / "x.png"]
    f = camera / "frame.png"
    i = ["--intrinsics", camera / "cam.json"]

    def write(name, content):
        (tmp_path / name).write_text(content if isinstance(content, str) else json.dumps(content))
        return tmp_path / name

    iio.imwrite(tmp_path / "gray8.png", (np.arange(480 * 640) % 251).astype(np.uint8).reshape(480, 640))
    iio.imwrite(tmp_path / "rgb8.png", np.zeros((480, 640, 3), np.uint8))
    _bad(capsys, ["predict", tmp_path / "gray8.png", *o], "8-bit image")
    _bad(capsys, ["predict", tmp_path / "rgb8.png", *o], "8-bit image")
    _bad(capsys, ["predict", f, *o[:1], tmp_path / "missing" / "x.png"], "does not exist; create it first")
    _bad(capsys, ["predict", f, "--out", tmp_path], "is a folder")
    _bad(capsys, ["predict", f, "--out", tmp_path / "x.txt"], "unknown picture type")
    _bad(capsys, ["predict", f, "--weights", write("w.pt", "x"), *o], "unknown weights format")
    # Intrinsics: each problem named, with its fix.
    k = {"fx": FX, "fy": FY, "ppx": CX, "ppy": CY}
    _bad(capsys, ["predict", f, "--intrinsics", write("hd.json", {**k, "width": 1280, "height": 720}), *o],
         "intrinsics are for a 1280x720 (width x height) frame but the depth image is 640x480")
    _bad(capsys, ["predict", f, "--intrinsics", write("f0.json", {**k, "fx": 0}), *o],
         "fx = 0.0 must be a finite number > 0")
    _bad(capsys, ["predict", f, "--intrinsics", write("fn.json", '{"fx": 600, "fy": NaN, "ppx": 1, "ppy": 1}'), *o],
         "fy = nan must be a finite number > 0")
    _bad(capsys, ["predict", f, "--intrinsics", write("cinf.json", '{"fx": 600, "fy": 600, "ppx": Infinity, "ppy": 1}'),
                  *o], "cx = inf must be finite")
    _bad(capsys, ["predict", f, "--intrinsics", write("off.json", {**k, "ppx": 700.0}), *o],
         "lies outside the 640x480")
    _bad(capsys, ["predict", f, "--intrinsics", write("miss.json", {"fx": FX, "fy": FY}), *o], "missing ppx, ppy")
    _bad(capsys, ["predict", f, "--intrinsics", write("str.json", {**k, "fx": "600"}), *o], "fx must be a number")
    _bad(capsys, ["predict", f, "--intrinsics", write("w.json", {**k, "width": -3}), *o], "width must be a positive")
    _bad(capsys, ["predict", f, "--intrinsics", write("none.json", {"foo": 1}), *o], "no intrinsics found")
    _bad(capsys, ["predict", f, "--intrinsics", write("broken.json", "{"), *o], "not valid JSON")
    _bad(capsys, ["predict", f, "--intrinsics", write("broken.yaml", "K: [1, 2\n"), *o], "not valid YAML")
    _bad(capsys, ["predict", f, "--intrinsics", write("K.yaml", "K: [600, 0, 320, 0, 600]\n"), *o], "9 numbers")
    _bad(capsys, ["predict", f, "--intrinsics", write("cam.txt", "fx 600"), *o], "unknown intrinsics file type")
    _bad(capsys, ["predict", f, "--intrinsics", tmp_path / "nope.json", *o], "intrinsics file not found")
    _bad(capsys, ["predict", f, *i, "--fx", 600, *o], "not both")
    # Extrinsics.
    t = np.eye(4)
    _bad(capsys, ["predict", f, "--extrinsics", write("e.json", t.tolist()), *o], "needs the camera intrinsics")
    scaled = t.copy()
    scaled[:3, :3] *= 1.1
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("s.json", scaled.tolist()), *o],
         "rotation is not orthonormal")
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("m.json", mirror.tolist()), *o], "reflection")
    row = t.copy()
    row[3, 0] = 1
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("r.json", row.tolist()), *o], "last row")
    mm = t.copy()
    mm[:3, 3] = [100.0, 200.0, 700.0]
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("mm.json", mm.tolist()), *o], "looks like millimetres")
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("33.json", np.eye(3).tolist()), *o], "4x4")
    _bad(capsys, ["predict", f, *i, "--extrinsics", write("k.json", {"pose": t.tolist()}), *o], "no extrinsics found")


def test_intrinsics_file_forms(tmp_path):
    # RealSense (pyrealsense2 intrinsics fields), ROS 2 camera_info (lowercase k, block lists),
    # a ROS calibration file (camera_matrix.data, image_width), and a nested "intrinsics" key.
    want = (FX, FY, CX, CY, 640, 480)
    forms = {
        "rs.json": json.dumps({"width": 640, "height": 480, "ppx": CX, "ppy": CY, "fx": FX, "fy": FY,
                               "model": 2, "coeffs": [0.0] * 5}),
        "ros2.yaml": (f"header:\n  frame_id: depth\nheight: 480\nwidth: 640\nd: []\nk:\n- {FX}\n- 0.0\n- {CX}\n"
                      f"- 0.0\n- {FY}\n- {CY}\n- 0.0\n- 0.0\n- 1.0\n"),
        "calib.yml": (f"image_width: 640\nimage_height: 480\ncamera_name: depth\ncamera_matrix:\n  rows: 3\n"
                      f"  cols: 3\n  data: [{FX}, 0, {CX}, 0, {FY}, {CY}, 0, 0, 1]\n"),
        "nested.json": json.dumps({"intrinsics": {"fx": FX, "fy": FY, "cx": CX, "cy": CY, "width": 640,
                                                  "height": 480}}),
        "k3x3.json": json.dumps({"K": [[FX, 0, CX], [0, FY, CY], [0, 0, 1]], "width": 640, "height": 480}),
    }
    for name, text in forms.items():
        (tmp_path / name).write_text(text)
        cam = cli.read_intrinsics(tmp_path / name)
        assert tuple(cam[:6]) == want, name
        cli.check_intrinsics(cam, (480, 640))
    assert cli.read_intrinsics(tmp_path / "rs.json").source == str(tmp_path / "rs.json")


def test_intrinsics_warnings(capsys, tmp_path):
    (tmp_path / "d.json").write_text(json.dumps({"fx": FX, "fy": FY, "ppx": CX, "ppy": CY,
                                                 "coeffs": [0.1, 0, 0, 0, 0]}))
    cli.read_intrinsics(tmp_path / "d.json")
    assert "distortion coefficients are ignored" in capsys.readouterr().err
    # 1280×720 intrinsics on a 640×480 frame without width/height: the principal point is still
    # inside the frame but far off its centre, which warns.
    cli.check_intrinsics(cli.CameraInfo(920.0, 920.0, 639.5, 359.5), (480, 640))
    assert "far from the centre" in capsys.readouterr().err
    cli.check_intrinsics(cli.CameraInfo(FX, FY, CX, CY), (480, 640))
    assert capsys.readouterr().err == ""


def test_stride_multiple_and_padding():
    import jax

    from gg.nets import ARCHS, apply, init
    from gg.nets.scale import stride_multiple as scale_stride_multiple

    assert {name: scale_stride_multiple(a) for name, a in ARCHS.items()} == {
        "ggcnn": 12, "ggcnn_plus": 12, "ggcnn2": 4, "narrow": 12, "shallow": 4, "big": 4}
    d = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)
    p, pad = cli.pad_to_multiple(d, 4)
    assert p.shape == (8, 8) and pad == (1, 2, 0, 1)
    np.testing.assert_array_equal(p[1:6, 0:7], d)
    np.testing.assert_array_equal(p[0, :7], d[0])  # edge replicated
    np.testing.assert_array_equal(p[:, 7], p[:, 6])
    assert cli.pad_to_multiple(d, 1)[1] == (0, 0, 0, 0)
    # Every architecture maps its padded 480×640 input onto itself.
    for arch in ARCHS.values():
        shape = cli.pad_to_multiple(np.zeros((480, 640), np.float32), scale_stride_multiple(arch))[0].shape
        params = jax.eval_shape(lambda: init(jax.random.key(0), arch))
        out = jax.eval_shape(lambda p, x: apply(arch, p, x), params, jax.ShapeDtypeStruct((1, *shape, 1), np.float32))
        assert out.quality.shape[1:] == shape, arch.name


def test_json_safe_replaces_non_finite_numbers():
    x = {"a": [1.0, float("nan"), {"b": float("inf")}], "c": (float("-inf"), 2), "d": "NaN", "e": None}
    assert cli.json_safe(x) == {"a": [1.0, None, {"b": None}], "c": [None, 2], "d": "NaN", "e": None}
    json.dumps(cli.json_safe(x), allow_nan=False)


def test_ensemble_of_checkpoints_predicts_their_mean(capsys, tmp_path, images, keras_weights):
    import jax

    from gg.nets import ensemble, get_arch, init
    from gg.nets.checkpoint import save_checkpoint

    arch = get_arch("ggcnn")
    paths = [save_checkpoint(tmp_path / f"m{i}.msgpack", arch=arch, params=init(jax.random.key(i), arch))
             for i in range(2)]
    rc, out, err = _run(capsys, ["ensemble", *paths, "--out", tmp_path / "e.msgpack"])
    assert rc == 0, err
    info = json.loads(out)
    assert info["members"] == 2 and info["params_per_member"] == 62_420
    ck = load_checkpoint(tmp_path / "e.msgpack")
    assert ensemble.members(ck.arch, ck.params) == 2 and len(ck.meta["members"][1]["sha256"]) == 64
    # two copies of the RSS weights: the mean of equal maps is the network's own
    _run(capsys, ["import-keras", keras_weights, "--out", tmp_path / "rss.msgpack"])
    _run(capsys, ["ensemble", tmp_path / "rss.msgpack", tmp_path / "rss.msgpack", "--out", tmp_path / "rr.msgpack"])
    a = _predict(capsys, [images / "depth.npy", "--weights", tmp_path / "rss.msgpack", "--k", "3",
                          "--out", tmp_path / "a.png"])
    b = _predict(capsys, [images / "depth.npy", "--weights", tmp_path / "rr.msgpack", "--arch", "ggcnn", "--k", "3",
                          "--out", tmp_path / "b.png"])
    assert a["grasps"] and [(g["row"], g["col"]) for g in a["grasps"]] == [(g["row"], g["col"]) for g in b["grasps"]]
    np.testing.assert_allclose([g["quality"] for g in b["grasps"]], [g["quality"] for g in a["grasps"]], atol=1e-5)
    plus = save_checkpoint(tmp_path / "p.msgpack", arch=get_arch("ggcnn_plus"),
                           params=init(jax.random.key(0), get_arch("ggcnn_plus")))
    _bad(capsys, ["ensemble", paths[0], plus, "--out", tmp_path / "x.msgpack"], "share one architecture")
    _bad(capsys, ["ensemble", tmp_path / "e.msgpack", paths[0], "--out", tmp_path / "x.msgpack"],
         "already an ensemble")
    _bad(capsys, ["ensemble", paths[0], "--out", tmp_path / "x.png"], "unknown checkpoint type")
    _bad(capsys, ["ensemble", tmp_path / "none.msgpack", "--out", tmp_path / "x.msgpack"], "not found")
    rc, out, err = _run(capsys, ["ensemble", *paths, "--average", "--out", tmp_path / "avg.msgpack"])
    assert rc == 0 and json.loads(out)["kind"] == "average", err
    avg = load_checkpoint(tmp_path / "avg.msgpack")
    first = [load_checkpoint(p).params for p in paths]
    assert ensemble.members(avg.arch, avg.params) == 0 and avg.meta["made_by"] == "gg ensemble --average"
    for a, b, c in zip(*(jax.tree.leaves(p) for p in (avg.params, *first))):
        np.testing.assert_allclose(a, (np.asarray(b, np.float64) + np.asarray(c)) / 2, rtol=1e-6, atol=1e-7)
