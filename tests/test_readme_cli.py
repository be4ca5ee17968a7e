"""The README's "Command line" block runs exactly as written, line by line, on the shipped samples.

Each command line of the ```bash block under "## Command line" runs verbatim with bash
(`set -euo pipefail`) in one fresh, empty working folder, in order (the first line copies the
samples there, the later ones read what the earlier ones wrote), with the checkout first on the
Python path. A line that fails fails the test with its stderr; the outputs the block promises are
then checked. On 2 CPU cores the block takes about 2.5 minutes (the search line about one).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
LINE_TIMEOUT_S = 600
README_MAX_BYTES = 10_000

# What the block must leave behind (the paths it names).
OUTPUTS = ("samples/nadir_300_a.png", "samples/cornell/01/pcd0100cpos.txt", "overlay.png", "grasps.json",
           "views.png", "gg_demo/demo.png", "cornell.h5", "runs/ggcnn/best.msgpack", "runs/search/index.json",
           "ggcnn_plus.onnx")


def command_block(markdown: str, heading: str = "## Command line") -> str:
    """The body of the first ```bash block after `heading` (before the next heading)."""
    rest = markdown[markdown.index(heading + "\n") + len(heading):]
    m = re.search(r"^```bash[^\n]*\n(.*?)^```[ \t]*$", rest, re.M | re.S)
    if m is None or re.search(r"^#{1,6} ", rest[: m.start()], re.M):  # none before the next heading
        raise ValueError(f"no ```bash block under {heading!r}")
    return m.group(1)


def command_lines(block: str) -> list[str]:
    """The commands of a bash block: blank and comment-only lines dropped, backslash continuations joined."""
    out, pending = [], ""
    for line in block.splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        out.append(pending + line)
        pending = ""
    if pending:
        out.append(pending)
    return out


def test_command_block_helpers():
    text = ("# x\n```bash\nnot this\n```\n## Command line\n\n```bash\ngg a  # c\n\n# only\ngg b \\\n  --c\n```\n"
            "## Next\n")
    assert command_block(text) == "gg a  # c\n\n# only\ngg b \\\n  --c\n"
    assert command_lines(command_block(text)) == ["gg a  # c", "gg b    --c"]
    with pytest.raises(ValueError, match="no ```bash block"):
        command_block("## Command line\ntext\n## Other\n```bash\ngg\n```\n")


def test_readme_size_and_command_block_uses_only_shipped_inputs():
    assert len(README.read_bytes()) <= README_MAX_BYTES
    lines = command_lines(command_block(README.read_text(encoding="utf-8")))
    assert lines[0].startswith("gg samples --copy samples")
    assert all(line.startswith("gg ") for line in lines), lines
    assert not any("path/to" in line for line in lines), "a README command needs a file gg does not ship"


def _gg_shell(env: dict) -> str:
    """Bash prelude making `gg` this interpreter's: its console script when beside it, else `python -m gg.cli`."""
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    if shutil.which("gg", path=bindir):
        return ""
    return f'gg() {{ {shlex.quote(sys.executable)} -m gg.cli "$@"; }}\n'


@pytest.mark.slow
def test_readme_command_block_runs_as_written(tmp_path):
    pytest.importorskip("mujoco", reason="`gg demo` needs the simulator: pip install -e '.[sim]' (in [dev])")
    pytest.importorskip("jax2onnx", reason="`gg export onnx` needs pip install -e '.[onnx]' (in [dev])")
    pytest.importorskip("onnxruntime", reason="`gg export onnx` needs pip install -e '.[onnx]' (in [dev])")
    lines = command_lines(command_block(README.read_text(encoding="utf-8")))
    work = tmp_path / "cwd"
    work.mkdir()
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg",
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    prelude = "set -euo pipefail\n" + _gg_shell(env)
    times = []
    for line in lines:
        t0 = time.perf_counter()
        proc = subprocess.run(["bash", "-c", prelude + line + "\n"], cwd=work, env=env, capture_output=True,
                              text=True, timeout=LINE_TIMEOUT_S)
        times.append((time.perf_counter() - t0, line))
        assert proc.returncode == 0, (f"README line exited {proc.returncode}: {line}\n--- stderr ---\n"
                                      f"{proc.stderr[-4000:]}\n--- stdout ---\n{proc.stdout[-2000:]}")
    print("\n".join(f"{t:6.1f} s  {line}" for t, line in times))
    missing = [p for p in OUTPUTS if not (work / p).is_file()]
    assert not missing, f"the README block did not write {missing}"
    grasps = json.loads((work / "grasps.json").read_text())
    assert grasps["grasps"], grasps
    for png in ("overlay.png", "views.png"):
        assert (work / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from gg.data import read_dataset

    ds = read_dataset(work / "cornell.h5")
    assert ds.depth.shape[1:] == (300, 300) and ds.rect_valid.any(axis=1).all()
    assert len(list((work / "runs" / "search").glob("*.msgpack"))) >= 2  # the start model and its children
