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
from gg.checkpoint import load_checkpoint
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
    g, pose = r["grasps"][0], r["poses"][0]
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
    (tmp_path / "junk.png").write_bytes(b"not a png")
    (tmp_path / "junk.msgpack").write_bytes(b"\x93garbage")
    _bad(capsys, ["predict", tmp_path / "missing.npy", *w, *o], "not found")
    _bad(capsys, ["predict", tmp_path / "nan.npy", *w, *o], "no valid depth pixel")
    _bad(capsys, ["predict", tmp_path / "rgb.npy", *w, *o], "single channel")
    _bad(capsys, ["predict", tmp_path / "junk.png", *w, *o], "cannot read depth image")
    _bad(capsys, ["predict", images / "depth_mm.png", *w, *o], "looks like millimetres, pass --units mm")
    _bad(capsys, ["predict", images / "depth.npy", "--weights", tmp_path / "none.hdf5", *o], "not found")
    _bad(capsys, ["predict", images / "depth.npy", "--weights", tmp_path / "junk.msgpack", *o], "gg checkpoint")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--arch", "narrow", *o], "do not match")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--arch", "nope", *o], "unknown architecture")
    _bad(capsys, ["predict", images / "depth.npy", *w, "--fx", 400, *o], "all four intrinsics")
    _bad(capsys, ["predict", tmp_path / "odd.npy", *w, *o], "301x300")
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
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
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
