"""`gg demo` and the weights pipeline's experiments (data engine -> training -> headline), ci presets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gg import cli, demo
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.nets import pretrained
from gg.types import GGError
from helpers import load_script  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    return load_script(f"experiments/{name}.py")


@pytest.mark.slow
def test_engine_train_headline_ci_end_to_end_and_resume(tmp_path, capsys):
    data, runs, head = tmp_path / "data", tmp_path / "train", tmp_path / "head"
    assert _script("data_engine").main(["--preset", "ci", "--out", str(data)]) == 0
    tw = _script("train_weights")
    assert tw.main(["--preset", "ci", "--data", str(data), "--out", str(runs), "--ship",
                    "--weights-dir", str(tmp_path / "w")]) == 0
    summary = json.loads((runs / "summary.json").read_text())
    for name in ("ggcnn", "ggcnn_plus_net2net"):
        hist = summary["models"][name]["history"]
        assert len(hist) == 1 and 0.0 <= hist[0]["val/sim_success"] <= 1.0 and "val/iou" in hist[0]
    for name in ("ggcnn", "ggcnn_plus"):
        ck = load_checkpoint(tmp_path / "w" / f"{name}.msgpack")
        assert ck.opt_state is None and ck.meta["select"] == "val/sim_success"
    assert (runs / "fig5_1.png").stat().st_size > 5_000
    # a rerun trains nothing again
    capsys.readouterr()
    assert tw.main(["--preset", "ci", "--data", str(data), "--out", str(runs)]) == 0
    assert "train/loss" not in capsys.readouterr().out.split("ready in")[-1].split("best epoch")[0]
    # training at one object scale (images resampled by distance / 0.5 m), validated the same way;
    # a resume at another scale is refused
    scaled = ["--preset", "ci", "--data", str(data), "--out", str(tmp_path / "scaled"), "--set", "models=ggcnn"]
    assert tw.main([*scaled, "--set", "train_reference_m=0.5"]) == 0
    hist = json.loads((tmp_path / "scaled" / "summary.json").read_text())["models"]["ggcnn"]["history"]
    assert len(hist) == 1 and 0.0 <= hist[0]["val/sim_success"] <= 1.0
    capsys.readouterr()
    assert tw.main([*scaled, "--set", "train_reference_m=0.6"]) == 2
    assert "train_reference_m" in capsys.readouterr().err
    # a second set of the same objects and settings (another seed) adds its training objects' images;
    # a set made with other engine settings is refused
    data2, data3 = tmp_path / "data2", tmp_path / "data3"
    assert _script("data_engine").main(["--preset", "ci", "--set", "seed=1", "--out", str(data2)]) == 0
    both = ["--preset", "ci", "--data", str(data), "--set", "models=ggcnn", "--set", "epochs=1"]
    assert tw.main([*both, "--out", str(tmp_path / "both"), "--set", f"extra_data=[\"{data2}\"]"]) == 0
    one = json.loads((runs / "summary.json").read_text())["train_images"]
    assert json.loads((tmp_path / "both" / "summary.json").read_text())["train_images"] == 2 * one
    assert _script("data_engine").main(["--preset", "ci", "--set", "candidates=4", "--out", str(data3)]) == 0
    capsys.readouterr()
    assert tw.main([*both, "--out", str(tmp_path / "bad"), "--set", f"extra_data=[\"{data3}\"]"]) == 2
    assert "other engine settings" in capsys.readouterr().err
    hl = _script("headline")
    assert hl.main(["--preset", "ci", "--weights-dir", str(tmp_path / "w"), "--out", str(head)]) == 0
    result = json.loads((head / "headline.json").read_text())
    for key, cell in result["cells"].items():
        assert cell["trials"] == 3 and sum(cell["stages"].values()) == 3, key
    md = (head / "headline.md").read_text()
    assert "antipodal + analytic score" in md and "Wilson 95 %" in md
    d = result["differences"]["thesis/ggcnn - analytic"]  # scene by scene, and resampling the 3 objects
    assert d["paired95"][0] <= d["diff"] <= d["paired95"][1] and d["objects95"][0] <= d["diff"] <= d["objects95"][1]
    assert "scene by scene" in md
    # resumed: every cell is read back, nothing is simulated again
    capsys.readouterr()
    assert hl.main(["--preset", "ci", "--weights-dir", str(tmp_path / "w"), "--out", str(head)]) == 0
    assert "rows 0-1: top-1" not in capsys.readouterr().out
    # inference settings chosen on the validation object and shipped into the weights' meta
    ss = _script("scale_select")
    w = tmp_path / "w"
    assert ss.main(["--preset", "ci", "--data", str(data), "--weights-dir", str(w), "--out", str(tmp_path / "ss"),
                    "--ship"]) == 0
    chosen = json.loads((tmp_path / "ss" / "scale_select.json").read_text())["best"]["ggcnn"]
    stored = load_checkpoint(w / "ggcnn.msgpack").meta["inference"]
    assert {k: stored[k] for k in ("threshold", "tta")} == {"threshold": chosen["threshold"], "tta": chosen["tta"]}
    assert stored["scale_reference_m"] == (chosen["reference_m"] or None)
    # weights that are not the evaluated ones are refused
    plus = load_checkpoint(w / "ggcnn_plus.msgpack")
    save_checkpoint(w / "ggcnn.msgpack", arch=plus.arch, params=plus.params)
    result = json.loads((tmp_path / "ss" / "scale_select.json").read_text())
    with pytest.raises(GGError, match="other params than the ones evaluated"):
        ss.ship(ss.Config(models=("ggcnn",), weights_dir=str(w)), result)


def _require_weights(name: str):
    if not pretrained.pretrained_path(name).is_file():
        pytest.skip(f"packaged weights {name} not made yet (python experiments/train_weights.py --preset cpu --ship)")


def test_demo_cli_top_down_batch(tmp_path, capsys):
    _require_weights("ggcnn")
    code = cli.main(["demo", "--objects", "1", "4", "--model", "ggcnn", "--size", "120", "--out", str(tmp_path),
                     "--no-frames"])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.splitlines()
    per_object = [line for line in lines if line.startswith("random_urdfs/")]
    assert [line.split(":")[0] for line in per_object] == ["random_urdfs/010", "random_urdfs/040"]
    wins = sum("SUCCESS (stage ok)" in line for line in per_object)
    assert all("SUCCESS (stage ok)" in line or "FAILURE (" in line for line in per_object)
    assert f"\nsuccess: {wins}/2 = {100 * wins / 2:.0f} % (Wilson 95 %" in out
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_demo_cli_user_mesh_and_weights_file(tmp_path, capsys):
    # A user's object (a box written as .obj) grasped by a checkpoint file (the packaged GG-CNN saved
    # again), through the command line: one object, a small image, no frame strip.
    _require_weights("ggcnn")
    trimesh = pytest.importorskip("trimesh")
    mesh, weights = tmp_path / "box.obj", tmp_path / "w.msgpack"
    trimesh.creation.box(extents=(0.05, 0.03, 0.04)).export(mesh)
    arch, params = pretrained.load_pretrained("ggcnn")
    save_checkpoint(weights, arch=arch, params=params)
    code = cli.main(["demo", "--mesh", str(mesh), "--weights", str(weights), "--size", "120",
                     "--out", str(tmp_path / "out"), "--no-frames"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "model w.msgpack" in out.splitlines()[0]
    verdicts = [line for line in out.splitlines() if ": SUCCESS (" in line or ": FAILURE (" in line]
    assert len(verdicts) == 1 and "box" in verdicts[0].split(":")[0], out
    assert "\nsuccess: " in out and "/1 = " in out
    assert (tmp_path / "out" / "demo.png").is_file()


def test_demo_ortho_single_object(tmp_path):
    _require_weights("ggcnn_plus")
    cfg = demo.DemoConfig(objects=(1,), pipeline="ortho", size=240, view_size=120, padding=30, out=str(tmp_path),
                          frames=False)
    r = demo.run_demo(cfg)
    (o,) = r.objects
    assert o.view in ("front", "side", "top") and set(o.scores) == {"front", "side", "top"}
    from gg.sim import STAGE_NAMES

    assert o.stage in (*STAGE_NAMES, "no_grasp") and o.success == (o.stage == "ok")
    assert r.successes == int(o.success)
    if o.has_grasp:
        assert np.all(np.isfinite(o.position)) and abs(np.linalg.norm(o.approach) - 1) < 1e-4
    assert r.picture.is_file()


def test_demo_without_weights_fails_clearly(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pretrained, "pretrained_path", lambda name="ggcnn_plus": tmp_path / f"{name}.msgpack")
    assert cli.main(["demo", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "pretrained weights 'ggcnn_plus' are not installed" in err
    assert not (tmp_path / "demo.png").exists()


def test_demo_rejects_bad_settings(tmp_path):
    with pytest.raises(demo.GGError, match="pipeline must be one of"):
        demo.check_config(demo.DemoConfig(pipeline="sideways"))
    with pytest.raises(demo.GGError, match="test-split positions"):
        demo.check_config(demo.DemoConfig(objects=(100,)))
    with pytest.raises(demo.GGError, match="mesh file"):
        demo.check_config(demo.DemoConfig(mesh=str(tmp_path / "none.obj")))
    with pytest.raises(demo.GGError, match="weights file"):
        demo.check_config(demo.DemoConfig(weights=str(tmp_path / "none.msgpack")))


def test_demo_known_verdict_and_pose_on_a_fixed_scene(tmp_path):
    # Regression pin (shipped GG-CNN+ with its stored inference settings: image resampled by
    # 0.5 m / 1.0 m, threshold 0.2, test-time augmentation; test object 010, seed 0, nadir 0.5 m,
    # MuJoCo C): the demo's grasp point is (+0.009, -0.026, +0.068) m with a 12.1 cm opening, and
    # the trial succeeds. Shipping new weights or settings changes these: rerun
    # `gg demo --objects 1` and update the pin.
    _require_weights("ggcnn_plus")
    r = demo.run_demo(demo.DemoConfig(objects=(1,), out=str(tmp_path), frames=False))
    (o,) = r.objects
    assert o.object_name == "random_urdfs/010" and o.success and o.stage == "ok"
    np.testing.assert_allclose(o.position, [0.009, -0.026, 0.068], atol=1.5e-3)  # printed to 1 mm
    assert abs(100 * o.width_m - 12.10) < 0.15
    np.testing.assert_allclose(o.approach, [0.0, 0.0, -1.0], atol=1e-6)
