"""gg.io: writers use temporary files of their own (issue 23), sweep those of dead writers, and write strict JSON."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from gg.io import unique_tmp, write_bytes_atomic

ROOT = Path(__file__).resolve().parents[1]


def test_unique_tmp_names_differ_per_call_and_keep_the_suffix(tmp_path):
    target = tmp_path / "plot.png"
    names = {unique_tmp(target) for _ in range(50)}
    assert len(names) == 50
    for n in names:
        assert n.parent == tmp_path and n.name.startswith(".plot.png.") and n.suffix == ".png"
        assert f".{os.getpid()}." in n.name
    write_bytes_atomic(tmp_path / "r.json", b"{}")
    assert sorted(os.listdir(tmp_path)) == ["r.json"]  # the temporary was moved into place


# A temporary name written by hand (with_suffix(".tmp"), "x.tmp", x + ".tmp") is the same for every
# process writing the same file; unique ones carry the process id or come from unique_tmp / mkstemp.
_HAND_MADE = re.compile(r"""(\.tmp["']|with_suffix\([^)]*tmp|monotonic_ns\(\)\}|time_ns\(\)\})""")


def test_no_writer_uses_a_fixed_temporary_name():
    offenders = []
    for folder in ("gg", "experiments", "benchmarks", "tools"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if _HAND_MADE.search(line) and "getpid()" not in line and "mkstemp" not in line:
                    offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, "temporary names shared by concurrent writers (use gg.io.unique_tmp):\n" + "\n".join(
        offenders)


def test_a_write_sweeps_the_temporaries_of_dead_writers_only(tmp_path):
    import subprocess
    import sys

    from gg.io import sweep_stale_tmp

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    target = tmp_path / "r.json"
    stale = tmp_path / f".r.json.{dead}.123.abcd.tmp.json"  # a writer killed before its os.replace
    live = unique_tmp(target)  # this process's: a writer still at work
    other = tmp_path / ".r.json.x1y2.tmp"  # not a unique_tmp name: never ours to delete
    sibling = tmp_path / f".q.json.{dead}.123.abcd.tmp.json"  # another file's temporary
    for f in (stale, live, other, sibling):
        f.write_bytes(b"half")
    write_bytes_atomic(target, b"{}")
    assert target.read_bytes() == b"{}"
    assert not stale.exists() and live.exists() and other.exists() and sibling.exists()
    assert sweep_stale_tmp(target) == []  # nothing left to sweep
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target.name, live.name, other.name, sibling.name])


def test_strict_json_writes_non_finite_numbers_as_null():
    import json

    from gg.io import strict_json

    text = strict_json({"score": float("nan"), "best": [1.0, float("inf")], "name": "NaN"})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in strict JSON")) == {
        "score": None, "best": [1.0, None], "name": "NaN"}
