"""experiments/headline.py on a tiny real configuration: the fallback row's rule, scene by scene.

2 test objects × 1 scene, the close camera, MuJoCo C. With GG-CNN's threshold out of reach it finds
no grasp anywhere, so its fallback row must be the analytic row scene by scene (same candidates, same
pick); at the default threshold the fallback row must equal GG-CNN's own row wherever GG-CNN has a grasp.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import headline  # noqa: E402

SMALL = ["--preset", "ci", "--set", "objects=2", "--set", 'cameras=[["close",0.5]]',
         "--set", "models=ggcnn,ggcnn_fallback,analytic"]


def cells(out: Path, model: str) -> dict:
    rows = [json.loads(p.read_text()) for p in sorted((out / "cells").glob(f"close_{model}_[0-9]*.json"))]
    rows = [r["value"] for r in rows]
    return {k: np.concatenate([np.asarray(r[k]) for r in rows]) for k in ("top1", "choice", "found")}


def test_fallback_row_is_the_network_where_it_finds_a_grasp_and_the_analytic_row_elsewhere(tmp_path):
    blind = tmp_path / "blind"
    assert headline.main(SMALL + ["--set", 'threshold=[["ggcnn",10.0]]', "--out", str(blind)]) == 0
    res = json.loads((blind / "headline.json").read_text())
    assert res["cells"]["close/ggcnn"]["stages"] == {"no_grasp": 2}
    assert res["cells"]["close/ggcnn_fallback"]["fallback_scenes"] == 2
    fb, an = cells(blind, "ggcnn_fallback"), cells(blind, "analytic")
    np.testing.assert_array_equal(fb["top1"], an["top1"])
    np.testing.assert_array_equal(fb["found"], an["found"])
    assert "close/ggcnn_fallback - analytic" in res["differences"]

    seeing = tmp_path / "seeing"
    assert headline.main(SMALL + ["--out", str(seeing)]) == 0
    res = json.loads((seeing / "headline.json").read_text())
    net, fb = cells(seeing, "ggcnn"), cells(seeing, "ggcnn_fallback")
    has = net["choice"] >= 0
    assert res["cells"]["close/ggcnn_fallback"]["fallback_scenes"] == int((~has).sum())
    assert has.any()
    np.testing.assert_array_equal(fb["top1"][has], net["top1"][has])
