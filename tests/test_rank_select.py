"""experiments/rank_select.py: each rule picks the usable candidate with its best score and reads that
candidate's stored verdict, on the ci data engine's images (4 objects × 1 scene, 8 candidates)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gg.types import GGError
from helpers import load_script

rs = load_script("experiments/rank_select.py")


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    out = tmp_path_factory.mktemp("engine") / "data"
    assert load_script("experiments/data_engine.py").main(["--preset", "ci", "--out", str(out)]) == 0
    return out


def test_rules_read_the_verdict_of_their_own_pick(engine, tmp_path):
    from gg.nets.pretrained import inference_settings, load_pretrained
    from gg.nets.scale import scale_for_distance
    from gg.pipelines import candidate_quality, execute_pixels, ranking_scores, usable
    from gg.sim.baselines import analytic_scores
    from gg.sim.datagen import EngineConfig, load_records, render_records
    from gg.sim.dataset import Candidates
    records = load_records(engine)
    ecfg = EngineConfig(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in json.loads((engine / "manifest.json").read_text())["config"].items()})
    camera, depth = ecfg.camera(), render_records(records, ecfg)
    arch, params = load_pretrained("ggcnn_plus")
    how = inference_settings("ggcnn_plus")
    cand = Candidates(records.row, records.col, records.angle, records.width_px, records.valid)
    ok = usable(execute_pixels(depth, records.pose, cand.row, cand.col, cand.angle, cand.width_px, camera),
                records.valid)
    assert ok.sum(1).min() >= 2  # every image has two usable candidates
    q = candidate_quality(arch, params, depth, cand, scale=scale_for_distance(records.view[:, 0], 1.0), batch=16,
                          tta=how.tta)
    a = analytic_scores(depth, records.pose, camera, cand)
    picks = {f"w={w:g}": np.argmax(np.where(ok, ranking_scores(q, a, w), -np.inf), 1) for w in rs.WEIGHTS}
    picks["analytic"] = np.argmax(np.where(ok, a, -np.inf), 1)
    assert len({tuple(p) for p in picks.values()}) > 1  # the rules disagree somewhere: the lookups are tested
    for name, pick in picks.items():
        # stored verdicts planted: success only at this rule's pick
        planted = records._replace(success=np.eye(records.row.shape[1], dtype=bool)[pick])
        got, info = rs.score_set(arch, params, how, planted, depth, camera)
        assert info["images"] == len(pick) and info["picks_never_simulated"] == 0
        for other, other_pick in picks.items():  # every rule is right exactly where it picks the same
            np.testing.assert_array_equal(got[other], other_pick == pick, err_msg=f"{other} on {name}'s verdicts")
    # an empty slot is never picked, whatever its stored verdict
    best = picks["w=0"]
    valid = np.asarray(records.valid).copy()
    valid[np.arange(len(best)), best] = False
    hidden = records._replace(valid=valid, success=np.eye(records.row.shape[1], dtype=bool)[best])
    got, _ = rs.score_set(arch, params, how, hidden, depth, camera)
    assert not got["w=0"].any() and not got["analytic"].any()


def test_a_folder_without_validation_objects_is_refused(engine, tmp_path):
    with pytest.raises(GGError, match="no validation images"):
        rs.validation_set(str(engine), tmp_path)
    assert rs.main(["--data", str(engine), "--out", str(tmp_path / "o"), "--cache", str(tmp_path / "c")]) == 2
