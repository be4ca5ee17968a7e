"""Golden trials: a fixed handful of MuJoCo C trials whose results pin the simulator's behaviour.

The golden file (JSON, `tests/data/golden_trials.json` in the source tree) holds everything a
rerun needs apart from the code: the objects (train-split names with their mesh hashes), the
scene poses, the grasps (world frame, metres), the key, the backend, and every `TrialResults`
field of every trial, together with `gg.provenance.simulator_digest()` of the code that made
them. Positions are float32 values written as decimal float64, which round-trip exactly, so a
rerun can be compared bit for bit (`compare`); the trials are rerun as the one batch they were
made in, since XLA's vectorised summary can differ in the last bit with another batch size.
`gg.sim.restamp` uses the rerun as its proof that a change of simulator digest left the
physics as it was.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from gg.types import GGError

FORMAT = "gg.sim.golden/1"
GOLDEN_PATH = Path(__file__).resolve().parents[2] / "tests" / "data" / "golden_trials.json"


def load(path: str | Path = GOLDEN_PATH) -> dict:
    """The golden file at `path` as a dict; GGError if missing or of another format."""
    path = Path(path)
    try:
        golden = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise GGError(f"cannot read the golden trials {path} ({e}); pass the repository's "
                      "tests/data/golden_trials.json") from None
    if golden.get("format") != FORMAT:
        raise GGError(f"{path} is not a golden-trials file ({FORMAT}); got format {golden.get('format')!r}")
    return golden


def proven_digests(golden: dict) -> list[str]:
    """Simulator digests whose code reproduced the golden trials bit for bit: the one that made them,
    then each recorded by `record_proof` (in order)."""
    return [golden["simulator"], *(v["simulator"] for v in golden.get("verified", []))]


def record_proof(path: str | Path, golden: dict, digest: str, *, commit: str, date: str) -> dict:
    """`golden` with `digest` added to its "verified" list, written to `path` atomically (a no-op when
    the digest is already proven). Call it only after `compare(golden, rerun(golden))` came back
    empty on the code whose `simulator_digest()` is `digest`."""
    from gg.io import write_bytes_atomic  # pylint: disable=import-outside-toplevel

    if digest in proven_digests(golden):
        return golden
    golden = {**golden, "verified": [*golden.get("verified", []),
                                     {"simulator": digest, "commit": commit, "date": date}]}
    write_bytes_atomic(Path(path), (json.dumps(golden, indent=1) + "\n").encode())
    return golden


def inputs(golden: dict):
    """(scenes, grasps, key) of the golden trials, with the objects reloaded and their mesh hashes checked."""
    from gg.sim.objects import load_objects, random_urdfs_paths  # pylint: disable=import-outside-toplevel
    from gg.sim.types import Scenes  # pylint: disable=import-outside-toplevel
    from gg.types import Grasp6D

    paths = {p.split("/")[-2]: p for p in random_urdfs_paths("all")}
    names = golden["objects"]
    objects = load_objects([paths[n.split("/")[-1]] for n in names])
    for o, n, h in zip(objects, names, golden["mesh_sha256"]):
        if o.mesh_hash != h:
            raise GGError(f"golden object {n} loads with mesh hash {o.mesh_hash}, the golden file has {h}: "
                          "gg.sim.objects changed how it builds meshes, so the golden trials cannot be rerun")
    s = golden["scenes"]
    scenes = Scenes(objects, np.asarray(s["object_index"], np.int64), np.asarray(s["position"], np.float64),
                    np.asarray(s["quaternion"], np.float64), np.asarray(s["seed"], np.int64))
    g = golden["grasps"]
    grasps = Grasp6D(np.asarray(g["position"], np.float32), np.asarray(g["rotation"], np.float32),
                   np.asarray(g["width"], np.float32))
    return scenes, grasps, jax.random.key(int(golden["key"]))


def rerun(golden: dict, **kwargs) -> dict:
    """The golden trials run now with `gg.sim.trials.run_trials` (the golden backend unless `backend=` is
    given); {field: numpy array} of every TrialResults field."""
    from gg.sim.trials import run_trials  # pylint: disable=import-outside-toplevel

    scenes, grasps, key = inputs(golden)
    kwargs.setdefault("backend", golden["backend"])
    res = run_trials(scenes, grasps, key, **kwargs)
    return {f: np.asarray(x) for f, x in res._asdict().items()}


def compare(golden: dict, results: dict, *, atol: float = 0.0) -> list[str]:
    """The fields of `results` that differ from the golden ones (empty: identical).

    Stages and verdicts must be equal; every position field must agree to `atol` metres (0:
    bitwise, the contract on one machine and one mujoco build).
    """
    bad = []
    for f, want in golden["results"].items():
        got = np.asarray(results[f])
        want = np.asarray(want, got.dtype)
        if got.shape != want.shape:
            bad.append(f"{f}: shape {got.shape} != golden {want.shape}")
        elif got.dtype.kind in "biu":
            if not np.array_equal(got, want):
                bad.append(f"{f}: {got.tolist()} != golden {want.tolist()}")
        elif not np.allclose(got, want, rtol=0.0, atol=atol, equal_nan=True):
            bad.append(f"{f}: max |diff| {np.nanmax(np.abs(got - want)):.3g} m > {atol:g} m")
    return bad


def to_json(x) -> list:
    return np.asarray(x).tolist()
