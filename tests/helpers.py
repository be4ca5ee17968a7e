"""Test data shared by several test files (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def load_script(path: str | Path, name: str | None = None):
    """The Python file at `path` (relative to the repository root) imported as module `name`
    (default: its stem), registered in sys.modules first: dataclasses look their module up by name."""
    path = REPO / path
    if str(path.parent) not in sys.path:  # as `python path` does: the script's folder first (experiments/configs)
        sys.path.insert(0, str(path.parent))
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def box_images(rng: np.random.Generator, n: int, size: int = 64):
    """n depth images (m) of a 0.6 m table with one 0.05 m-high box and one rectangle across it.

    Returns (depth (n, size, size) float32, rects (n, 2, 4, 2) float32 [row, col] corners, valid (n, 2)
    bool); the second rectangle slot is padding. The opening runs along the rows (across the box's
    short side): corners 0 -> 1 along the opening. Same shapes everywhere, so that tests share
    compiled training steps.
    """
    depth = np.full((n, size, size), 0.6, np.float32)
    rects = np.zeros((n, 2, 4, 2), np.float32)
    valid = np.zeros((n, 2), bool)
    for i in range(n):
        r, c = rng.integers(24, 40, size=2)
        depth[i, r - 4:r + 4, c - 10:c + 10] = 0.55
        rects[i, 0] = [[r - 8, c - 3], [r + 8, c - 3], [r + 8, c + 3], [r - 8, c + 3]]
        valid[i, 0] = True
    return depth, rects, valid
