"""gg.sim.restamp: a data-engine folder moves to the current simulator digest only with proof, keeps
every array bit for bit, is idempotent, and completes after a real kill -9."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import gg.provenance
from gg.sim import datagen, golden, restamp
from gg.sim.datagen import EngineConfig, load_records, run_engine
from gg.types import GGError

TINY = EngineConfig(objects=3, scenes_per_object=2, candidates=6, block=2, image_size=96, fov_y_deg=60.0)
ROOT = Path(__file__).resolve().parents[2]


def _quiet(msg):
    pass


@pytest.fixture(scope="module")
def small_golden(tmp_path_factory):
    """A copy of the repository's golden file (a cut of it would not do: its results hold for its own
    batch), without its "verified" list, so that the current digest is not proven yet; a restamp
    writes its proof into the copy, never into the repository."""
    g = {k: v for k, v in golden.load().items() if k != "verified"}
    path = tmp_path_factory.mktemp("golden") / "golden_trials.json"
    path.write_text(json.dumps(g))
    return path, g


@pytest.fixture(scope="module")
def old_folder(tmp_path_factory, small_golden):
    """A tiny engine folder stamped with the golden's (older) simulator digest."""
    _, g = small_golden
    folder = tmp_path_factory.mktemp("engine") / "old"
    mp = pytest.MonkeyPatch()
    mp.setattr(gg.provenance, "simulator_digest", lambda: g["simulator"])
    try:
        run_engine(TINY, folder, progress=False, log=_quiet)
    finally:
        mp.undo()
    assert gg.provenance.simulator_digest() != g["simulator"]  # the split changed the code, so the digest
    return folder


@pytest.fixture
def folder(old_folder, tmp_path):
    dst = tmp_path / "data"
    shutil.copytree(old_folder, dst)
    return dst


def _chunks(folder: Path) -> dict:
    out = {}
    for p in sorted((folder / "chunks").glob("*.npz")):
        with np.load(p, allow_pickle=False) as z:
            out[p.name] = {k: z[k] for k in z.files}
    return out


def test_old_folder_is_refused_before_and_loads_after(folder, small_golden):
    path, g = small_golden
    with pytest.raises(GGError, match="another simulator"):
        load_records(folder)
    before = _chunks(folder)
    res = restamp.restamp(folder, golden_path=path, log=_quiet)
    assert res["rewritten"] == len(before) == 4 and res["manifest"] == "rewritten"
    r = load_records(folder, require_complete=True)  # the current code accepts it now
    assert len(r.scene) == 6
    after = _chunks(folder)
    man = json.loads((folder / "manifest.json").read_text())
    assert man["simulator"] == gg.provenance.simulator_digest()
    for name, arrays in before.items():
        assert list(after[name]) == list(arrays)  # same arrays, same order
        assert str(after[name]["digest"]) == datagen.manifest_digest(man) != str(arrays["digest"])
        for k, v in arrays.items():
            if k != "digest":
                assert after[name][k].dtype == v.dtype and np.array_equal(after[name][k], v), (name, k)
    # idempotent: a second run finds nothing to do and writes nothing
    stamp = {p: p.stat().st_mtime_ns for p in (folder / "chunks").glob("*.npz")}
    again = restamp.restamp(folder, golden_path=path, log=_quiet)
    assert again["rewritten"] == 0 and again["already"] == 4 and again["manifest"] == "already"
    assert stamp == {p: p.stat().st_mtime_ns for p in (folder / "chunks").glob("*.npz")}


def test_a_restamp_records_its_proof_and_a_proven_digest_restamps_again(folder, small_golden, tmp_path):
    path, g = small_golden
    copy = tmp_path / "golden.json"
    copy.write_text(path.read_text())
    restamp.restamp(folder, golden_path=copy, log=_quiet)
    now = gg.provenance.simulator_digest()
    assert golden.proven_digests(golden.load(copy)) == [g["simulator"], now]
    # A later refactor: the folder (now at `now`) restamps from `now`, proven by the first restamp.
    mp = pytest.MonkeyPatch()
    mp.setattr(gg.provenance, "simulator_digest", lambda: "e" * 64)
    try:
        res = restamp.restamp(folder, golden_path=copy, log=_quiet)
    finally:
        mp.undo()
    assert res["from"] == now and res["to"] == "e" * 64 and res["rewritten"] == 4
    assert golden.proven_digests(golden.load(copy)) == [g["simulator"], now, "e" * 64]
    # without that proof on record, the same folder is refused
    with pytest.raises(GGError, match="no proof its verdicts hold"):
        restamp.restamp(folder, golden_path=path, log=_quiet)


def test_check_only_writes_nothing(folder, small_golden):
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    res = restamp.restamp(folder, golden_path=small_golden[0], check_only=True, log=_quiet)
    assert res["to_rewrite"] == 4 and res["rewritten"] == 0
    assert before == {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_foreign_digest_is_refused(folder, small_golden):
    man = json.loads((folder / "manifest.json").read_text())
    man["simulator"] = "0" * 64
    (folder / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(GGError, match="no proof its verdicts hold"):
        restamp.restamp(folder, golden_path=small_golden[0], log=_quiet)


def test_golden_trials_that_do_not_reproduce_are_no_proof(folder, small_golden, tmp_path):
    _, g = small_golden
    res = dict(g["results"], com_final=[[x + 1e-6 for x in row] for row in g["results"]["com_final"]])
    bad = tmp_path / "bad_golden.json"
    bad.write_text(json.dumps(dict(g, results=res)))
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    with pytest.raises(GGError, match="no longer reproduce.*com_final"):
        restamp.restamp(folder, golden_path=bad, log=_quiet)
    assert before == {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_a_chunk_from_another_manifest_is_refused(folder, small_golden):
    p = sorted((folder / "chunks").glob("*.npz"))[0]
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["digest"] = np.array("f" * 64)
    np.savez_compressed(p, **arrays)
    with pytest.raises(GGError, match="neither this folder"):
        restamp.restamp(folder, golden_path=small_golden[0], log=_quiet)


KILL = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {root!r})
    import gg.sim.restamp as rs
    real, n = rs.write_bytes_atomic, [0]
    def write(path, data):
        real(path, data)
        n[0] += 1
        if n[0] == {after}:
            os.kill(os.getpid(), signal.SIGKILL)
    rs.write_bytes_atomic = write
    rs.restamp({folder!r}, golden_path={golden!r}, log=lambda m: None)
""")


@pytest.mark.parametrize("after", [1, 4])  # killed after the first chunk; after every chunk, before the manifest
def test_kill_9_mid_restamp_then_resume(folder, small_golden, old_folder, after, tmp_path):
    script = tmp_path / "kill.py"
    script.write_text(KILL.format(root=str(ROOT), after=after, folder=str(folder), golden=str(small_golden[0])))
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    man = json.loads((folder / "manifest.json").read_text())
    assert man["simulator"] == small_golden[1]["simulator"]  # the manifest is written last
    with pytest.raises(GGError):
        load_records(folder)  # half-restamped: still refused
    res = restamp.restamp(folder, golden_path=small_golden[0], log=_quiet)
    assert res["already"] == after and res["rewritten"] == 4 - after and res["manifest"] == "rewritten"
    # the same folder as one uninterrupted restamp
    whole = tmp_path / "whole"
    shutil.copytree(old_folder, whole)
    restamp.restamp(whole, golden_path=small_golden[0], log=_quiet)
    assert (whole / "manifest.json").read_bytes() == (folder / "manifest.json").read_bytes()
    a, b = _chunks(whole), _chunks(folder)
    assert a.keys() == b.keys()
    for name in a:
        for k in a[name]:
            assert np.array_equal(a[name][k], b[name][k]), (name, k)


def test_command_line(folder, small_golden):
    proc = subprocess.run([sys.executable, "-m", "gg.sim.restamp", str(folder), "--golden", str(small_golden[0])],
                          cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["rewritten"] == 4
    bad = subprocess.run([sys.executable, "-m", "gg.sim.restamp", str(folder / "nowhere")], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "restamp:" in bad.stderr and "Traceback" not in bad.stderr
