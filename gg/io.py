"""Low-level file output shared by every writer in gg (results, checkpoints, datasets, run folders)."""

from __future__ import annotations

import os
import secrets
import tempfile
import time
from pathlib import Path


def unique_tmp(path: str | Path) -> Path:
    """A temporary name next to `path` that no other writer uses: hidden, with this process's id, the
    time in ns and a random token, and `path`'s suffix (so that writers choosing a format by suffix,
    e.g. matplotlib's savefig, still do). Write it, then `os.replace` it onto `path`."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{time.time_ns()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` via a temporary file in the same folder and `os.replace`.

    A reader (or a resumed run) sees either the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file should read like any other
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
