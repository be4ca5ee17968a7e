"""On-policy mining (`gg.mining`): a network's own top-k peaks on a tiny engine set, simulated and stored
as extra candidates; resumption, refusal of mismatched or damaged state, and the merge with the engine's
candidates."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from gg import mining
from gg.mining import (MiningConfig, Mined, chunk_path, load_mined, merge_candidates, mine_chunk, no_candidates,
                       run_mining)
from gg.sim.datagen import EngineConfig, load_records, manifest_digest, records_digest, render_records, run_engine
from gg.sim.trials import STAGE_NAMES, STAGE_OK
from gg.types import GGError
from helpers import load_script  # noqa: E402

TINY = EngineConfig(objects=3, scenes_per_object=2, candidates=6, block=2, image_size=96, fov_y_deg=60.0)
# Threshold 0: a randomly initialised network has peaks at all (its qualities are small).
CFG = MiningConfig(k=2, scale_reference_m=0.0, threshold=0.0, tta=False, chunk=4)
# Out of order, row 3 left out: chunk 0 = rows [5, 0, 2, 1], chunk 1 = row [4].
ROWS = np.array([5, 0, 2, 1, 4])
UNMINED = 3
ENGINE_FIELDS = ("row", "col", "angle", "width_px", "valid", "success")

tw = load_script("experiments/train_weights.py")


def _quiet(msg):
    pass


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _chunks_of(rows, chunk):
    return [rows[s:s + chunk] for s in range(0, len(rows), chunk)]


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    folder = tmp_path_factory.mktemp("engine") / "set"
    run_engine(TINY, folder, progress=False, log=_quiet)
    records = load_records(folder, require_complete=True)
    depth = render_records(records, TINY)
    man = json.loads((folder / "manifest.json").read_text())
    return SimpleNamespace(folder=folder, records=records, depth=depth, camera=TINY.camera(),
                           data_digest=manifest_digest(man), records_digest=records_digest(records))


@pytest.fixture(scope="module")
def net(engine):
    """GG-CNN with the first random init (key 0, 1, ...) that has a usable peak on the mined images."""
    from gg.nets import get_arch
    from gg.nets.arch import init
    from gg.pipelines import planar_grasps

    arch = get_arch("ggcnn")
    r = engine.records
    for seed in range(8):
        params = init(jax.random.key(seed), arch)
        found = np.concatenate([planar_grasps(arch, params, engine.depth[idx], r.pose[idx], engine.camera, k=CFG.k,
                                              batch=64, threshold=CFG.threshold, tta=CFG.tta).found
                                for idx in _chunks_of(ROWS, CFG.chunk)])
        if found.any():
            return SimpleNamespace(arch=arch, params=params, seed=seed)
    pytest.fail("no random GG-CNN init among keys 0..7 has a usable peak on the tiny engine set")


def _mine(engine, net, folder, cfg=CFG, **kw):
    kw = {"data_digest": engine.data_digest, "records_digest": engine.records_digest, "log": _quiet, **kw}
    return run_mining(net.arch, net.params, engine.records, engine.depth, kw.pop("rows", ROWS), engine.camera,
                      folder, cfg=cfg, **kw)


@pytest.fixture(scope="module")
def full(engine, net, tmp_path_factory):
    folder = tmp_path_factory.mktemp("mining") / "full"
    res = _mine(engine, net, folder)
    mined = load_mined(folder, len(engine.records.scene), records_digest=engine.records_digest)
    assert mined.valid.any(), "the mined set has no simulated peak: the tests below would be vacuous"
    return SimpleNamespace(folder=folder, res=res, mined=mined)


def _assert_mined_equal(a: Mined, b: Mined):
    for name, x, y in zip(Mined._fields, a, b):
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


# ---------------------------------------------------------------------------------------------- a run


def test_tiny_engine_set_and_network(engine, net, full):
    r = engine.records
    assert len(r.scene) == 6 and r.row.shape == (6, TINY.candidates)
    assert engine.depth.shape == (6, 96, 96) and np.isfinite(engine.depth).all()
    assert full.res["chunks"] == full.res["done"] == full.res["new_chunks"] == 2
    assert full.res["trials"] == int(full.mined.valid.sum()) > 0
    assert sorted(p.name for p in (full.folder / "chunks").iterdir()) == ["rows00000.npz", "rows00001.npz"]


def test_mined_shapes_verdicts_and_unmined_rows(engine, full):
    m = full.mined
    s, k = len(engine.records.scene), CFG.k
    for name, arr in zip(Mined._fields, m):
        assert arr.shape == (s, k), name
    for name in ("row", "col", "angle", "width_px"):
        assert getattr(m, name).dtype == np.float32, name
    assert m.valid.dtype == bool and m.success.dtype == bool and m.stage.dtype == np.int8
    # The row not mined is empty.
    assert not m.valid[UNMINED].any() and not m.success[UNMINED].any()
    assert (m.stage[UNMINED] == -1).all()
    for name in ("row", "col", "angle", "width_px"):
        assert (getattr(m, name)[UNMINED] == 0).all(), name
    # Verdicts: only simulated slots have a stage; success is exactly stage "ok" (gg.sim.trials).
    assert STAGE_NAMES[STAGE_OK] == "ok" and STAGE_OK == 0
    assert (m.success <= m.valid).all()
    assert ((m.stage >= 0) == m.valid).all()
    assert np.array_equal(m.success, m.valid & (m.stage == STAGE_OK))
    assert (m.stage < len(STAGE_NAMES)).all()
    # Simulated peaks lie in the image.
    v = m.valid
    assert ((m.row[v] >= 0) & (m.row[v] <= 95) & (m.col[v] >= 0) & (m.col[v] <= 95)).all()
    assert np.isfinite(m.width_px[v]).all() and np.isfinite(m.angle[v]).all()


def test_manifest_and_chunks_record_their_inputs(engine, net, full):
    from gg.provenance import simulator_digest
    from gg.rundir import tree_digest

    man = json.loads((full.folder / "manifest.json").read_text())
    assert man["format"] == mining.FORMAT
    assert man["config"] == {k: v for k, v in dataclasses.asdict(CFG).items() if k != "min_height_m"}  # off
    assert man["data"] == engine.data_digest and man["records"] == engine.records_digest
    assert man["params"] == tree_digest(net.params) and man["simulator"] == simulator_digest()
    assert man["rows"] == len(ROWS)
    for c, idx in enumerate(_chunks_of(ROWS, CFG.chunk)):
        with np.load(chunk_path(full.folder, c)) as z:
            np.testing.assert_array_equal(z["rows"], idx)
            for name in Mined._fields:
                np.testing.assert_array_equal(z[name], getattr(full.mined, name)[idx], err_msg=name)


def test_mined_peaks_are_the_networks_on_their_own_images(engine, net, full):
    # Each record row holds the peaks of the network on that row's image (not another row's).
    from gg.pipelines import planar_grasps
    from gg.sim.executors import execute_pixels

    r = engine.records
    for idx in _chunks_of(ROWS, CFG.chunk):
        res = planar_grasps(net.arch, net.params, engine.depth[idx], r.pose[idx], engine.camera, k=CFG.k,
                            batch=64, threshold=CFG.threshold, tta=CFG.tta)
        np.testing.assert_array_equal(full.mined.valid[idx], res.found)
        for name in ("row", "col", "angle"):
            np.testing.assert_array_equal(getattr(full.mined, name)[idx],
                                          np.asarray(getattr(res.pixels, name), np.float32), err_msg=name)
        # the stored opening is the one simulated: executing the stored candidate gives the trial's width
        # (planar_grasps clips the metric width to the gripper's range)
        m = full.mined
        again = execute_pixels(engine.depth[idx], r.pose[idx], m.row[idx], m.col[idx], m.angle[idx],
                               m.width_px[idx], engine.camera)
        ok = res.found
        np.testing.assert_allclose(np.asarray(again.width)[ok], np.asarray(res.grasp.width)[ok], rtol=1e-4, atol=1e-6)


def test_trials_get_each_peaks_scene_grasp_key_and_backend(engine, net, tmp_path, monkeypatch):
    # A stand-in simulator records what it is asked and answers cycling verdicts; they must land in the
    # slots they were asked for, and each chunk's trials must use fold_in(key(seed), chunk).
    import gg.sim.trials
    from gg.pipelines import planar_grasps

    calls = []

    def fake_run_trials(scenes, grasps, key, *, backend="mjx"):
        n = len(scenes)
        stage = np.array([(STAGE_OK, 3, 1)[i % 3] for i in range(n)], np.int64)
        calls.append(SimpleNamespace(scenes=scenes, grasps=grasps, key=key, backend=backend, stage=stage))
        return SimpleNamespace(success=stage == STAGE_OK, stage=stage)

    monkeypatch.setattr(gg.sim.trials, "run_trials", fake_run_trials)
    cfg = dataclasses.replace(CFG, seed=7)
    _mine(engine, net, tmp_path / "fake", cfg=cfg)
    m = load_mined(tmp_path / "fake", len(engine.records.scene), records_digest=engine.records_digest)
    assert m.valid.any()
    r = engine.records
    it = iter(calls)
    for c, idx in enumerate(_chunks_of(ROWS, CFG.chunk)):
        res = planar_grasps(net.arch, net.params, engine.depth[idx], r.pose[idx], engine.camera, k=CFG.k,
                            batch=64, threshold=CFG.threshold, tta=CFG.tta)
        img, slot = np.nonzero(res.found)
        if not len(img):
            continue
        call = next(it)
        assert call.backend == cfg.backend
        np.testing.assert_array_equal(jax.random.key_data(call.key),
                                      jax.random.key_data(jax.random.fold_in(jax.random.key(7), c)))
        want = r.scenes.take(r.scene[idx[img]])
        np.testing.assert_array_equal(call.scenes.object_index, want.object_index)
        np.testing.assert_array_equal(call.scenes.position, want.position)
        np.testing.assert_array_equal(call.scenes.quaternion, want.quaternion)
        np.testing.assert_array_equal(call.grasps.position, np.asarray(res.grasp.position)[img, slot])
        np.testing.assert_array_equal(call.grasps.rotation, np.asarray(res.grasp.rotation)[img, slot])
        np.testing.assert_array_equal(call.grasps.width, np.asarray(res.grasp.width)[img, slot])
        np.testing.assert_array_equal(m.stage[idx[img], slot], call.stage)
        np.testing.assert_array_equal(m.success[idx[img], slot], call.stage == STAGE_OK)
        assert (m.stage[idx][~res.found] == -1).all() and not m.success[idx][~res.found].any()
    assert next(it, None) is None, "run_trials was called for a chunk without usable peaks"
    assert ((m.stage >= 0) == m.valid).all() and np.array_equal(m.success, m.valid & (m.stage == STAGE_OK))


# ---------------------------------------------------------------------------------------------- resumption


def test_interrupted_run_resumes_to_the_same_candidates(engine, net, full, tmp_path):
    part = tmp_path / "part"
    first = _mine(engine, net, part, max_chunks=1)
    assert (first["chunks"], first["done"], first["new_chunks"]) == (2, 1, 1)
    missing = chunk_path(part, 1)
    with pytest.raises(GGError, match=re.escape(str(missing)) + ".*missing"):
        load_mined(part, len(engine.records.scene), records_digest=engine.records_digest)
    partial = load_mined(part, len(engine.records.scene), records_digest=engine.records_digest,
                         require_complete=False)
    done = ROWS[:CFG.chunk]
    for name in Mined._fields:
        np.testing.assert_array_equal(getattr(partial, name)[done], getattr(full.mined, name)[done], err_msg=name)
    assert not partial.valid[ROWS[CFG.chunk:]].any() and (partial.stage[ROWS[CFG.chunk:]] == -1).all()
    chunk0 = chunk_path(part, 0).read_bytes()
    rest = _mine(engine, net, part)
    assert (rest["done"], rest["new_chunks"]) == (2, 1)
    assert chunk_path(part, 0).read_bytes() == chunk0  # a finished chunk is never redone
    _assert_mined_equal(load_mined(part, len(engine.records.scene), records_digest=engine.records_digest),
                        full.mined)
    again = _mine(engine, net, part)
    assert (again["done"], again["new_chunks"], again["trials"]) == (2, 0, 0)


# ---------------------------------------------------------------------------------------------- refusals


def test_a_run_with_other_settings_weights_or_records_is_refused(engine, net, full):
    before = _files(full.folder)
    other_params = jax.tree_util.tree_map(lambda a: a * 1.5, net.params)
    cases = [
        (dict(cfg=dataclasses.replace(CFG, k=3)), "config"),
        (dict(cfg=dataclasses.replace(CFG, seed=1)), "config"),
        (dict(records_digest="other records"), "records"),
        (dict(data_digest="other data"), "data"),
        (dict(rows=ROWS[:4]), "rows"),
    ]
    for kw, what in cases:
        with pytest.raises(GGError, match=f"mined candidates made with other settings, inputs or simulator .*{what}"):
            _mine(engine, net, full.folder, **kw)
    with pytest.raises(GGError, match="params"):
        run_mining(net.arch, other_params, engine.records, engine.depth, ROWS, engine.camera, full.folder, cfg=CFG,
                   data_digest=engine.data_digest, records_digest=engine.records_digest, log=_quiet)
    assert _files(full.folder) == before  # nothing written


def test_a_corrupt_chunk_is_named_and_refused_before_any_work(engine, net, full, tmp_path):
    copy = _copy(full.folder, tmp_path / "copy")
    bad = chunk_path(copy, 0)
    bad.write_bytes(bad.read_bytes()[:100])
    chunk_path(copy, 1).unlink()
    with pytest.raises(GGError, match=re.escape(str(bad)) + ".*corrupt"):
        load_mined(copy, len(engine.records.scene), records_digest=engine.records_digest, require_complete=False)
    with pytest.raises(GGError, match=re.escape(str(bad))):
        _mine(engine, net, copy)
    assert not chunk_path(copy, 1).exists()  # refused before mining the missing chunk
    bad.write_bytes(b"\0" * 64)  # not a zip at all
    with pytest.raises(GGError, match=re.escape(str(bad)) + ".*corrupt"):
        load_mined(copy, len(engine.records.scene), records_digest=engine.records_digest, require_complete=False)


def test_a_chunk_of_another_manifest_is_refused(engine, full, tmp_path):
    copy = _copy(full.folder, tmp_path / "copy")
    man = json.loads((copy / "manifest.json").read_text())
    man["config"]["seed"] = 99
    (copy / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(GGError, match=re.escape(str(chunk_path(copy, 0))) + ".*another manifest"):
        load_mined(copy, len(engine.records.scene), records_digest=engine.records_digest)


def test_load_mined_refusals(engine, full, tmp_path, monkeypatch):
    n = len(engine.records.scene)
    with pytest.raises(GGError, match="mined from other records"):
        load_mined(full.folder, n, records_digest="not these records")
    with pytest.raises(GGError, match="not a gg mining folder .*no manifest.json"):
        load_mined(tmp_path, n, records_digest=engine.records_digest)
    with pytest.raises(GGError, match=re.escape(str(chunk_path(full.folder, 0))) + " indexes row 5 of 5 records"):
        load_mined(full.folder, 5, records_digest=engine.records_digest)  # chunk 0 holds row 5
    copy = _copy(full.folder, tmp_path / "copy")
    gone = chunk_path(copy, 1)
    gone.unlink()
    with pytest.raises(GGError, match=re.escape(str(gone)) + ".*missing"):
        load_mined(copy, n, records_digest=engine.records_digest, require_complete=True)
    man = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**man, "format": "gg.mining/0"}))
    with pytest.raises(GGError, match="format"):
        load_mined(copy, n, records_digest=engine.records_digest)
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(GGError, match="manifest.json is unreadable"):
        load_mined(copy, n, records_digest=engine.records_digest)
    import gg.provenance

    monkeypatch.setattr(gg.provenance, "simulator_digest", lambda: "another simulator")
    with pytest.raises(GGError, match="another simulator"):
        load_mined(full.folder, n, records_digest=engine.records_digest)


def test_bad_mining_config_is_refused():
    for kw, field in [(dict(k=0), "k"), (dict(k=1.5), "k"), (dict(chunk=0), "chunk"),
                      (dict(threshold=1.5), "threshold"), (dict(threshold=1.0), "threshold"),
                      (dict(threshold=-0.1), "threshold"), (dict(threshold=float("nan")), "threshold"),
                      (dict(scale_reference_m=-1.0), "scale_reference_m"),
                      (dict(scale_reference_m=float("inf")), "scale_reference_m")]:
        with pytest.raises(GGError, match=f"MiningConfig.{field}"):
            MiningConfig(**kw)
    assert MiningConfig(threshold=0.0, scale_reference_m=0.0).threshold == 0.0  # 0 is allowed for both


# ---------------------------------------------------------------------------------------------- merge


def test_merge_appends_the_mined_slots_after_the_engines(engine, full):
    r = engine.records
    fields = {name: getattr(r, name) for name in ENGINE_FIELDS}
    out = merge_candidates(fields, full.mined)
    n, k = r.row.shape[1], CFG.k
    assert set(out) == set(ENGINE_FIELDS)
    for name in ENGINE_FIELDS:
        assert out[name].shape == (len(r.scene), n + k), name
        assert out[name].dtype == fields[name].dtype, name
        np.testing.assert_array_equal(out[name][:, :n], fields[name], err_msg=name)
        np.testing.assert_array_equal(out[name][:, n:], getattr(full.mined, name).astype(fields[name].dtype),
                                      err_msg=name)
    # The engine field's dtype is kept even when it is not the mined one's.
    # (float16: plain concatenation would promote it to the mined float32.)
    half = merge_candidates({**fields, "row": fields["row"].astype(np.float16)}, full.mined)
    assert half["row"].dtype == np.float16
    np.testing.assert_array_equal(half["row"][:, n:], full.mined.row.astype(np.float16))
    # As experiments/train_weights.py uses it: the training rows' fields with their mined rows.
    sub = merge_candidates({name: a[ROWS] for name, a in fields.items()}, Mined(*(a[ROWS] for a in full.mined)))
    np.testing.assert_array_equal(sub["valid"][:, n:], full.mined.valid[ROWS])
    with pytest.raises(GGError, match="mined candidates cover 5 rows, the records 6"):
        merge_candidates(fields, Mined(*(a[ROWS] for a in full.mined)))
    empty = merge_candidates(fields, no_candidates(len(r.scene), 3))
    assert empty["valid"].shape == (len(r.scene), n + 3) and not empty["valid"][:, n:].any()
    assert not empty["success"][:, n:].any()


def test_merge_weight_repeats_each_mined_verdict_in_the_label_maps(engine, full):
    # weight w: the mined slots appear w times, so a pixel's quality target (the success rate of its covering
    # candidates) counts each mined verdict w times.
    from gg.data.labels import verdict_label_maps
    from gg.nets.verdict_train import candidate_corners

    r = engine.records
    fields = {name: getattr(r, name) for name in ENGINE_FIELDS}
    n, k = r.row.shape[1], CFG.k
    out = merge_candidates(fields, full.mined, weight=3)
    for name in ENGINE_FIELDS:
        assert out[name].shape == (len(r.scene), n + 3 * k), name
        for rep in range(3):
            np.testing.assert_array_equal(out[name][:, n + rep * k:n + (rep + 1) * k],
                                          getattr(full.mined, name).astype(fields[name].dtype), err_msg=name)
    for bad in (0, 1.5, -2):
        with pytest.raises(GGError, match="weight must be an integer >= 1"):
            merge_candidates(fields, full.mined, weight=bad)
    # one mined failure on a pixel that one engine success covers: target 1/2 at weight 1, 1/4 at weight 3
    one = {"row": np.array([[20.0]], np.float32), "col": np.array([[20.0]], np.float32),
           "angle": np.zeros((1, 1), np.float32), "width_px": np.array([[12.0]], np.float32),
           "valid": np.ones((1, 1), bool), "success": np.ones((1, 1), bool)}
    fail = Mined(*(a.copy() for a in (one["row"], one["col"], one["angle"], one["width_px"])),
                 np.ones((1, 1), bool), np.zeros((1, 1), bool), np.zeros((1, 1), np.int8))
    for w, want in ((1, 0.5), (3, 0.25)):
        m = merge_candidates(one, fail, weight=w)
        rects = candidate_corners(m["row"][0], m["col"][0], m["angle"][0], m["width_px"][0])
        q = np.asarray(verdict_label_maps(rects, m["valid"][0], m["success"][0], shape=(40, 40)).quality)
        assert q[20, 20] == pytest.approx(want), w


def test_no_candidates_is_all_empty():
    for n, k in ((4, 3), (0, 2)):
        m = no_candidates(n, k)
        assert isinstance(m, Mined)
        for name, arr in zip(Mined._fields, m):
            assert arr.shape == (n, k), name
        for name in ("row", "col", "angle", "width_px"):
            a = getattr(m, name)
            assert a.dtype == np.float32 and (a == 0).all(), name
        assert m.valid.dtype == bool and not m.valid.any()
        assert m.success.dtype == bool and not m.success.any()
        assert m.stage.dtype == np.int8 and (m.stage == -1).all()
    a, b = no_candidates(2, 2), no_candidates(2, 2)
    a.valid[0, 0] = True
    assert not b.valid.any()  # fresh arrays each call


def test_mine_chunk_with_no_usable_peak_runs_no_trial(engine, net, monkeypatch):
    # A threshold no peak reaches: nothing is simulated and every slot is empty.
    import gg.sim.trials

    def boom(*a, **kw):
        raise AssertionError("run_trials called without a usable peak")

    monkeypatch.setattr(gg.sim.trials, "run_trials", boom)
    r = engine.records
    idx = ROWS[:CFG.chunk]  # a chunk's shape: the network is already compiled for it
    out = mine_chunk(net.arch, net.params, engine.depth[idx], r.pose[idx], r.scenes.take(r.scene[idx]),
                     engine.camera, r.view[idx, 0], jax.random.key(0), dataclasses.replace(CFG, threshold=0.999))
    assert not out["valid"].any() and not out["success"].any() and (out["stage"] == -1).all()
    assert out["valid"].shape == (CFG.chunk, CFG.k) and out["stage"].dtype == np.int8


def _all_succeed(asked: list):
    """A stand-in for gg.sim.trials.run_trials: every grasp succeeds; the positions asked are appended to `asked`."""
    def fake(scenes, grasps, key, backend):
        asked.append(np.asarray(grasps.position))
        return SimpleNamespace(success=np.ones(len(grasps.width), bool), stage=np.zeros(len(grasps.width), np.int8))
    return fake


def test_mine_chunk_runs_the_network_at_each_images_own_scale(engine, net, monkeypatch):
    # scale_reference_m = r: image i is resampled by its own camera distance / r (not one scale for all).
    import gg.sim.trials
    from gg.pipelines import planar_grasps

    monkeypatch.setattr(gg.sim.trials, "run_trials", _all_succeed([]))
    r = engine.records
    idx = ROWS[:CFG.chunk]
    ref = 0.8
    cfg = dataclasses.replace(CFG, scale_reference_m=ref)
    out = mine_chunk(net.arch, net.params, engine.depth[idx], r.pose[idx], r.scenes.take(r.scene[idx]),
                     engine.camera, r.view[idx, 0], jax.random.key(0), cfg)
    scale = np.asarray(r.view[idx, 0], np.float64) / ref
    assert len(np.unique(scale)) > 1  # the fixture's cameras differ, so one shared scale would not pass
    want = planar_grasps(net.arch, net.params, engine.depth[idx], r.pose[idx], engine.camera, k=cfg.k, scale=scale,
                         batch=64, threshold=cfg.threshold, tta=cfg.tta)
    np.testing.assert_array_equal(out["valid"], want.found)
    np.testing.assert_array_equal(out["row"], np.asarray(want.pixels.row, np.float32))
    np.testing.assert_array_equal(out["col"], np.asarray(want.pixels.col, np.float32))


def test_min_height_mines_only_peaks_above_the_table_and_stays_out_of_the_manifest_while_off(engine, net,
                                                                                               monkeypatch):
    import gg.sim.trials
    from gg.mining import config_record
    from gg.pipelines import planar_grasps

    assert "min_height_m" not in config_record(CFG)  # folders made before the field existed still resume
    assert config_record(dataclasses.replace(CFG, min_height_m=0.005))["min_height_m"] == 0.005
    asked = []
    monkeypatch.setattr(gg.sim.trials, "run_trials", _all_succeed(asked))
    r = engine.records
    idx = ROWS[:CFG.chunk]
    unfiltered = planar_grasps(net.arch, net.params, engine.depth[idx], r.pose[idx], engine.camera, k=CFG.k,
                               batch=64, threshold=CFG.threshold, tta=CFG.tta)
    z = np.asarray(unfiltered.grasp.position)[..., 2][unfiltered.found]
    assert len(z) >= 2 and z.min() < z.max()  # the fixture's peaks lie at different heights
    high = float(z.min() + z.max()) / 2  # keeps some peaks, drops others
    cfg = dataclasses.replace(CFG, min_height_m=high)
    out = mine_chunk(net.arch, net.params, engine.depth[idx], r.pose[idx], r.scenes.take(r.scene[idx]),
                     engine.camera, r.view[idx, 0], jax.random.key(0), cfg)
    want = planar_grasps(net.arch, net.params, engine.depth[idx], r.pose[idx], engine.camera, k=cfg.k, batch=64,
                         threshold=cfg.threshold, tta=cfg.tta, min_height_m=high)
    np.testing.assert_array_equal(out["valid"], want.found)
    assert 0 < out["valid"].sum() < unfiltered.found.sum()
    assert (np.concatenate(asked)[:, 2] >= high).all()  # no simulated grasp point below the height
    with pytest.raises(GGError, match="min_height_m"):
        MiningConfig(min_height_m=-0.01)
