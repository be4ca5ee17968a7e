"""Where a figure came from: the machine and software that produced it (for results and model cards)."""

from __future__ import annotations

import ast
import inspect
import os
import platform
from pathlib import Path

import jax


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (e.g. "AMD EPYC"), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine() -> str:
    """One line naming the CPU, its core count, the GPUs JAX sees (if any) and the JAX version."""
    gpus = [d for d in jax.devices() if d.platform == "gpu"]
    kinds = sorted({d.device_kind for d in gpus})
    gpu = f"; GPU: {len(gpus)}× {', '.join(kinds)}" if gpus else "; no GPU"
    return f"CPU: {cpu_model()} ({os.cpu_count()} cores){gpu}; jax {jax.__version__} ({jax.default_backend()})"


def machine_info() -> dict:
    """The same as a dict, for JSON results."""
    return {"host": platform.node(), "cpu": cpu_model(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "jax": jax.__version__,
            "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()]}


def code_fingerprint(source: str) -> str:
    """The code of a Python module without its comments and docstrings (`ast.dump` of the rest),
    so that editing documentation does not change a digest.

    The same text on every Python from 3.11 on: the empty `type_params` that 3.12 added to
    functions and classes are left out, and 3.13's dump is asked to show empty fields as 3.11's
    does (a GPU image with another Python then computes the same simulator digest).
    """
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
        if "type_params" in node._fields and not getattr(node, "type_params", None):
            delattr(node, "type_params")
    return ast.dump(tree, **({"show_empty": True} if "show_empty" in inspect.signature(ast.dump).parameters else {}))


# gg.sim modules whose code changes a trial's physics or verdict: the trial entry point, the protocol,
# each backend's runner, the models and the MJX colliders (tests/test_provenance.py requires every
# gg.sim module that trials.py imports, or that imports mujoco, to be here or in SIMULATOR_EXEMPT)
SIMULATOR_MODULES = ("gripper", "mjcf", "trials", "colliders", "protocol", "c_runner", "mjx_runner", "warp_runner")
# gg.sim modules that use mujoco or hold trial inputs without changing how a stored trial comes out
SIMULATOR_EXEMPT = {
    "types": "the Grasp6D / Scenes containers",
    "scenes": "makes the resting scenes, which are stored data (a trial reads their poses)",
    "render": "depth images, not trials",
    "pictures": "draws frames of a trial, its verdict is run_trials'",
    "agreement": "the agreement experiments' trial sets (inputs to run_trials) and engine comparisons",
}


def simulator_files() -> list[Path]:
    """Paths of `SIMULATOR_MODULES`, read as files (importing them is not needed)."""
    sim = Path(__file__).resolve().parent / "sim"
    return [sim / f"{m}.py" for m in SIMULATOR_MODULES]


def simulator_digest() -> str:
    """sha256 of the trial simulator's code (every gg.sim module that changes a trial's physics,
    SIMULATOR_MODULES; docstrings and comments left out) and the mujoco version.

    Stored with simulated results so that a rerun recomputes what another simulator made.
    """
    import hashlib  # pylint: disable=import-outside-toplevel

    import mujoco  # pylint: disable=import-outside-toplevel

    src = "".join(code_fingerprint(Path(p).read_text()) for p in simulator_files())
    return hashlib.sha256((src + mujoco.__version__).encode()).hexdigest()
