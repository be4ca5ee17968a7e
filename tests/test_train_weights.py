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


def test_a_dead_run_is_never_shipped(tmp_path):
    # Seed 4 of the shipped GG-CNN+'s campaign died (session 18): every epoch found no grasp on any
    # validation scene. Such a run is refused for shipping; a live run of the same network still ships.
    alive = {"history": [{"epoch": 1, "val/sim_success": 0.0, "val/no_grasp": 449}], "best_epoch": 1,
             "best": {"val/sim_success": 0.0}}  # one grasp found (and failed): alive
    gone = {"history": [{"epoch": e, "val/sim_success": 0.0, "val/no_grasp": 450} for e in (1, 2)],
            "best_epoch": 1, "best": {"val/sim_success": 0.0}}
    assert tw.dead(gone, 450) and not tw.dead(alive, 450)
    cfg = dataclasses.replace(tw.Config(), out=str(tmp_path / "run"), ship_models=("ggcnn_plus",))
    summary = {"val_scenes": 450}
    with pytest.raises(GGError, match="ggcnn_plus_scratch never found a grasp .* not shipping ggcnn_plus"):
        tw.ship(cfg, {"ggcnn_plus_scratch": gone}, tmp_path, summary)
    cfg = dataclasses.replace(cfg, ship_models=("ggcnn",))
    with pytest.raises(GGError, match="ggcnn never found a grasp"):
        tw.ship(cfg, {"ggcnn": gone, "ggcnn_plus_scratch": alive}, tmp_path, summary)


def test_an_unknown_init_scheme_is_refused_before_any_work(tmp_path):
    cfg = dataclasses.replace(tw.Config(), init_scheme="orthogonal", out=str(tmp_path / "run"))
    with pytest.raises(GGError, match="init_scheme must be one of glorot, he"):
        tw.run(cfg, "cpu", None)
    assert not (tmp_path / "run").exists()


def test_bad_tuning_and_mining_settings_are_refused_before_any_work(tmp_path):
    base = dataclasses.replace(tw.Config(), out=str(tmp_path / "run"))
    for kw, msg in [(dict(models=("ggcnn_plus_tuned",)), "ggcnn_plus_tuned fine-tunes the weights tune_from"),
                    (dict(models=("ggcnn", "ggcnn_plus_bigger")), r"unknown runs \['ggcnn_plus_bigger'\]"),
                    (dict(mine_from="ggcnn_plus", mine_k=0), "mine_k must be an integer >= 1"),
                    (dict(hard_repeat=2), "hard_repeat must be .* only with mine_from set"),
                    (dict(mine_from="ggcnn_plus", hard_repeat=-1), "hard_repeat must be an integer >= 0")]:
        with pytest.raises(GGError, match=msg):
            tw.run(dataclasses.replace(base, **kw), "cpu", None)
    assert not (tmp_path / "run").exists()


def test_hard_rows_are_repeated_with_their_own_candidates():
    import numpy as np

    from gg.mining import no_candidates

    rows = np.array([4, 1, 3])  # record rows of the training part; record 1's mined top-1 failed, 3 found none
    mined = no_candidates(6, 2)._replace(success=np.array([[0, 0], [0, 1], [0, 0], [0, 0], [1, 0], [0, 0]], bool))
    fields = {"row": np.array([[40.0], [10.0], [30.0]]), "valid": np.ones((3, 1), bool)}
    out, (depth, records, got_rows), n_hard = tw.repeat_hard(fields, ("depth", "records", rows), mined, 2)
    assert n_hard == 2 and (depth, records) == ("depth", "records")
    np.testing.assert_array_equal(got_rows, [4, 1, 3, 1, 1, 3, 3])  # the slot-1 success of record 1 is not its top-1
    np.testing.assert_array_equal(out["row"][:, 0], [40, 10, 30, 10, 10, 30, 30])
    assert out["valid"].shape == (7, 1)


def test_network_reads_a_shipped_name_or_a_checkpoint_with_its_settings(tmp_path):
    # A copy of the shipped GG-CNN+ read by path gives the same network and the inference settings stored in
    # its meta, as its name does.
    from gg.nets.checkpoint import load_checkpoint, save_checkpoint
    from gg.nets.pretrained import inference_settings, load_pretrained, pretrained_path

    arch, params, how = tw.network("ggcnn_plus")
    assert how == inference_settings("ggcnn_plus") and arch == load_pretrained("ggcnn_plus")[0]
    assert how.scale_reference_m is not None  # the shipped one runs resampled: a real setting is carried over
    ck = load_checkpoint(pretrained_path("ggcnn_plus"))
    path = tmp_path / "copy.msgpack"
    save_checkpoint(path, arch=ck.arch, params=ck.params, config=ck.config, meta=ck.meta)
    arch2, params2, how2 = tw.network(str(path))
    assert arch2 == arch and how2 == how
