"""The packaged default weights: gg.nets.load_pretrained."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest

from gg.nets.checkpoint import load_checkpoint
from gg.nets import GGCNN, GGCNN_PLUS, check_params, load_pretrained
from gg.nets import pretrained
from gg.nets.postprocess import predict_grasp
from gg.types import GGError

EXPECTED = {"ggcnn": GGCNN, "ggcnn_plus": GGCNN_PLUS}


def _require(name: str):
    path = pretrained.pretrained_path(name)
    if not path.is_file():
        pytest.skip(f"{path} not made yet: run `python experiments/train_weights.py --preset cpu --ship`")
    return path


@pytest.mark.parametrize("name", pretrained.PRETRAINED)
def test_round_trip(name):
    path = _require(name)
    arch, params = load_pretrained(name)
    want = EXPECTED[name]
    assert (arch.layers, arch.head_kernel, arch.head_padding) == (want.layers, want.head_kernel, want.head_padding)
    check_params(arch, params)
    ck = load_checkpoint(path)
    assert ck.opt_state is None  # shipped weights carry no optimizer state
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ck.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # provenance the model card is written from
    assert ck.meta["model"] == name and ck.meta["made_by"] == "experiments/train_weights.py"
    assert ck.meta["select"] == "val/sim_success"
    best = ck.meta["history"][ck.meta["best_epoch"] - 1]
    assert best["val/sim_success"] == max(h["val/sim_success"] for h in ck.meta["history"])
    assert path.stat().st_size < 2_000_000  # small package data
    # a trained network finds a grasp on a box seen from above (1.5 m, 300 px camera)
    depth = np.full((300, 300), 1.5, np.float32)
    depth[130:170, 120:180] = 1.45
    g = predict_grasp(arch, params, depth, k=1)
    assert bool(g.valid[0]) and np.isfinite(float(g.width_px[0]))


def test_model_card_is_packaged():
    _require("ggcnn_plus")
    card = pretrained.pretrained_path("ggcnn_plus").with_name("MODEL_CARD.md")
    text = card.read_text()
    assert "python experiments/train_weights.py" in text and "Wilson 95 %" in text


def test_unknown_name():
    with pytest.raises(GGError, match="unknown pretrained model 'resnet'"):
        load_pretrained("resnet")


def test_missing_file_names_it(monkeypatch, tmp_path):
    missing = tmp_path / "ggcnn.msgpack"
    monkeypatch.setattr(pretrained, "pretrained_path", lambda name="ggcnn_plus": missing)
    with pytest.raises(GGError, match="not installed"):
        load_pretrained("ggcnn")


@pytest.mark.parametrize("name", pretrained.PRETRAINED)
def test_stored_inference_settings_are_the_ones_chosen_on_validation(name):
    # results/scale/scale_select.json is the validation run that chose them (`--ship` stores them)
    import json
    from pathlib import Path

    from gg.rundir import tree_digest

    _require(name)
    chosen = json.loads((Path(__file__).resolve().parents[2] / "results" / "scale" / "scale_select.json")
                        .read_text())["best"][name]
    got = pretrained.inference_settings(name)
    assert got == pretrained.InferenceSettings(chosen["reference_m"] or None, chosen["threshold"], chosen["tta"])
    assert chosen["params"] == tree_digest(load_pretrained(name)[1])  # chosen for these very weights


def test_rss_weights_path_honours_gg_shared_and_an_explicit_path(monkeypatch, tmp_path):
    from gg.nets.weights import RSS_FILE, load_model, rss_weights_path, shared_dir

    monkeypatch.setenv("GG_SHARED", str(tmp_path))
    assert shared_dir() == tmp_path
    assert rss_weights_path() == tmp_path / "weights" / RSS_FILE
    assert rss_weights_path("x/y.hdf5") == Path("x/y.hdf5")
    with pytest.raises(GGError, match=f"not at {tmp_path / 'weights' / RSS_FILE}"):
        load_model("rss")
    monkeypatch.delenv("GG_SHARED")
    import gg

    assert shared_dir() == Path(gg.__file__).resolve().parents[1].parent / "shared"


def test_validated_settings_reads_scale_select_and_refuses_other_weights(tmp_path):
    import json

    from gg.nets.pretrained import InferenceSettings, validated_settings
    from gg.rundir import tree_digest

    a = {"w": np.ones(3, np.float32)}
    b = {"w": np.zeros(3, np.float32)}
    path = tmp_path / "scale_select.json"
    path.write_text(json.dumps({"best": {
        "ggcnn": {"params": tree_digest(a), "reference_m": 1.0, "threshold": 0.2, "tta": True},
        "rss": {"params": tree_digest(b), "reference_m": 0.0, "threshold": 0.0, "tta": False}}}))
    got = validated_settings(path, {"ggcnn": a, "rss": b})
    assert got == {"ggcnn": InferenceSettings(1.0, 0.2, True), "rss": InferenceSettings(None, 0.0, False)}
    with pytest.raises(GGError, match="chose the settings of ggcnn for other weights"):
        validated_settings(path, {"ggcnn": b})
    with pytest.raises(GGError, match="no settings for ggcnn_plus"):
        validated_settings(path, {"ggcnn_plus": a})
    with pytest.raises(GGError, match="is missing: run experiments/scale_select.py"):
        validated_settings(tmp_path / "none.json", {"ggcnn": a})
    entry = {"params": tree_digest(a), "reference_m": 1.0}  # no threshold
    (tmp_path / "part.json").write_text(json.dumps({"best": {"ggcnn": entry}}))
    with pytest.raises(GGError, match="the entry of ggcnn is incomplete"):
        validated_settings(tmp_path / "part.json", {"ggcnn": a})
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(GGError, match="not a scale_select JSON"):
        validated_settings(tmp_path / "bad.json", {"ggcnn": a})
