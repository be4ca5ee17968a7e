"""The data engine: records, resumption (kill -9 included), refusal of mismatched state, re-rendering."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gg.sim import datagen
from gg.sim.datagen import EngineConfig, load_records, render_records, run_engine
from gg.types import GGError

TINY_KW = dict(objects=3, scenes_per_object=2, candidates=6, block=2, image_size=96, fov_y_deg=60.0)
TINY = EngineConfig(**TINY_KW)
ROOT = Path(__file__).resolve().parents[2]


def _quiet(msg):
    pass


def _arrays(records):
    return {f: getattr(records, f) for f in datagen._CHUNK_FIELDS}


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("engine") / "full"
    res = run_engine(TINY, folder, progress=False, log=_quiet)
    return folder, res


def test_records_cover_every_object_pass_major(full_run):
    folder, res = full_run
    assert res["chunks"] == res["done"] == 4  # 2 passes × 2 blocks (3 objects, blocks of 2)
    r = load_records(folder, require_complete=True)
    assert len(r.scene) == 6 and sorted(r.scene.tolist()) == list(range(6))
    # Pass 0 holds the first scene of every object.
    assert r.scene[:3].tolist() == [0, 2, 4]
    assert r.valid.any() and (r.success <= r.valid).all()
    assert ((r.stage >= 0) == r.valid).all()  # every simulated candidate has a stage, no other slot does
    assert np.array_equal(r.success, r.valid & (r.stage == 0))
    lo, hi = TINY.distance_m
    assert ((r.view[:, 0] >= lo) & (r.view[:, 0] <= hi)).all()
    assert ((r.view[:, 1] >= 80) & (r.view[:, 1] <= 90)).all()


def test_rendered_depth_is_deterministic_and_candidates_lie_on_objects(full_run):
    folder, _ = full_run
    r = load_records(folder)
    d1 = render_records(r, TINY)
    assert np.array_equal(d1, render_records(r, TINY))  # same call, same bits
    # Another batch size changes XLA's vectorisation: float32 rounding only (1 ulp of 1 m is 1.2e-7 m).
    np.testing.assert_allclose(render_records(r, TINY, batch=4), d1, rtol=0, atol=5e-7)
    for i in range(len(r.scene)):
        v = r.valid[i]
        if not v.any():
            continue
        rr = np.round(r.row[i][v]).astype(int)
        cc = np.round(r.col[i][v]).astype(int)
        ground = np.median(d1[i])  # the object covers a minority of the frame
        assert (d1[i][rr, cc] < ground - 0.004).all()


def test_interrupted_run_resumes_to_the_same_records(full_run, tmp_path):
    folder, _ = full_run
    part = tmp_path / "part"
    first = run_engine(TINY, part, max_chunks=1, progress=False, log=_quiet)
    assert first["done"] == 1
    with pytest.raises(GGError, match="missing"):
        load_records(part, require_complete=True)
    rest = run_engine(TINY, part, progress=False, log=_quiet)
    assert rest["new_chunks"] == 3
    a, b = _arrays(load_records(folder)), _arrays(load_records(part))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_refuses_other_settings_corrupt_chunks_and_other_simulators(full_run, tmp_path, monkeypatch):
    folder, _ = full_run
    with pytest.raises(GGError, match="other settings.*config.candidates"):
        run_engine(EngineConfig(**{**TINY_KW, "candidates": 7}), folder, progress=False, log=_quiet)
    copy = tmp_path / "copy"
    copy.mkdir()
    for p in folder.rglob("*"):
        if p.is_file():
            (copy / p.relative_to(folder)).parent.mkdir(parents=True, exist_ok=True)
            (copy / p.relative_to(folder)).write_bytes(p.read_bytes())
    chunk = sorted((copy / "chunks").glob("*.npz"))[0]
    chunk.write_bytes(chunk.read_bytes()[:100])
    with pytest.raises(GGError, match=f"chunk .*{chunk.name}.* corrupt"):
        load_records(copy)
    with pytest.raises(GGError, match=chunk.name):
        run_engine(TINY, copy, progress=False, log=_quiet)
    import gg.provenance

    monkeypatch.setattr(gg.provenance, "simulator_digest", lambda: "another simulator")
    with pytest.raises(GGError, match="another simulator"):
        load_records(folder)
    with pytest.raises(GGError, match="simulator"):
        run_engine(TINY, folder, progress=False, log=_quiet)


def test_bad_config_and_folder_errors(tmp_path):
    with pytest.raises(GGError, match="candidates"):
        EngineConfig(candidates=0)
    with pytest.raises(GGError, match="distance_m"):
        EngineConfig(distance_m=(2.0, 1.0))
    with pytest.raises(GGError, match="not a gg dataset folder"):
        load_records(tmp_path)


@pytest.mark.slow
def test_kill_9_mid_generation_loses_no_finished_chunk(full_run, tmp_path):
    # A real SIGKILL at a random point after the first chunk landed; the rerun finishes the
    # dataset and the records are bit for bit those of the uninterrupted run.
    folder, _ = full_run
    out = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        from gg.sim.datagen import EngineConfig, run_engine
        cfg = EngineConfig(**{TINY_KW!r})
        run_engine(cfg, {str(out)!r}, progress=False, log=lambda m: None)
    """)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    t0 = time.time()
    while not list((out / "chunks").glob("*.npz")) and time.time() - t0 < 300:
        time.sleep(0.05)
    time.sleep(float(np.random.default_rng().uniform(0, 1.5)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list((out / "chunks").glob("*.npz")))
    assert done_before >= 1
    res = run_engine(TINY, out, progress=False, log=_quiet)
    assert res["done"] == 4 and res["new_chunks"] == 4 - done_before
    a, b = _arrays(load_records(folder)), _arrays(load_records(out))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _named_records(names, object_index, scene):
    """Records-like rows: `scene` indexes scenes of objects `object_index` into a library named `names`."""
    from types import SimpleNamespace

    objects = [SimpleNamespace(name=n) for n in names]
    return SimpleNamespace(scenes=SimpleNamespace(objects=objects, object_index=np.asarray(object_index)),
                           scene=np.asarray(scene))


def test_validation_mask_is_split_rows_validation_rows_without_its_fallback():
    # 4 objects × 2 scenes, rows pass-major; objects 1 and 3 (folder numbers ending in 5) are validation objects.
    r = _named_records(["random_urdfs/003", "random_urdfs/015", "random_urdfs/020", "random_urdfs/025"],
                       [0, 0, 1, 1, 2, 2, 3, 3], [0, 2, 4, 6, 1, 3, 5, 7])
    mask = datagen.validation_mask(r)
    assert mask.dtype == bool and mask.shape == (8,)
    np.testing.assert_array_equal(mask, [False, True, False, True, False, True, False, True])
    for cap in (0, 1, 3, 100):
        train, val = datagen.split_rows(r, cap)
        np.testing.assert_array_equal(val, np.flatnonzero(mask)[:cap])
        np.testing.assert_array_equal(train, np.flatnonzero(~mask))
    # No validation object: the mask is all False; split_rows alone holds out the last object.
    none = _named_records(["random_urdfs/003", "random_urdfs/010"], [0, 1, 1], [2, 0, 1])
    np.testing.assert_array_equal(datagen.validation_mask(none), [False, False, False])
    train, val = datagen.split_rows(none, 100)
    assert train.tolist() == [1] and val.tolist() == [0, 2]
    # Only validation objects: the mask is all True; split_rows again holds out the last object.
    every = _named_records(["random_urdfs/005", "random_urdfs/015"], [0, 1, 1], [2, 0, 1])
    np.testing.assert_array_equal(datagen.validation_mask(every), [True, True, True])
    train, val = datagen.split_rows(every, 100)
    assert train.tolist() == [1] and val.tolist() == [0, 2]


def test_validation_mask_on_engine_records(full_run):
    from gg.sim.objects import is_validation_object

    folder, _ = full_run
    r = load_records(folder)
    want = [is_validation_object(r.scenes.objects[r.scenes.object_index[s]].name) for s in r.scene]
    np.testing.assert_array_equal(datagen.validation_mask(r), want)


def test_engine_set_reads_the_manifest_once_and_caches_the_depth(full_run, tmp_path, monkeypatch):
    folder, _ = full_run
    reads = []
    engine_config = datagen.engine_config

    def counted(f):
        reads.append(f)
        return engine_config(f)

    monkeypatch.setattr(datagen, "engine_config", counted)
    records, man, ecfg, depth, digest = datagen.engine_set(folder, tmp_path / "depth", log=_quiet)
    assert len(reads) == 1
    assert ecfg == TINY and man == engine_config(folder)[0]
    for k, v in _arrays(load_records(folder)).items():
        np.testing.assert_array_equal(getattr(records, k), v, err_msg=k)
    assert digest == datagen.records_digest(records) == (tmp_path / "depth.sha").read_text()
    np.testing.assert_array_equal(depth, render_records(records, TINY))
    again = datagen.engine_set(folder, tmp_path / "depth", log=_quiet)[3]
    np.testing.assert_array_equal(again, depth)
    with pytest.raises(GGError, match="not a gg dataset folder"):
        datagen.engine_set(tmp_path / "nothing", tmp_path / "depth", log=_quiet)
