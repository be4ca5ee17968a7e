"""The default-weights pipeline (experiments/make_weights.py, ci preset) and `gg demo`."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from gg import cli, demo
from gg.checkpoint import load_checkpoint
from gg.nets import pretrained

ROOT = Path(__file__).resolve().parents[1]


def _make_weights():
    spec = importlib.util.spec_from_file_location("make_weights", ROOT / "experiments" / "make_weights.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_weights"] = mod  # dataclasses resolve the module by name
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_make_weights_ci_end_to_end_and_resume(tmp_path, capsys):
    mw = _make_weights()
    out = tmp_path / "run"
    argv = ["--preset", "ci", "--out", str(out)]
    assert mw.main(argv) == 0
    weights = out / "weights"
    card = (weights / "MODEL_CARD.md").read_text()
    runs = json.loads((out / "dataset_runs.json").read_text())
    assert len(runs) == 1 and runs[0]["data/scenes"] == 2 and runs[0]["data/trials"] >= 1
    for name in ("ggcnn", "ggcnn_plus"):
        ck = load_checkpoint(weights / f"{name}.msgpack")
        assert ck.opt_state is None and ck.arch.name == "shallow"  # the ci preset's tiny net
        assert ck.meta["epochs"] == 1 and ck.meta["data"]["images"] == 2
        sim = ck.meta["sim_test"]
        assert sim["sim/trials"] == 2 and 0 <= sim["sim/successes"] <= 2
        lo, hi = sim["sim/wilson95"]
        assert 0.0 <= lo <= sim["sim/success"] <= hi <= 1.0
        assert f"| `{name}` | shallow |" in card
    # the card's data line is the dataset's own count, not a typed number
    assert f"- rectangles: {ck.meta['data']['rects']} successful grasps" in card
    assert "python experiments/make_weights.py --preset ci --out" in card
    # a rerun resumes every stage from its stored result: nothing is simulated or trained again
    capsys.readouterr()
    assert mw.main(argv) == 0
    log = capsys.readouterr().out
    assert "(stored)" in log and "train ggcnn:" not in log
    assert len(json.loads((out / "dataset_runs.json").read_text())) == 1


def test_grow_plus_is_ggcnn_plus_and_exact():
    # GG-CNN+ is GG-CNN grown by Net2Net (thesis §5.2.1); the growth preserves the function exactly.
    import jax

    from gg.nets import GGCNN, GGCNN_PLUS, apply, init

    mw = _make_weights()
    params = init(jax.random.key(0), GGCNN)
    arch, child = mw.grow_plus(GGCNN, params, jax.random.key(1))
    assert arch == GGCNN_PLUS
    x = jax.random.uniform(jax.random.key(2), (1, 48, 48, 1), minval=-0.05, maxval=0.05)
    for a, b in zip(apply(GGCNN, params, x), apply(arch, child, x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)


def _require_weights(name: str):
    if not pretrained.pretrained_path(name).is_file():
        pytest.skip(f"packaged weights {name} not made yet (python experiments/make_weights.py --preset cpu)")


def test_demo_cli_top_down_small(tmp_path, capsys):
    _require_weights("ggcnn")
    code = cli.main(["demo", "--pipeline", "top-down", "--model", "ggcnn", "--size", "120", "--out", str(tmp_path),
                     "--no-frames"])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.splitlines()
    verdict = [line for line in lines if line.startswith("verdict: ")]
    assert len(verdict) == 1 and ("SUCCESS (stage ok)" in verdict[0] or "FAILURE (stage " in verdict[0])
    assert any(line.startswith("object: random_urdfs/010") for line in lines)
    assert (tmp_path / "demo.png").stat().st_size > 10_000


def test_demo_ortho_small(tmp_path):
    _require_weights("ggcnn_plus")
    cfg = demo.DemoConfig(pipeline="ortho", size=240, view_size=120, padding=30, out=str(tmp_path), frames=False)
    r = demo.run_demo(cfg)
    assert r.view in ("front", "side", "top") and set(r.scores) == {"front", "side", "top"}
    from gg.sim import STAGE_NAMES

    assert r.stage in (*STAGE_NAMES, "no_grasp")
    assert r.success == (r.stage == "ok")
    if r.has_grasp:
        assert np.all(np.isfinite(r.position)) and abs(np.linalg.norm(r.approach) - 1) < 1e-4
    assert r.picture.is_file()
    assert any(line.startswith("verdict: ") for line in demo.report_lines(cfg, r))


def test_demo_without_weights_fails_clearly(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pretrained, "pretrained_path", lambda name="ggcnn_plus": tmp_path / f"{name}.msgpack")
    assert cli.main(["demo", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "pretrained weights 'ggcnn_plus' are not installed" in err
    assert not (tmp_path / "demo.png").exists()


def test_demo_rejects_bad_settings():
    with pytest.raises(demo.GGError, match="pipeline must be one of"):
        demo.check_config(demo.DemoConfig(pipeline="sideways"))
    with pytest.raises(demo.GGError, match="test-split position"):
        demo.check_config(demo.DemoConfig(object=100))
