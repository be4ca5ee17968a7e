"""Resumes refuse changed state: `beam_search`'s config, settings and code, `gg search`'s data content,
lr, batch size and validation split, and `gg train`'s data content (its path may change)."""

import json
import shutil

import numpy as np
import pytest

from gg.data.h5 import read_dataset, write_dataset
from gg.nets import train as T
from gg.nets.arch import SHALLOW
from gg.search import beam
from gg.search.beam import SearchConfig, beam_search
from gg.rundir import tree_digest
from gg.search.cli import search_main
from gg.types import GGError
from helpers import box_images
from test_beam import TINY, FakeTrainer, _params  # the fake trainer of the beam tests

CFG = SearchConfig(k=1, depth=1, epochs=1, retrain=1, lookahead=False, heuristic="iou", seed=2)
SETTINGS = {"data": "0123abcd", "lr": 1e-3, "batch_size": 4, "val_fraction": 0.2}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "run"
    beam_search(TINY, _params(TINY), FakeTrainer().trainer(), out, config=CFG, settings=SETTINGS)
    return out


def _copy(finished, tmp_path):
    shutil.copytree(finished, tmp_path / "run")
    return tmp_path / "run"


@pytest.mark.parametrize("change", [{"k": 2}, {"depth": 2}, {"epochs": 2}, {"retrain": 0}, {"heuristic": "loss"},
                                    {"seed": 3}, {"lookahead": True}])
def test_beam_resume_refuses_a_changed_config_field(finished, tmp_path, change):
    out = _copy(finished, tmp_path)
    (name, value), = change.items()
    fake = FakeTrainer()
    with pytest.raises(GGError, match=rf"other settings: {name} \("):
        beam_search(TINY, _params(TINY), fake.trainer(), out, config=SearchConfig(**{**CFG.__dict__, name: value}),
                    settings=SETTINGS)
    assert fake.calls == []  # refused before any training


@pytest.mark.parametrize("name,value", [("data", "ffff0000"), ("lr", 1e-2), ("batch_size", 8), ("val_fraction", 0.3)])
def test_beam_resume_refuses_a_changed_setting_unless_allowed(finished, tmp_path, name, value):
    out = _copy(finished, tmp_path)
    changed = {**SETTINGS, name: value}
    with pytest.raises(GGError, match=rf"other settings: {name} \({SETTINGS[name]!r} there\).*--allow-changed {name}"):
        beam_search(TINY, _params(TINY), FakeTrainer().trainer(), out, config=CFG, settings=changed)
    with pytest.raises(GGError, match=f"other settings: {name} "):  # a missing entry differs too
        beam_search(TINY, _params(TINY), FakeTrainer().trainer(), out, config=CFG,
                    settings={k: v for k, v in SETTINGS.items() if k != name})
    fake = FakeTrainer()  # allowed by name: resumes (nothing to train) and records the change
    beam_search(TINY, _params(TINY), fake.trainer(), out, config=CFG, settings=changed, allow_changed=[name])
    idx = json.loads((out / beam.INDEX).read_text())
    assert fake.calls == [] and idx["settings"][name] == value and idx["meta"]["changed_on_resume"] == [[name]]
    # the same settings resume silently
    beam_search(TINY, _params(TINY), FakeTrainer().trainer(), out, config=CFG, settings=changed)


def test_beam_resume_refuses_other_search_code(finished, tmp_path, monkeypatch):
    out = _copy(finished, tmp_path)
    assert json.loads((out / beam.INDEX).read_text())["settings"]["code"] == beam.search_code_digest()
    monkeypatch.setattr(beam, "search_code_digest", lambda: "0" * 16)
    with pytest.raises(GGError, match="other settings: code "):
        beam_search(TINY, _params(TINY), FakeTrainer().trainer(), out, config=CFG, settings=SETTINGS)


def test_search_code_digest_follows_the_code_not_its_docstrings(tmp_path, monkeypatch):
    root = tmp_path / "gg"
    (root / "search").mkdir(parents=True)
    for name in beam.SEARCH_CODE:
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text('"""doc"""\nX = 1\n')
    monkeypatch.setattr(beam, "__file__", str(root / "search" / "beam.py"))
    a = beam.search_code_digest()
    (root / beam.SEARCH_CODE[-1]).write_text('"""other doc"""\nX = 1  # a comment\n')
    assert beam.search_code_digest() == a
    (root / beam.SEARCH_CODE[-1]).write_text('"""doc"""\nX = 2\n')
    assert beam.search_code_digest() != a


# ----------------------------------------------------------------------------- the CLIs, on real files

def _dataset(path, bump=0.0):
    depth, rects, valid = box_images(np.random.default_rng(4), 13)
    depth[0, 0, 0] += bump  # one pixel: another content, the same shapes
    return write_dataset(path, depth, rects, valid, meta={"source": "test"})


def test_gg_search_refuses_changed_data_content_and_training_settings(tmp_path, capsys):
    data = _dataset(tmp_path / "d.h5")
    base = ["--start", "shallow", "--k", "1", "--depth", "1", "--epochs", "0", "--heuristic", "loss",
            "--no-lookahead", "--no-progress", "--out", str(tmp_path / "run")]
    assert search_main([*base, "--data", str(data)]) == 0
    capsys.readouterr()
    moved = shutil.copy(data, tmp_path / "moved.h5")  # the same content elsewhere: resumes
    assert search_main([*base, "--data", str(moved)]) == 0
    capsys.readouterr()
    _dataset(tmp_path / "d.h5", bump=0.01)  # the same path, another content
    cases = [(["--data", str(data)], "data"), (["--data", str(moved), "--lr", "0.01"], "lr"),
             (["--data", str(moved), "--batch-size", "2"], "batch_size"),
             (["--data", str(moved), "--val-fraction", "0.3"], "val_fraction"),
             (["--data", str(moved), "--seed", "1"], "seed")]
    for extra, name in cases:
        assert search_main([*base, *extra]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("gg search: error:") and f"other settings: {name} (" in err, err
    assert search_main([*base, "--data", str(data), "--allow-changed", "data"]) == 0


def test_gg_train_compares_data_content_not_path(tmp_path):
    data = _dataset(tmp_path / "d.h5")
    cfg = dict(arch=SHALLOW, seed=1, out_dir=str(tmp_path / "run"))
    T.train(T.TrainConfig(data=str(data), epochs=1, **cfg))
    moved = shutil.copy(data, tmp_path / "moved.h5")
    ck = T.train(T.TrainConfig(data=str(moved), epochs=2, **cfg))  # same content, another path: continues
    ds = read_dataset(moved)
    assert ck.meta["epoch"] == 2 and ck.config["data_digest"] == tree_digest((ds.depth, ds.rects, ds.rect_valid))
    _dataset(tmp_path / "d.h5", bump=0.01)
    with pytest.raises(GGError, match=r"different settings \(data_digest;.*--allow-changed data_digest"):
        T.train(T.TrainConfig(data=str(data), epochs=3, **cfg))
    ck = T.train(T.TrainConfig(data=str(data), epochs=3, **cfg), allow_changed=["data_digest"])
    assert ck.meta["epoch"] == 3 and [h["epoch"] for h in ck.meta["history"]] == [1, 2, 3]
