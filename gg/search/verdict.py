"""Search children trained and scored on simulated verdicts (`gg.nets.verdict_train`), and a
search folder's identity.

- `make_verdict_trainer`: a `gg.search.Trainer` whose `train_fn` runs `epochs` passes of
  `gg.nets.verdict_train.train_epoch` (random crops of the full-frame network input, label maps
  drawn from the simulated candidates' verdicts) from a fresh RMSProp state, or from the given one.
- `make_iou_eval_fn`: validation IoU on held-out-object images: the top-1 grasp of
  `predict_grasp` matches a successful candidate (IoU > 0.25, angle within 30°,
  `gg.data.metrics.grasp_match`), as experiments/train_weights.py measures it.
- `check_identity`: a search folder records what made it (dataset fingerprint, heuristic,
  settings, code version); a resume with anything else is refused, naming what differs.
- `code_version`: a digest of the code of named modules, docstrings and comments excluded.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.nets.arch import Arch
from gg.nets.verdict_train import VerdictData, train_epoch
from gg.search.beam import Trainer
from gg.types import GGError, Params, PRNGKey

__all__ = ["make_verdict_trainer", "make_iou_eval_fn", "check_identity", "code_version", "IDENTITY"]

IDENTITY = "identity.json"


def make_verdict_trainer(data: VerdictData, *, batch_size: int, lr: float, crop: int, max_shift: int,
                         eval_fn: Callable[[Arch, Params], dict] | None = None) -> Trainer:
    """A `Trainer` for `gg.search.beam_search` on verdict data.

    train_fn(arch, params, opt_state, epochs, key): epoch e (0-based) is
    `train_epoch(..., key=fold_in(key, e))`; `opt_state` None starts a fresh
    `gg.nets.train.make_optimizer(lr)` state (the thesis's recompiled Keras children did).
    Its history is [{"epoch", "train/loss"}] per epoch.

    Args:
      data: training images (`gg.nets.verdict_train.make_verdict_data`), put on the device once.
      batch_size, lr, crop, max_shift: as `train_epoch` (crop a multiple of 12).
      eval_fn: `(arch, params) -> metrics` (e.g. `make_iou_eval_fn`), or None.

    Raises:
      GGError: a crop or batch size that `train_epoch` would refuse (checked now, not at the
        first child).
    """
    from gg.nets.train import make_optimizer  # pylint: disable=import-outside-toplevel

    n, h, w = data.x.shape
    if int(batch_size) != batch_size or not 1 <= batch_size <= n:
        raise GGError(f"batch_size must be an integer in [1, {n}] (the training images), got {batch_size!r}")
    if int(crop) != crop or crop % 12 or not 12 <= crop <= min(h, w):
        raise GGError(f"crop must be a multiple of 12 that fits the {h}×{w} images, got {crop!r}")
    data = VerdictData(*(jax.device_put(a) for a in data))
    opt = make_optimizer(lr)

    def train_fn(arch, params, opt_state, epochs, key):
        if opt_state is None:
            opt_state = opt.init(params)
        history = []
        for e in range(int(epochs)):
            params, opt_state, loss = train_epoch(arch, params, opt_state, data, jax.random.fold_in(key, e),
                                                  batch_size=int(batch_size), lr=float(lr), crop=int(crop),
                                                  max_shift=int(max_shift))
            if not np.isfinite(loss):
                raise GGError(f"training {arch} diverged at epoch {e + 1}: loss {loss}")
            history.append({"epoch": e + 1, "train/loss": float(loss)})
        return params, opt_state, history

    return Trainer(train_fn, eval_fn, None)


def make_iou_eval_fn(depth_m: np.ndarray, gt_corners: np.ndarray, gt_ok: np.ndarray, *,
                     batch: int = 50) -> Callable[[Arch, Params], dict]:
    """Validation IoU of the top-1 grasp on fixed images (higher is better).

    Args:
      depth_m: (V, H, W) float32 z-depth of the validation images, metres (held-out objects).
      gt_corners: (V, R, 4, 2) float32 candidate rectangles, [row, col] pixels
        (`gg.nets.verdict_train.candidate_corners`).
      gt_ok: (V, R) bool, the candidates that succeeded in simulation (the only ones a
        prediction may match).
      batch: images per `predict_grasp` call (the last is padded: one compilation per arch).

    Returns:
      eval_fn(arch, params) -> {"val/iou": fraction of images whose top-1 grasp matches,
      "val/no_peak": images without a peak above the threshold}.
    """
    from gg.data.metrics import grasp_match_batch  # pylint: disable=import-outside-toplevel
    from gg.data.rect import grasps_to_corners  # pylint: disable=import-outside-toplevel
    from gg.nets.postprocess import predict_grasp  # pylint: disable=import-outside-toplevel

    depth_m = np.asarray(depth_m, np.float32)
    v = depth_m.shape[0]
    if depth_m.ndim != 3 or v == 0 or gt_corners.shape[:1] != (v,) or np.shape(gt_ok) != gt_corners.shape[:2]:
        raise GGError(f"need depth (V, H, W), corners (V, R, 4, 2) and ok (V, R) with V >= 1; got "
                      f"{depth_m.shape}, {np.shape(gt_corners)}, {np.shape(gt_ok)}")
    size = int(min(batch, v))

    def eval_fn(arch: Arch, params: Params) -> dict:
        hits, no_peak = [], 0
        for s in range(0, v, size):
            idx = np.minimum(np.arange(s, s + size), v - 1)
            g = predict_grasp(arch, params, depth_m[idx], k=1)
            m = min(size, v - s)
            hit = grasp_match_batch(grasps_to_corners(g), gt_corners[idx], gt_ok[idx], pred_valid=g.valid)
            hits.append(np.asarray(hit)[:m])
            no_peak += int((~np.asarray(g.valid)[:m, 0]).sum())
        return {"val/iou": float(np.concatenate(hits).mean()), "val/no_peak": no_peak}

    return eval_fn


def code_version(modules: Sequence[str]) -> str:
    """sha256 (16 hex) of the named modules' code ("gg.search.beam", ...), docstrings and comments
    excluded (`gg.provenance.code_fingerprint`), so that a documentation edit keeps a state valid."""
    import importlib.util  # pylint: disable=import-outside-toplevel

    from gg.provenance import code_fingerprint  # pylint: disable=import-outside-toplevel

    h = hashlib.sha256()
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise GGError(f"no module {name!r} to fingerprint")
        h.update(name.encode())
        h.update(code_fingerprint(Path(spec.origin).read_text()).encode())
    return h.hexdigest()[:16]


def _short(x: Any) -> str:
    s = json.dumps(x, sort_keys=True, default=str)
    return s if len(s) <= 80 else s[:77] + "..."


def check_identity(folder: str | Path, ident: Mapping[str, Any]) -> dict:
    """Record `ident` in `folder/identity.json`, or refuse a folder made with another one.

    Args:
      folder: a search folder (created if absent).
      ident: {"dataset": ..., "heuristic": ..., "settings": ..., "code": ..., ...}, JSON-able:
        every input that changes the search's nodes.

    Returns:
      the identity as stored (JSON-normalised).

    Raises:
      GGError: the folder holds a search whose identity differs; the message names each
        differing key with its stored and current value.
    """
    folder = Path(folder)
    now = json.loads(json.dumps(dict(ident), sort_keys=True, default=str))
    path = folder / IDENTITY
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise GGError(f"{path} is corrupt ({e}); move the folder away to start a new search") from None
        diff = sorted(k for k in set(stored) | set(now) if stored.get(k) != now.get(k))
        if diff:
            what = "; ".join(f"{k}: stored {_short(stored.get(k))}, now {_short(now.get(k))}" for k in diff)
            raise GGError(f"{folder} holds a search made with another {', '.join(diff)} ({what}); "
                          "use a new folder, or the same inputs to resume")
        return stored
    folder.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, (json.dumps(now, indent=1, sort_keys=True) + "\n").encode())
    return now


def fold_key(seed: int, *tags: int) -> PRNGKey:
    """`fold_in(key(seed), t0, t1, ...)`: one named stream per use of a seed."""
    key = jax.random.key(seed)
    for t in tags:
        key = jax.random.fold_in(key, t)
    return key
