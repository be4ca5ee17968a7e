"""gg.rundir's resumable-job helpers: a folder's manifest is claimed once and refused when other inputs made it;
a chunk file is read back only if whole and made under the same manifest."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from gg.rundir import claim_manifest, read_npz_chunk
from gg.types import GGError


def test_claim_manifest_writes_then_accepts_the_same_and_names_what_differs(tmp_path):
    folder = tmp_path / "job"
    man = {"format": "x/1", "config": {"k": 5, "seed": 0}, "simulator": "abc"}
    claim_manifest(folder, man, what="things")
    assert json.loads((folder / "manifest.json").read_text()) == man
    claim_manifest(folder, dict(man), what="things")  # the same inputs resume
    with pytest.raises(GGError, match=r"holds things made with other settings.*\(config\.seed, simulator\)"):
        claim_manifest(folder, {**man, "config": {"k": 5, "seed": 1}, "simulator": "def"}, what="things")
    assert json.loads((folder / "manifest.json").read_text()) == man  # a refusal leaves it as it was
    (folder / "manifest.json").write_text("{broken")
    with pytest.raises(GGError, match="manifest.json is unreadable"):
        claim_manifest(folder, man, what="things")


def _npz(path, digest, **arrays):
    buf = io.BytesIO()
    np.savez_compressed(buf, digest=np.array(digest), **arrays)
    path.write_bytes(buf.getvalue())


def test_read_npz_chunk_returns_the_fields_and_refuses_torn_foreign_or_short_files(tmp_path):
    p = tmp_path / "c.npz"
    _npz(p, "d1", a=np.arange(3), b=np.ones(2, bool))
    out = read_npz_chunk(p, ("a", "b"), "d1", rerun="the job")
    assert sorted(out) == ["a", "b"]
    np.testing.assert_array_equal(out["a"], np.arange(3))
    with pytest.raises(GGError, match=r"c\.npz was made with another manifest.*rerun the job"):
        read_npz_chunk(p, ("a", "b"), "d2", rerun="the job")
    with pytest.raises(GGError, match=r"c\.npz is corrupt or incomplete \(KeyError"):
        read_npz_chunk(p, ("a", "missing"), "d1", rerun="the job")
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(GGError, match=r"c\.npz is corrupt or incomplete.*rerun the job"):
        read_npz_chunk(p, ("a", "b"), "d1", rerun="the job")
