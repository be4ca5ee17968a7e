"""Low-level file output shared by every writer in gg (results, checkpoints, datasets, run folders)."""

from __future__ import annotations

import glob
import json
import math
import os
import secrets
import time
from pathlib import Path
from typing import Any


def unique_tmp(path: str | Path) -> Path:
    """A temporary name next to `path` that no other writer uses: hidden, with this process's id, the
    time in ns and a random token, and `path`'s suffix (so that writers choosing a format by suffix,
    e.g. matplotlib's savefig, still do). Write it, then `commit_tmp` it onto `path`."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{time.time_ns()}.{secrets.token_hex(4)}.tmp{path.suffix}")


def json_safe(x: Any) -> Any:
    """`x` with every non-finite float (NaN, ±inf) in its dicts, lists and tuples replaced by None, so
    that `json.dumps(..., allow_nan=False)` writes valid JSON (null) instead of NaN / Infinity."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def strict_json(obj: Any, **kw) -> str:
    """`json.dumps(json_safe(obj), allow_nan=False, **kw)`: JSON any strict parser reads."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def sweep_stale_tmp(path: str | Path) -> list[Path]:
    """Delete the temporaries of `path` (`unique_tmp` names) left by writers that died (kill -9, power
    loss) before their `os.replace`; returns what was deleted.

    Rule: a sibling named `.{name}.{pid}.{ns}.{token}.tmp{suffix}` whose process id is not running on
    this machine is stale. A live process's temporary (possibly a concurrent writer's, or a new process
    that reuses the pid) is kept, as is every other file. (Two hosts writing one file on a shared file
    system would see each other's writers as dead: the deleted writer's `os.replace` then fails loudly.)
    """
    path = Path(path)
    gone = []
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp{glob.escape(path.suffix)}"):
        fields = tmp.name[len(path.name) + 2:].split(".")
        if len(fields) < 4 or not fields[0].isdigit() or _pid_alive(int(fields[0])):
            continue
        tmp.unlink(missing_ok=True)
        gone.append(tmp)
    return gone


def commit_tmp(tmp: str | Path, path: str | Path) -> None:
    """`os.replace(tmp, path)` (a finished `unique_tmp` file onto `path`), then `sweep_stale_tmp(path)`."""
    os.replace(tmp, path)
    sweep_stale_tmp(path)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` via a temporary file in the same folder (`unique_tmp`) and `os.replace`,
    then delete temporaries of `path` that dead writers left (`sweep_stale_tmp`).

    A reader (or a resumed run) sees either the old file or the new one, never half of one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = unique_tmp(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # 0o666 & ~umask, as any other file
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        commit_tmp(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
