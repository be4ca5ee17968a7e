"""experiments/train_weights.py's settings checks (its end-to-end run is in test_demo.py)."""

from __future__ import annotations

import dataclasses

import pytest

from gg.types import GGError
from helpers import load_script  # noqa: E402

tw = load_script("experiments/train_weights.py")


def test_unknown_ggcnn_init_is_refused_before_any_work(tmp_path):
    cfg = dataclasses.replace(tw.Config(), ggcnn_init="imagenet", out=str(tmp_path / "run"))
    with pytest.raises(GGError, match="ggcnn_init must be 'scratch' or 'rss'"):
        tw.run(cfg, "cpu", None)
    assert not (tmp_path / "run").exists()


def test_rss_init_without_the_weights_names_the_file(tmp_path):
    cfg = dataclasses.replace(tw.Config(), ggcnn_init="rss", rss_weights=str(tmp_path / "none.hdf5"),
                              data="tests/data/does_not_exist", out=str(tmp_path / "run"))
    with pytest.raises(GGError, match="ggcnn_init=rss needs the published weights at .*none.hdf5"):
        tw.run(cfg, "cpu", None)
    assert tw.main(["--set", "ggcnn_init=bogus", "--out", str(tmp_path / "r2")]) == 2


def test_a_bad_train_reference_is_refused_before_any_work(tmp_path):
    for bad in (-0.5, float("nan")):
        cfg = dataclasses.replace(tw.Config(), train_reference_m=bad, out=str(tmp_path / "run"))
        with pytest.raises(GGError, match="train_reference_m must be 0"):
            tw.run(cfg, "cpu", None)
    assert not (tmp_path / "run").exists()
