"""The README is the user's guide: its Python blocks run, and the gg names its prose cites exist.

The ```python blocks are one session (the README says so): they are concatenated in order and run
in one fresh interpreter on the CPU, in an empty folder, with the checkout first on the path.
A failing block fails the test with the interpreter's stderr, so a renamed function, field or
argument in a block shows up here. The prose's inline `gg.…` names are not executed; the second
test resolves each of them.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
# The tour renders scenes and runs MuJoCo trials; on 2 busy CPU cores a run takes minutes.
TIMEOUT_S = 1800

_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
_INLINE = re.compile(r"`([^`\n]+)`")
_GG_NAME = re.compile(r"(?<![\w./])gg(?:\.[A-Za-z_]\w*)+")


def python_blocks(markdown: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a Markdown text, in order."""
    return [body for lang, body in _FENCE.findall(markdown) if lang == "python"]


def prose_gg_names(markdown: str) -> list[str]:
    """Dotted `gg.…` names inside inline code spans outside fenced blocks, in order, without repeats."""
    prose = _FENCE.sub("", markdown)
    names = [n for span in _INLINE.findall(prose) for n in _GG_NAME.findall(span)]
    return list(dict.fromkeys(names))


def resolve(dotted: str):
    """The object a dotted name `gg.a.b` names: attributes from the package, importing submodules as needed.

    Raises AttributeError or ImportError when no such object exists.
    """
    parts = dotted.split(".")
    obj = importlib.import_module(parts[0])
    for i, part in enumerate(parts[1:], start=1):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            obj = importlib.import_module(".".join(parts[: i + 1]))
    return obj


def test_python_blocks_parse_helpers():
    text = ("a\n```python\nx = 1\n```\n`gg.nets.apply` and `f(gg.sim.Camera())`, see gg/x.md\n"
            "```bash\ngg.no\n```\n```python\ny = x\n```\n")
    assert python_blocks(text) == ["x = 1\n", "y = x\n"]
    assert prose_gg_names(text) == ["gg.nets.apply", "gg.sim.Camera"]


@pytest.mark.slow
def test_readme_python_blocks_run(tmp_path, request):
    text = README.read_text(encoding="utf-8")
    blocks = python_blocks(text)
    assert blocks, "README.md has no ```python block"
    if any("shared/" in b or "GG_SHARED" in b for b in blocks):
        request.getfixturevalue("shared_weights")  # skips, saying where it looked, without ../shared
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n".join(f"# --- README python block {i + 1}\n{b}" for i, b in enumerate(blocks)),
                      encoding="utf-8")
    work = tmp_path / "cwd"
    work.mkdir()
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, str(script)], cwd=work, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert proc.returncode == 0, (f"README python blocks exited {proc.returncode} (script {script}).\n"
                                  f"--- stderr ---\n{proc.stderr}\n--- stdout ---\n{proc.stdout}")


def test_readme_prose_names_exist():
    names = prose_gg_names(README.read_text(encoding="utf-8"))
    assert names, "README.md cites no gg.… name in its prose"
    missing = []
    for name in names:
        try:
            resolve(name)
        except (AttributeError, ImportError) as e:
            missing.append(f"{name} ({type(e).__name__}: {e})")
    assert not missing, "README.md cites names that do not exist: " + "; ".join(missing)
