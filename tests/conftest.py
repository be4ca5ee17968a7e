"""Shared test fixtures: where the read-only `shared/` folder beside the checkout lives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GG_SHARED", REPO.parent / "shared"))
WEIGHTS = SHARED / "weights"


@pytest.fixture(scope="session")
def shared_weights() -> Path:
    """The published GG-CNN weights folder; skips the test when ../shared is absent."""
    if not (WEIGHTS / "ggcnn_rss_epoch29.hdf5").is_file():
        pytest.skip(f"published GG-CNN weights not found at {WEIGHTS} (set GG_SHARED to the shared/ folder)")
    return WEIGHTS
