"""On-policy candidates: a network's own top-k grasps on a data-engine set, simulated and kept as labels.

The data engine labels each image with antipodal candidates (`gg.sim.datagen`). A network
trained on them still ranks some grasps high that fail, and the engine's candidates seldom
lie exactly where its peaks are. Mining runs the network on the engine's images, simulates its
top-k usable peaks in their scenes (MuJoCo C, as the engine's verdicts), and stores those
peaks with their verdicts as extra candidates of the same images. Training on the union
(`merge_candidates`) puts verdicts where the network's mass is: a failed peak lowers the
quality target there, a successful one confirms it.

A mining folder:

- `manifest.json`: the format, the engine folder's manifest digest and records digest, the
  network's params digest (`gg.rundir.tree_digest`) and `MiningConfig`. A run into a folder made
  from other records, weights or settings is refused.
- `chunks/rows{c:05d}.npz`: record rows [c·chunk, (c+1)·chunk) of the mined rows (ordered by camera
  distance when the network runs resampled, so that a chunk's images share few input sizes), their k peaks
  (row, col, angle, width_px: pixels of the rendered image, radians; `gg.types.PixelGrasps`),
  `valid` (the peak was usable and was simulated), `success` and `stage` (`gg.sim.trials`).
  Each chunk is written atomically and is the unit of resumption; chunk c draws its trial key
  from `fold_in(key(seed), c)`, so a resumed run gives the same verdicts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.rundir import claim_manifest, fingerprint, read_npz_chunk
from gg.types import GGError, Grasp6D

FORMAT = "gg.mining/1"
_FIELDS = ("rows", "row", "col", "angle", "width_px", "valid", "success", "stage")


@dataclasses.dataclass(frozen=True)
class MiningConfig:
    """How the network's peaks are found and simulated (every field changes the verdicts).

    k: peaks per image (`gg.pipelines.planar_grasps`, quality order).
    scale_reference_m: 0 = run on the images as rendered; r > 0 = resampled by camera distance / r
      (`gg.nets.scale`), as the shipped networks run.
    threshold, tta: `gg.nets.predict_grasp`'s quality threshold and test-time augmentation.
    chunk: record rows per chunk. seed: trial keys. backend: `gg.sim.trials.run_trials` backend.
    min_height_m: 0 = off; else a peak is usable only if its grasp point lies this high above the table
      (`planar_grasps(min_height_m=...)`): peaks on the bare table add nothing, their label is 0 already.
    """

    k: int = 5
    scale_reference_m: float = 1.0
    threshold: float = 0.2
    tta: bool = True
    chunk: int = 200
    seed: int = 0
    backend: str = "c"
    min_height_m: float = 0.0

    def __post_init__(self):
        for name in ("k", "chunk"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise GGError(f"MiningConfig.{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if not (np.isfinite(self.scale_reference_m) and self.scale_reference_m >= 0):
            raise GGError(f"MiningConfig.scale_reference_m must be 0 (off) or > 0 m, got {self.scale_reference_m}")
        if not (np.isfinite(self.min_height_m) and self.min_height_m >= 0):
            raise GGError(f"MiningConfig.min_height_m must be 0 (off) or > 0 m, got {self.min_height_m}")
        if not (np.isfinite(self.threshold) and 0 <= self.threshold < 1):
            raise GGError(f"MiningConfig.threshold must be in [0, 1), got {self.threshold}")


class Mined(NamedTuple):
    """Mined candidates aligned to a record set: (S, k) fields, all False / zero on rows not mined.

    row, col, angle, width_px: float32 pixels / radians. valid, success: bool. stage: int8, -1 if not run.
    """

    row: np.ndarray
    col: np.ndarray
    angle: np.ndarray
    width_px: np.ndarray
    valid: np.ndarray
    success: np.ndarray
    stage: np.ndarray


def no_candidates(n: int, k: int) -> Mined:
    """`Mined` for n rows of k empty slots (nothing mined there)."""
    z = lambda dtype: np.zeros((n, k), dtype)  # noqa: E731
    return Mined(z(np.float32), z(np.float32), z(np.float32), z(np.float32), z(bool), z(bool),
                 np.full((n, k), -1, np.int8))


def config_record(cfg: MiningConfig) -> dict:
    """`cfg` as stored in a manifest or a run's identity: its fields, min_height_m left out while off (so
    that folders made before it existed still resume)."""
    config = dataclasses.asdict(cfg)
    if not cfg.min_height_m:
        del config["min_height_m"]
    return config


def mining_manifest(cfg: MiningConfig, *, data_digest: str, records_digest: str, params_digest: str,
                    rows: np.ndarray) -> dict:
    """The manifest of a mining run (compared with `==` on resume)."""
    from gg.provenance import simulator_digest  # pylint: disable=import-outside-toplevel

    rows = np.asarray(rows, np.int64)
    return {"format": FORMAT, "config": config_record(cfg), "data": data_digest, "records": records_digest,
            "params": params_digest, "simulator": simulator_digest(), "rows": len(rows),
            "rows_sha256": hashlib.sha256(rows.tobytes()).hexdigest()}


def chunk_path(folder: Path, c: int) -> Path:
    return Path(folder) / "chunks" / f"rows{c:05d}.npz"


def read_chunk(path: Path, digest: str) -> dict:
    """A chunk's arrays; GGError naming the file if it is corrupt or from another manifest."""
    return read_npz_chunk(path, _FIELDS, digest, rerun="the mining")


def mine_chunk(arch, params, depth_m: np.ndarray, poses: np.ndarray, scenes, camera, distance_m: np.ndarray,
               key: jax.Array, cfg: MiningConfig) -> dict:
    """The network's top-k usable peaks on M images and their trial verdicts.

    Args:
      arch, params: the network. depth_m: (M, H, W) z-depth, metres. poses: (M, 4, 4) camera-to-world.
      scenes: the M images' scenes (`gg.sim.types.Scenes`). camera: the intrinsics.
      distance_m: (M,) camera distances (for `scale_reference_m`). key: the trial key.

    Returns:
      row, col, angle, width_px (M, k) float32; valid, success (M, k) bool; stage (M, k) int8.
      width_px is the opening that was simulated (the prediction clipped to the gripper's range).
    """
    from gg.nets.scale import scale_for_distance  # pylint: disable=import-outside-toplevel
    from gg.pipelines import planar_grasps  # pylint: disable=import-outside-toplevel
    from gg.sim.executors import execute_pixels  # pylint: disable=import-outside-toplevel
    from gg.sim.trials import run_trials  # pylint: disable=import-outside-toplevel

    scale = scale_for_distance(distance_m, cfg.scale_reference_m) if cfg.scale_reference_m else None
    res = planar_grasps(arch, params, depth_m, poses, camera, k=cfg.k, scale=scale, batch=16 if cfg.tta else 64,
                        threshold=cfg.threshold, tta=cfg.tta, min_height_m=cfg.min_height_m or None)
    valid = np.asarray(res.found, bool)
    success = np.zeros(valid.shape, bool)
    stage = np.full(valid.shape, -1, np.int8)
    img, slot = np.nonzero(valid)
    if len(img):
        out = run_trials(scenes.take(img), Grasp6D(*(np.asarray(x)[img, slot] for x in res.grasp)), key,
                         backend=cfg.backend)
        success[img, slot] = np.asarray(out.success, bool)
        stage[img, slot] = np.asarray(out.stage, np.int8)
    px = res.pixels
    # the opening that was simulated, in pixels: planar_grasps clips the metric width to the gripper's range
    m_per_px = np.asarray(execute_pixels(depth_m, poses, px.row, px.col, px.angle, np.ones_like(px.width_px),
                                         camera).width)
    width_px = np.where(valid & (m_per_px > 0), np.asarray(res.grasp.width) / np.where(m_per_px > 0, m_per_px, 1),
                        np.asarray(px.width_px))
    return {"row": np.asarray(px.row, np.float32), "col": np.asarray(px.col, np.float32),
            "angle": np.asarray(px.angle, np.float32), "width_px": width_px.astype(np.float32),
            "valid": valid, "success": success, "stage": stage}


def run_mining(arch, params, records, depth_m: np.ndarray, rows: np.ndarray, camera, folder: str | Path, *,
               cfg: MiningConfig, data_digest: str, records_digest: str, max_chunks: int | None = None,
               log: Callable[[str], None] = print) -> dict:
    """Mine (or continue mining) the record rows `rows` into `folder`; returns a summary.

    Args:
      records: a `gg.sim.datagen.Records`. depth_m: (S, H, W) the records' rendered depth
        (`render_records`). rows: (M,) the record rows to mine (e.g. the training rows).
      data_digest, records_digest: the engine folder's manifest digest and its records' digest,
        so that a mining folder is never read against other records.
      max_chunks: stop after that many new chunks. Safe to kill at any point.
    """
    from gg.rundir import tree_digest  # pylint: disable=import-outside-toplevel

    folder = Path(folder)
    rows = np.asarray(rows, np.int64)
    man = mining_manifest(cfg, data_digest=data_digest, records_digest=records_digest,
                          params_digest=tree_digest(params), rows=rows)
    claim_manifest(folder, man, what="mined candidates")
    digest = fingerprint(man)
    # nearest cameras first: a chunk's images then share few resampled sizes, and each size compiles once
    rows = rows[np.argsort(records.view[rows, 0], kind="stable")] if cfg.scale_reference_m else rows
    plan = list(range(-(-len(rows) // cfg.chunk)))
    for c in plan:
        if chunk_path(folder, c).is_file():
            read_chunk(chunk_path(folder, c), digest)  # refuse corrupt or foreign chunks before any work
    todo = [c for c in plan if not chunk_path(folder, c).is_file()][:max_chunks]
    n_trials = n_ok = 0
    t0 = time.perf_counter()
    for c in todo:
        t1 = time.perf_counter()
        idx = rows[c * cfg.chunk:(c + 1) * cfg.chunk]
        arrays = mine_chunk(arch, params, depth_m[idx], records.pose[idx], records.scenes.take(records.scene[idx]),
                            camera, records.view[idx, 0], jax.random.fold_in(jax.random.key(cfg.seed), c), cfg)
        buf = io.BytesIO()
        np.savez_compressed(buf, digest=np.array(digest), rows=idx, **arrays)
        write_bytes_atomic(chunk_path(folder, c), buf.getvalue())
        t, ok = int(arrays["valid"].sum()), int(arrays["success"].sum())
        n_trials, n_ok = n_trials + t, n_ok + ok
        dt = time.perf_counter() - t1
        log(json.dumps({"chunk": f"rows{c:05d}", "images": len(idx), "trials": t,
                        "success": round(ok / max(t, 1), 4),
                        "top1_success": round(float(arrays["success"][:, 0].mean()), 4),
                        "seconds": round(dt, 1), "trials_per_s": round(t / dt, 1)}))
    done = sum(chunk_path(folder, c).is_file() for c in plan)
    dt = time.perf_counter() - t0
    return {"chunks": len(plan), "done": done, "new_chunks": len(todo), "trials": n_trials,
            "success": n_ok / n_trials if n_trials else None, "seconds": dt,
            "trials_per_s": n_trials / dt if dt > 0 and n_trials else None}


def load_mined(folder: str | Path, n_records: int, *, records_digest: str, require_complete: bool = True) -> Mined:
    """A mining folder's candidates aligned to the `n_records` rows of the records it was mined from.

    Raises:
      GGError: no mining folder, mined from other records (`records_digest` differs), a corrupt
        chunk, or (require_complete) a missing chunk.
    """
    folder = Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise GGError(f"{folder} is not a gg mining folder (no manifest.json); make one with "
                      "experiments/train_weights.py (mine_from=...)")
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise GGError(f"{path} is unreadable ({e}); mine again into a new folder") from None
    if man.get("format") != FORMAT:
        raise GGError(f"{path}: format {man.get('format')!r}, this gg reads {FORMAT!r}")
    if man.get("records") != records_digest:
        raise GGError(f"{folder} was mined from other records than these; mine them again")
    from gg.provenance import simulator_digest  # pylint: disable=import-outside-toplevel
    if man.get("simulator") != simulator_digest():
        raise GGError(f"{folder} was simulated by another simulator ({man.get('simulator')!r}); its verdicts "
                      "do not hold for this code: mine again")
    digest = fingerprint(man)
    out = no_candidates(n_records, int(man["config"]["k"]))
    n_chunks = -(-int(man["rows"]) // int(man["config"]["chunk"]))
    for c in range(n_chunks):
        cp = chunk_path(folder, c)
        if not cp.is_file():
            if require_complete:
                raise GGError(f"mining chunk {cp} is missing; rerun the mining to finish it")
            continue
        z = read_chunk(cp, digest)
        if z["rows"].size and z["rows"].max() >= n_records:
            raise GGError(f"mining chunk {cp} indexes row {z['rows'].max()} of {n_records} records")
        for name, arr in zip(Mined._fields, out):
            arr[z["rows"]] = z[name]
    return out


def merge_candidates(fields: dict, mined: Mined, *, weight: int = 1) -> dict:
    """The engine's (S, N) candidate fields with the mined (S, k) ones appended, each `weight` times:
    (S, N + weight·k) each.

    fields: {"row", "col", "angle", "width_px", "valid", "success"} (S, N) arrays.
    weight: how many candidates a mined verdict counts as in the label maps (a pixel's quality target is
      the success rate of the candidates covering it, `gg.data.labels.verdict_label_maps`).
    """
    if mined.valid.shape[0] != fields["valid"].shape[0]:
        raise GGError(f"mined candidates cover {mined.valid.shape[0]} rows, the records {fields['valid'].shape[0]}")
    if int(weight) != weight or weight < 1:
        raise GGError(f"merge_candidates: weight must be an integer >= 1, got {weight!r}")
    out = {}
    for k in ("row", "col", "angle", "width_px", "valid", "success"):
        a = np.asarray(fields[k])
        m = np.tile(np.asarray(getattr(mined, k)).astype(a.dtype), (1, int(weight)))
        out[k] = np.concatenate([a, m], axis=1)
    return out
