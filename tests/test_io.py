"""Writers use temporary files of their own (issue 23): two writers of one file never share a temporary."""

from __future__ import annotations

import os
import re
from pathlib import Path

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
