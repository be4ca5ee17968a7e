"""An experiment's output folder: atomic writes, a fingerprinted cache of finished cells, provenance.

    run = RunDir("results/headline", command="python experiments/headline.py --preset full")
    cell = run.cached("cells/close_ggcnn_00000.json", ident)   # None unless made with `ident`
    if cell is None:
        cell = run.store("cells/close_ggcnn_00000.json", ident, compute())
    run.write_json("headline.json", {**run.provenance(), "cells": ...})

    settings_diff({"k": 5, "net": {"tta": 0}}, {"k": 5, "net": {"tta": 1}})  # ["net.tta"]

- Every file is written by `gg.io.write_bytes_atomic` (a unique temporary file, then
  `os.replace`), so a kill -9 leaves the old file or the new one, never half of one.
- A cached file holds the sha256 of its `ident` (every input that changes the result: weights,
  scenes, simulator, settings); a file made with another ident is recomputed, never reused.
- A run that must refuse, not recompute, a file made with other settings names them with
  `settings_diff`.
- `provenance()` names the command, the git commit (and whether the tree had changes), the
  machine and the date, for the results pages.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import time
from pathlib import Path
from typing import Any

from gg.io import write_bytes_atomic
from gg.types import GGError

__all__ = ["RunDir", "claim_manifest", "fingerprint", "git_commit", "read_npz_chunk", "settings_diff", "tree_digest",
           "write_json"]


def fingerprint(ident: Any) -> str:
    """sha256 of `ident` as canonical JSON (sorted keys)."""
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def settings_diff(old: Any, new: Any, *, prefix: str = "") -> list[str]:
    """Dotted names (after `prefix`) of the entries that differ between two nested settings dicts.

    A key present in one dict only is named at its own depth; a key in both whose values are both
    dicts is compared entry by entry, any other pair of values as a whole. Keys are visited in
    sorted order, depth first. Two unequal values that are not both dicts: [prefix or "settings"].
    """
    if not isinstance(old, dict) or not isinstance(new, dict):
        return [prefix or "settings"] if old != new else []
    out = []
    for k in sorted(set(old) | set(new)):
        name = f"{prefix}.{k}" if prefix else str(k)
        out += settings_diff(old[k], new[k], prefix=name) if k in old and k in new else [name]
    return out


def claim_manifest(folder: str | Path, man: dict, *, what: str) -> None:
    """Write `man` as `folder`/manifest.json (sorted keys), or check it against the one there.

    The manifest of a resumable job holds every input that changes its chunks; a folder made from
    other inputs is refused, never resumed. Raises GGError naming the differing entries
    (`settings_diff`), or the file if it is unreadable; `what` says what the folder holds
    ("a dataset", "mined candidates"), for the message.
    """
    folder = Path(folder)
    path = folder / "manifest.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise GGError(f"{path} is unreadable ({e}); remove the folder or write elsewhere") from None
        if old != man:
            raise GGError(f"{folder} holds {what} made with other settings, inputs or simulator "
                          f"({', '.join(settings_diff(old, man))}); use a new folder, or the same inputs and code "
                          "to resume")
        return
    folder.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, (json.dumps(man, indent=1, sort_keys=True) + "\n").encode())


def read_npz_chunk(path: str | Path, fields: tuple[str, ...], digest: str, *, rerun: str) -> dict:
    """The arrays `fields` of a job's chunk file (.npz with a "digest" entry: its manifest's digest).

    Raises GGError naming the file if it is corrupt, incomplete or made under another manifest;
    `rerun` names the job that regenerates it ("the engine").
    """
    import zipfile  # pylint: disable=import-outside-toplevel

    import numpy as np  # pylint: disable=import-outside-toplevel

    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in (*fields, "digest")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise GGError(f"chunk {path} is corrupt or incomplete ({type(e).__name__}: {e}); delete it and rerun "
                      f"{rerun} to regenerate it") from None
    if str(out.pop("digest")) != digest:
        raise GGError(f"chunk {path} was made with another manifest (settings or simulator); delete it and "
                      f"rerun {rerun}")
    return out


def write_json(path: str | Path, obj: Any, *, indent: int | None = 1, newline: bool = True) -> Path:
    """Write `obj` as JSON (`json.dumps(obj, indent=indent)`, then "\\n" if `newline`) to `path`,
    atomically (`gg.io.write_bytes_atomic`); returns the path."""
    path = Path(path)
    write_bytes_atomic(path, (json.dumps(obj, indent=indent) + ("\n" if newline else "")).encode())
    return path


def tree_digest(tree: Any) -> str:
    """The first 16 hex digits of the sha256 of a pytree's leaves (arrays: dtype, shape and bytes), in
    leaf order: an identity for params or scene arrays inside a cache ident."""
    import jax  # pylint: disable=import-outside-toplevel
    import numpy as np  # pylint: disable=import-outside-toplevel

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(tree):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def git_commit(root: str | Path | None = None, *, exclude: tuple[str, ...] = ()) -> str:
    """The checkout's commit (12 hex digits), with "+changes" when a tracked file differs from it,
    the paths under `exclude` (relative to `root`, e.g. the outputs a run rewrites) not counted;
    "unknown" outside git."""
    root = Path(root or Path(__file__).resolve().parents[1])
    spec = ["--", ".", *(f":(exclude){p}" for p in exclude)] if exclude else []
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", *spec],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


class RunDir:
    """An output folder (created on first use). `command`: how the run was started."""

    def __init__(self, folder: str | Path, *, command: str = ""):
        self.path = Path(folder)
        self.command = command

    def file(self, name: str) -> Path:
        p = self.path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_bytes(self, name: str, data: bytes) -> Path:
        p = self.file(name)
        write_bytes_atomic(p, data)
        return p

    def write_text(self, name: str, text: str) -> Path:
        return self.write_bytes(name, text.encode())

    def write_json(self, name: str, obj: Any, *, indent: int | None = 1) -> Path:
        return write_json(self.file(name), obj, indent=indent)

    def cached(self, name: str, ident: Any) -> dict | None:
        """The stored value of `name` if it was made with `ident`, else None (absent, corrupt or stale)."""
        p = self.path / name
        if not p.is_file():
            return None
        try:
            stored = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if not isinstance(stored, dict) or stored.get("id") != fingerprint(ident):
            return None
        return stored.get("value")

    def store(self, name: str, ident: Any, value: Any) -> Any:
        """Write `value` under `name` with the fingerprint of `ident`; returns `value`."""
        if not isinstance(ident, dict):
            raise GGError("a cache ident must be a dict of the inputs that change the result")
        self.write_json(name, {"id": fingerprint(ident), "ident": ident, "value": value}, indent=None)
        return value

    def provenance(self) -> dict:
        """{"command", "commit", "machine", "date"} of this run."""
        from gg.provenance import machine  # pylint: disable=import-outside-toplevel

        return {"command": self.command, "commit": git_commit(), "machine": machine(),
                "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
