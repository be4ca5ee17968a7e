"""Shared test fixtures: where the read-only `shared/` folder beside the checkout lives.

Strict warnings: a warning attributed to gg's own code (a module named gg or gg.*: its own
`warnings.warn`, a deprecation it triggers in a library, a numpy RuntimeWarning of one of its
operations) fails the test that raised it; expected ones are asserted with `pytest.warns`.
Third-party warnings attributed to third-party code stay warnings.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GG_SHARED", REPO.parent / "shared"))
WEIGHTS = SHARED / "weights"


# The module field of a warning filter is a regex matched at the start of the warning's module name.
GG_WARNINGS_ARE_ERRORS = r"error:::gg(\.|$)"


def pytest_configure(config):
    config.addinivalue_line("filterwarnings", GG_WARNINGS_ARE_ERRORS)


MAX_WORKERS = 4  # each pytest-xdist worker holds its own JAX runtime and compiled programs (1-4 GiB)


def pytest_xdist_auto_num_workers(config):
    """`-n auto` (pyproject's addopts): one worker a core, at most `MAX_WORKERS`."""
    return max(1, min(os.cpu_count() or 1, MAX_WORKERS))


def pytest_collection_modifyitems(session, config, items):
    """Files holding a `slow` test first, the others after, each group in collection order.

    Under `--dist loadfile` a worker takes whole files in this order, so the long files start at the
    beginning of the run, not at its end; files stay contiguous, so module fixtures are built once.
    """
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)


@pytest.fixture(scope="session")
def shared_weights() -> Path:
    """The published GG-CNN weights folder; skips the test when ../shared is absent."""
    if not (WEIGHTS / "ggcnn_rss_epoch29.hdf5").is_file():
        pytest.skip(f"published GG-CNN weights not found at {WEIGHTS} (set GG_SHARED to the shared/ folder)")
    return WEIGHTS


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    One pytest process runs the whole suite; without this, every module's executables stay cached
    until the end and the process grows until an XLA compile late in the run fails for lack of memory.
    """
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
