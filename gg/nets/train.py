"""Training: summed per-head MSE, RMSProp, jitted steps, validation IoU, resumable runs.

As the Keras original (docs/original_code.md §2.1): the loss is the pixel-wise MSE of each of
the four heads summed with equal weights, the optimizer RMSProp with the Keras defaults
recorded in the RSS weights file (lr 1e-3, rho 0.9, eps 1e-8 added outside the square
root), batch size 4.

Two levels of API:
- `fit` / `evaluate`: in-process, no files (the beam search trains many children with them).
- `train(config)`: a full run from an HDF5 dataset with one checkpoint per epoch in
  `config.out_dir`, from a fresh init or from given weights (`TrainConfig.init_from`:
  fine-tuning); rerunning it after an interruption resumes from the last checkpoint and ends
  with the same params as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gg.nets.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from gg.checks import as_float, as_int
from gg.data.augment import augment as augment_example
from gg.data.h5 import read_dataset
from gg.data.labels import make_training_batch
from gg.data.metrics import grasp_match_batch
from gg.data.rect import grasps_to_corners
from gg.nets.arch import ARCHS, Arch, check_params, get_arch, init
from gg.nets.arch import apply
from gg.nets.postprocess import predict_grasp
from gg.rundir import tree_digest
from gg.types import GGError, GraspMaps, Params, PRNGKey

HEADS = GraspMaps._fields  # quality, cos2, sin2, width
LAST = "last.msgpack"
BEST = "best.msgpack"


class Data(NamedTuple):
    """An in-memory grasp dataset.

    depth: (N, H, W) float32, metres (holes as 0 or NaN are filled by the label pipeline).
    rects: (N, R, 4, 2) float32 ground-truth rectangle corners, pixels (gg.data.rect convention).
    rect_valid: (N, R) bool, False for padding rectangles.
    """

    depth: jax.Array
    rects: jax.Array
    rect_valid: jax.Array


def as_data(data: Any) -> Data:
    """Coerce a dataset (anything with `.depth`, `.rects`, `.rect_valid`, or such a triple) to `Data`.

    Raises:
      GGError: wrong ranks or mismatched leading sizes.
    """
    if isinstance(data, tuple) and len(data) == 3:
        depth, rects, valid = data
    else:
        try:
            depth, rects, valid = data.depth, data.rects, data.rect_valid
        except AttributeError:
            raise GGError(f"expected a dataset with depth, rects, rect_valid; got {type(data).__name__}") from None
    # jnp.asarray keeps arrays already on the device as they are (no host round trip).
    depth, rects, valid = jnp.asarray(depth, jnp.float32), jnp.asarray(rects, jnp.float32), jnp.asarray(valid, bool)
    if depth.ndim != 3:
        raise GGError(f"dataset depth must be (N, H, W), got shape {depth.shape}")
    if rects.ndim != 4 or rects.shape[2:] != (4, 2):
        raise GGError(f"dataset rects must be (N, R, 4, 2), got shape {rects.shape}")
    if valid.shape != rects.shape[:2] or rects.shape[0] != depth.shape[0]:
        raise GGError(f"dataset sizes disagree: depth {depth.shape}, rects {rects.shape}, rect_valid {valid.shape}")
    if depth.shape[0] == 0:
        raise GGError("dataset is empty")
    return Data(depth, rects, valid)


_INT_SETTINGS = {"batch_size": 1, "n_grasps": 1, "chunk": 1, "epochs": 0}  # name -> smallest value


def check_settings(**settings) -> dict:
    """Validate the training settings passed by keyword; return them as Python numbers.

    batch_size, n_grasps, chunk: integers >= 1. epochs: an integer >= 0. lr: finite and > 0.
    val_fraction: in [0, 1). Every setting passed is checked (None is not a value of any).

    Raises:
      GGError: naming the first bad setting (or an unknown name).
    """
    out: dict = {}
    for name, v in settings.items():
        if name in _INT_SETTINGS:
            out[name] = as_int(name, v, lo=_INT_SETTINGS[name])
        elif name == "lr":
            out[name] = as_float("lr (learning rate)", v)
            if out[name] <= 0:
                raise GGError(f"lr (learning rate) must be > 0, got {v}")
        elif name == "val_fraction":
            out[name] = as_float("val_fraction", v, lo=0.0)
            if out[name] >= 1:
                raise GGError(f"val_fraction must be in [0, 1) (0 disables validation), got {v}")
        else:
            raise GGError(f"unknown training setting {name!r}")
    return out


# ----------------------------------------------------------------------------- loss and step

def loss_fn(arch: Arch, params: Params, x: jax.Array, targets: GraspMaps) -> tuple[jax.Array, dict]:
    """Summed pixel-wise MSE of the four heads (docs/original_code.md §2.1).

    Args:
      arch: the architecture.
      params: its params.
      x: (B, H, W, 1) float32 network input (preprocessed depth, metres).
      targets: GraspMaps of (B, H, W) label maps (quality, cos 2θ, sin 2θ, width/150).

    Returns:
      (loss, {"quality": mse, "cos2": mse, "sin2": mse, "width": mse}), loss the sum of the four.
    """
    pred = apply(arch, params, x)  # = gg.nets.apply, with sub-pixel transposed convs (faster)
    if pred.quality.shape != targets.quality.shape:
        raise GGError(f"network output {pred.quality.shape} does not match label maps {targets.quality.shape} "
                      f"for arch {arch.name or arch}")
    per_head = {name: jnp.mean(jnp.square(p - t)) for name, p, t in zip(HEADS, pred, targets)}
    return sum(per_head.values()), per_head


def make_optimizer(lr: float = 1e-3) -> optax.GradientTransformation:
    """RMSProp as Keras 2 (rho 0.9, eps 1e-8 outside the square root, zero initial accumulator)."""
    return optax.rmsprop(lr, decay=0.9, eps=1e-8, eps_in_sqrt=False)


def _sgd_step(arch: Arch, opt: optax.GradientTransformation, params: Params, opt_state: Any,
              x: jax.Array, targets: GraspMaps) -> tuple[Params, Any, jax.Array]:
    (loss, _), grads = jax.value_and_grad(loss_fn, argnums=1, has_aux=True)(arch, params, x, targets)
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss


# Compiled functions are cached per (Arch, settings): the beam search trains many children
# whose architectures repeat, and a cache hit reuses jit's own per-shape executable cache.
@functools.lru_cache(maxsize=128)
def _step_fn(arch: Arch, lr: float):
    return jax.jit(functools.partial(_sgd_step, arch, make_optimizer(lr)))


def train_step(arch: Arch, params: Params, opt_state: Any, x: jax.Array, targets: GraspMaps,
               *, lr: float = 1e-3) -> tuple[Params, Any, jax.Array]:
    """One jitted RMSProp step on one batch.

    Args:
      arch: the architecture (static; one compiled step per arch, lr and shape).
      params, opt_state: current params and `make_optimizer(lr).init(params)`-style state.
      x: (B, H, W, 1) float32 network input.
      targets: GraspMaps of (B, H, W) label maps.

    Returns:
      (params, opt_state, loss before the update).
    """
    return _step_fn(arch, float(lr))(params, opt_state, x, targets)


@functools.lru_cache(maxsize=128)
def _batch_step_fn(arch: Arch, lr: float, augment: bool):
    opt = make_optimizer(lr)

    def step(params, opt_state, data: Data, idx, key, step):
        depth, rects, valid = data.depth[idx], data.rects[idx], data.rect_valid[idx]
        if augment:
            size = min(depth.shape[1:])  # augmentation keeps the dataset's (square) image size
            keys = jax.random.split(jax.random.fold_in(key, step), idx.shape[0])
            aug = jax.vmap(lambda k, d, r, v: augment_example(k, d, r, v, out_size=size))(keys, depth, rects, valid)
            depth, rects, valid = aug.depth, aug.rects, aug.rect_valid
        x, targets = make_training_batch(depth, rects, valid)
        return _sgd_step(arch, opt, params, opt_state, x, targets)

    return jax.jit(step)


@functools.lru_cache(maxsize=32)
def _order_fn(n: int, batch_size: int):
    def order(key):
        n_batches = n // batch_size  # the remainder is dropped; the per-epoch shuffle rotates it
        k_perm, k_aug = jax.random.split(key)
        perm = jax.random.permutation(k_perm, n)[: n_batches * batch_size]
        return perm.reshape(n_batches, batch_size), k_aug

    return jax.jit(order)


def train_epoch(arch: Arch, params: Params, opt_state: Any, data: Data, key: PRNGKey, *,
                batch_size: int = 4, lr: float = 1e-3, augment: bool = False,
                progress: Callable[[int, int], None] | None = None) -> tuple[Params, Any, jax.Array]:
    """One shuffled pass over `data`: N // batch_size jitted RMSProp steps.

    The batches are a host loop over one jitted step (gather, optional augmentation, label
    maps, update) rather than a `lax.scan`: on XLA:CPU the convolutions inside a scanned
    loop body are much slower than the same step called from Python (docs/simulator.md,
    "Speed of the networks and pipelines"), and dispatch stays asynchronous, so nothing waits
    on the host.

    Args:
      arch, params, opt_state: as `train_step`.
      batch_size: images per step, an integer >= 1 and <= N.
      data: `Data` (N images); N // batch_size batches are taken from a permutation drawn
        from `key`, the remainder of the permutation is skipped this epoch.
      key: this epoch's key (callers pass `fold_in(run_key, epoch)`).
      augment: apply `gg.data.augment.augment` per example with keys folded from `key`.
      progress: called as `progress(steps_done, steps)` after each step is dispatched (a bar).

    Returns:
      (params, opt_state, losses (N // batch_size,) per-batch losses before each update).
    """
    batch_size = check_settings(batch_size=batch_size)["batch_size"]
    n = data.depth.shape[0]
    if n < batch_size:
        raise GGError(f"dataset has {n} images, fewer than one batch of {batch_size}; lower batch_size")
    order, k_aug = _order_fn(n, batch_size)(key)
    step_fn = _batch_step_fn(arch, float(lr), bool(augment))
    losses = []
    order = np.asarray(order)
    for i, idx in enumerate(order):
        params, opt_state, loss = step_fn(params, opt_state, data, idx, k_aug, np.int32(i))
        losses.append(loss)
        if progress is not None:
            progress(i + 1, len(order))
    return params, opt_state, jnp.stack(losses)


# ----------------------------------------------------------------------------- evaluation

@functools.lru_cache(maxsize=128)
def _eval_loss_fn(arch: Arch):
    def f(params, depth, rects, valid, weight):
        x, targets = make_training_batch(depth, rects, valid)
        pred = apply(arch, params, x)
        per_image = sum(jnp.mean(jnp.square(p - t), axis=(1, 2)) for p, t in zip(pred, targets))
        return jnp.sum(per_image * weight)
    return jax.jit(f)


@jax.jit
def _matches(grasps, rects, valid):
    # Jitted once here: eagerly, the polygon clipping of the IoU would dispatch hundreds of ops.
    return grasp_match_batch(grasps_to_corners(grasps), rects, valid, pred_valid=grasps.valid)


def _chunks(n: int, size: int) -> Iterator[tuple[np.ndarray, int]]:
    """Fixed-size index chunks (the last padded with its final index) so jit sees one shape."""
    for start in range(0, n, size):
        idx = np.arange(start, min(start + size, n))
        yield np.pad(idx, (0, size - len(idx)), mode="edge"), len(idx)


def evaluate(arch: Arch, params: Params, data: Any, *, n_grasps: int = 1, chunk: int = 16) -> dict[str, float]:
    """Validation metrics without augmentation.

    Args:
      arch, params: the network.
      data: `Data` (or anything `as_data` accepts): depth (N, H, W) metres, rects, rect_valid.
      n_grasps: top-n predictions per image tried against the ground truth (original: 1).
      chunk: images per jitted call (the last chunk is padded, so shapes never change).

    Returns:
      {"val/iou": fraction of images where one of the top-n `predict_grasp` grasps matches a
       ground-truth rectangle (`gg.data.metrics.grasp_match`: IoU > 0.25, angle ≤ 30°),
       "val/loss": mean over images of the summed per-head MSE}.
    """
    checked = check_settings(n_grasps=n_grasps, chunk=chunk)
    n_grasps = checked["n_grasps"]
    data = as_data(data)
    n = data.depth.shape[0]
    chunk = min(checked["chunk"], n)
    loss_f = _eval_loss_fn(arch)
    loss_sum, hits = 0.0, 0
    for idx, m in _chunks(n, chunk):
        depth, rects, valid = data.depth[idx], data.rects[idx], data.rect_valid[idx]
        weight = jnp.asarray(np.arange(chunk) < m, jnp.float32)
        loss_sum += float(loss_f(params, depth, rects, valid, weight))
        grasps = predict_grasp(arch, params, depth, k=n_grasps)
        hits += int(np.sum(np.asarray(_matches(grasps, rects, valid))[:m]))
    return {"val/iou": hits / n, "val/loss": loss_sum / n}


# ----------------------------------------------------------------------------- fit

def _epoch_bar(e: int, epochs: int, steps: int):
    from gg.progress import make_bar  # pylint: disable=import-outside-toplevel

    return make_bar(enabled=True, desc=f"epoch {e + 1}/{epochs}", unit="step", total=steps, leave=False)


def _epochs(arch: Arch, params: Params, opt_state: Any, data: Data, val: Data | None, *, key: PRNGKey,
            start: int, epochs: int, batch_size: int, lr: float, augment: bool,
            n_grasps: int, progress: bool = False) -> Iterator[tuple[Params, Any, dict]]:
    for e in range(start, epochs):
        bar = _epoch_bar(e, epochs, data.depth.shape[0] // batch_size) if progress else None
        params, opt_state, losses = train_epoch(arch, params, opt_state, data, jax.random.fold_in(key, e),
                                                batch_size=batch_size, lr=lr, augment=augment,
                                                progress=None if bar is None else lambda i, n: bar.update(1))
        if bar is not None:
            bar.close()
        metrics = {"epoch": e + 1, "train/loss": float(jnp.mean(losses))}
        if not math.isfinite(metrics["train/loss"]):
            raise GGError(f"training diverged at epoch {e + 1}: loss {metrics['train/loss']}")
        if val is not None:
            metrics.update(evaluate(arch, params, val, n_grasps=n_grasps))
        yield params, opt_state, metrics


def fit(arch: Arch, params: Params, train_data: Any, *, epochs: int, key: PRNGKey, batch_size: int = 4,
        opt_state: Any = None, lr: float = 1e-3, augment: bool = False, val_data: Any = None,
        n_grasps: int = 1) -> tuple[Params, Any, list[dict]]:
    """Train in-process for `epochs` epochs (no files written).

    Args:
      arch, params: the network to train.
      train_data: `Data` or anything `as_data` accepts.
      epochs: number of passes.
      key: run key; epoch e uses `fold_in(key, e)` for its shuffle and augmentation.
      batch_size: images per RMSProp step (original: 4).
      opt_state: optimizer state to continue from; None starts a fresh RMSProp state
        (what the thesis's beam search does for every child).
      lr: learning rate.
      augment: on-the-fly `gg.data.augment` per example.
      val_data: optional validation set; when given each epoch also reports `evaluate`.
      n_grasps: top-n for the validation IoU.

    Returns:
      (params, opt_state, history) with history a list of per-epoch metric dicts
      ({"epoch", "train/loss"} plus "val/iou", "val/loss" when `val_data` is given).

    Raises:
      GGError: params that do not fit arch, bad settings (`check_settings`: batch_size >= 1,
        epochs >= 0, lr > 0, n_grasps >= 1), bad data, fewer images than one batch, or a
        diverged loss.
    """
    check_params(arch, params)
    checked = check_settings(epochs=epochs, batch_size=batch_size, lr=lr, n_grasps=n_grasps)
    epochs, batch_size, lr = checked["epochs"], checked["batch_size"], checked["lr"]
    data = as_data(train_data)
    val = None if val_data is None else as_data(val_data)
    if opt_state is None:
        opt_state = make_optimizer(lr).init(params)
    history = []
    for params, opt_state, metrics in _epochs(arch, params, opt_state, data, val, key=key, start=0,
                                              epochs=epochs, batch_size=batch_size, lr=lr, augment=augment,
                                              n_grasps=n_grasps):
        history.append(metrics)
    return params, opt_state, history


# ----------------------------------------------------------------------------- full runs

@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: `gg train --data D.h5 --arch ggcnn --epochs 50 --out runs/ggcnn`.

    data: HDF5 dataset (gg.data.h5 format); a seeded image-wise permutation puts
        `val_fraction` of its images in the validation set (0 disables validation).
    out_dir: where `last.msgpack` (resume point, with optimizer state) and `best.msgpack`
        (best validation IoU, params only) are written.
    arch: an architecture name (`gg.nets.ARCHS`) or an `Arch` value.
    init_from: "" (the default) starts from `gg.nets.init` with a key drawn from `seed`.
        Otherwise the run starts from these weights (fine-tuning; `load_start_weights`): a model
        name in `INIT_MODELS` ("rss", the published RSS 2018 GG-CNN found as
        `gg.nets.weights.load_model` finds it; "ggcnn", "ggcnn_plus", the shipped weights) or a
        weights file (a gg `.msgpack` checkpoint, or a Keras GG-CNN `.hdf5`/`.h5`). Rule: the
        start weights' architecture must equal `arch` (layers, head kernel and padding; names
        aside). `arch` is never taken from the weights, also when it is left at its default
        "ggcnn": weights of another architecture are refused with a message naming both, so the
        architecture a run trains is always the one its config names. Everything else (the
        validation split, the shuffles, the optimizer starting from a zero state) is as in a
        fresh run with the same seed.
    """

    data: str
    out_dir: str
    arch: str | Arch = "ggcnn"
    epochs: int = 50
    seed: int = 0
    batch_size: int = 4
    lr: float = 1e-3
    augment: bool = False
    val_fraction: float = 0.2
    n_grasps: int = 1
    init_from: str = ""

    def resolved_arch(self) -> Arch:
        return self.arch if isinstance(self.arch, Arch) else get_arch(self.arch)

    def to_dict(self) -> dict:
        """JSON-normal dict (tuples as lists), as it reads back from a checkpoint.

        "init_from" is left out when it is "": a fresh-init run stores the config that runs made
        before the field existed store, so their run folders resume and their checkpoints match.
        """
        d = dataclasses.asdict(self)
        d["arch"] = self.arch.to_dict() if isinstance(self.arch, Arch) else self.arch
        if d["init_from"] == "":
            del d["init_from"]
        return json.loads(json.dumps(d))


INIT_MODELS = ("rss", "ggcnn", "ggcnn_plus")  # the names `init_from` reads with gg.nets.weights.load_model


def _structure(arch: Arch) -> Arch:
    """`arch` without its name: what decides which params fit it and what they compute."""
    return dataclasses.replace(arch, name="")


def _describe(arch: Arch) -> str:
    return f"{arch.name or 'unnamed'} ({arch}, head kernel {arch.head_kernel} {arch.head_padding})"


def load_start_weights(init_from: str, arch: Arch, *, default_arch: bool = False) -> tuple[Params, str]:
    """The params a run fine-tunes from (`TrainConfig.init_from`), checked against its architecture.

    Args:
      init_from: a name in `INIT_MODELS`, read with `gg.nets.weights.load_model` ("rss" needs the
        published Keras file: `gg.nets.weights.rss_weights_path()`, i.e. `$GG_SHARED/weights` or
        `shared/weights` beside the checkout); anything else is a weights file for
        `gg.nets.weights.load_weights` (a gg `.msgpack` checkpoint, of which only the params are
        used, or a Keras GG-CNN `.hdf5`/`.h5`). A name wins over a file of that name in the working
        folder (give the file as ./ggcnn).
      arch: the run's architecture; the weights' must equal it (names aside), never replace it.
      default_arch: `arch` is TrainConfig's default, not the user's choice (said in the refusal).

    Returns:
      (params, digest): a float32 param pytree fitting `arch` (the shapes `gg.nets.init` gives),
      and `gg.rundir.tree_digest(params)`, the start weights' identity stored with the run.

    Raises:
      GGError, each naming init_from: neither a model name nor an existing file, an unreadable or
        non-gg file, an ensemble (training starts from one network), weights of another
        architecture (both named), params that do not fit `arch`, or NaN / inf params.
    """
    from gg.checks import raise_for_report  # pylint: disable=import-outside-toplevel
    from gg.nets.ensemble import members  # pylint: disable=import-outside-toplevel
    from gg.nets.weights import load_model, load_weights, rss_weights_path  # pylint: disable=import-outside-toplevel

    what = f"init_from {init_from!r}"
    if not isinstance(init_from, str) or not init_from:
        raise GGError(f"init_from must be a non-empty string (a weights file or one of {', '.join(INIT_MODELS)}), "
                      f"got {init_from!r}")
    if init_from not in INIT_MODELS and not Path(init_from).is_file():
        raise GGError(f"{what}: weights file not found, and not a model name ({', '.join(INIT_MODELS)})")
    if init_from == "rss" and not rss_weights_path().is_file():
        raise GGError(f"{what}: the published RSS weights are not at {rss_weights_path()}; put the shared/ folder "
                      "(its weights/) beside the checkout, set GG_SHARED to it, or give the .hdf5 file's path")
    try:
        got, params = load_model(init_from) if init_from in INIT_MODELS else load_weights(init_from)
    except GGError as e:
        raise GGError(f"{what}: {e}") from None
    m = members(got, params)
    if m:
        raise GGError(f"{what} holds an ensemble of {m} networks; training starts from one network "
                      "(gg.nets.ensemble.unstack it and save one member)")
    if _structure(got) != _structure(arch):
        default = (" (TrainConfig's default; the architecture is never taken from init_from)"
                   if default_arch else "")
        fix = f"set arch to {got.name} (gg train --arch {got.name})" if got.name in ARCHS else \
            "set arch to the weights' Arch value"
        raise GGError(f"{what} holds weights of architecture {_describe(got)}, but the run's arch is "
                      f"{_describe(arch)}{default}; {fix}, or start from weights of {arch.name or 'that arch'}")
    try:
        check_params(arch, params)
        raise_for_report(all(bool(np.isfinite(np.asarray(l)).all()) for l in jax.tree.leaves(params)), (),
                         batched=True, check_depth=False)
    except GGError as e:
        raise GGError(f"{what}: {e}") from None
    params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), params)
    return params, tree_digest(params)


# Settings that may change between an interrupted run and its resumption. The dataset's path may
# too: its content is what is compared ("data_digest", stored with the run's config). The start
# weights' name or path ("init_from") and their content ("init_digest") are both compared.
_RESUMABLE = {"epochs", "out_dir", "data"}


def _split(data: Any, val_fraction: float, key: PRNGKey) -> tuple[Data, Data | None]:
    """Image-wise seeded split, as the original's per-image 80/20 (docs/original_code.md §2.1)."""
    full = as_data(data)
    n = full.depth.shape[0]
    n_val = int(round(n * val_fraction))
    if not 0 <= n_val < n:
        raise GGError(f"val_fraction {val_fraction} leaves no training image out of {n}")
    order = np.asarray(jax.random.permutation(key, n))
    va, tr = np.sort(order[:n_val]), np.sort(order[n_val:])
    take = lambda idx: Data(*(a[idx] for a in full))
    return take(tr), (take(va) if len(va) else None)


def train(config: TrainConfig, *, callback: Callable[[dict], None] | None = None,
          progress: bool = False, allow_changed: Sequence[str] = ()) -> Checkpoint:
    """Run (or resume) a full training run with a checkpoint after every epoch.

    A new run starts from `gg.nets.init` or, with `config.init_from`, from those weights
    (`load_start_weights`: their architecture must be `config.arch`). If `config.out_dir` holds
    `last.msgpack` from a run with the same settings, a dataset of the same content
    (`gg.rundir.tree_digest` of depth, rects and rect_valid) and the same start weights (name or
    path and content), training continues from it (params, optimizer state, RNG key, history),
    not from the start weights, and reaches the same final params as an uninterrupted run. The
    start weights must stay readable while a run is resumed (their digest is compared), as the
    dataset must. Checkpoints are written atomically (tmp + os.replace).

    Args:
      config: the run's settings.
      callback: called with each epoch's metrics dict after its checkpoint is written
        (progress printing; an exception raised here stops the run resumably).
      progress: a bar per epoch over its steps on stderr (`gg.progress.make_bar`: drawn only when
        stderr is a terminal).
      allow_changed: settings (TrainConfig fields, or "data_digest" for the dataset's content) that
        a resume may change: an explicit override of the refusal.

    Returns:
      The final Checkpoint (arch, params, opt_state, config, meta with "epoch", "history"). Its
      config (stored in every checkpoint of the run) is `config.to_dict()` plus "data_digest",
      and with init_from also "init_digest" (`tree_digest` of the start params).

    Raises:
      GGError: bad settings (`check_settings`), unusable start weights (`load_start_weights`), an
        unreadable dataset, a resume folder holding another run (other settings, other data
        content or other start weights, each named), or a diverged loss.
    """
    if not isinstance(config, TrainConfig):
        raise GGError(f"config must be a gg.nets.train.TrainConfig, got {type(config).__name__}")
    check_settings(batch_size=config.batch_size, lr=config.lr, epochs=config.epochs, n_grasps=config.n_grasps,
                   val_fraction=config.val_fraction)
    arch = config.resolved_arch()
    start_params = None
    if config.init_from != "":
        default_arch = config.arch == TrainConfig.arch
        start_params, start_digest = load_start_weights(config.init_from, arch, default_arch=default_arch)
    out = Path(config.out_dir)
    data = read_dataset(config.data)
    cfg = {**config.to_dict(), "data_digest": tree_digest((data.depth, data.rects, data.rect_valid))}
    if start_params is not None:
        cfg["init_digest"] = start_digest
    opt = make_optimizer(config.lr)
    last = out / LAST
    k_init, k_split, run_key = jax.random.split(jax.random.key(config.seed), 3)
    if last.is_file():
        ck = load_checkpoint(last, optimizer=opt)
        old = ck.config or {}
        diff = sorted(k for k in (cfg.keys() | old.keys()) - _RESUMABLE - set(allow_changed)
                      if old.get(k) != cfg.get(k))
        if diff:
            init_note = "; init_digest is the content of the start weights (init_from)" \
                if {"init_from", "init_digest"} & set(diff) else ""
            raise GGError(f"{out} holds a run with different settings ({', '.join(diff)}; data_digest is the "
                          f"dataset's content{init_note}); use a new output folder, the same settings, or allow "
                          f"the change by name (--allow-changed {','.join(diff)})")
        if ck.arch.layers != arch.layers or ck.arch.head_kernel != arch.head_kernel:
            raise GGError(f"{last} holds architecture {ck.arch}, not {arch}")
        params, opt_state, meta = ck.params, ck.opt_state, ck.meta
        run_key = jax.random.wrap_key_data(jnp.asarray(meta["rng_key"], jnp.uint32))
    else:
        params = init(k_init, arch) if start_params is None else start_params
        opt_state = opt.init(params)
        meta = {"epoch": 0, "history": [], "best_val_iou": None,
                "rng_key": np.asarray(jax.random.key_data(run_key)).tolist()}
    start = int(meta["epoch"])
    train_data, val_data = _split(data, config.val_fraction, k_split)
    for params, opt_state, metrics in _epochs(arch, params, opt_state, train_data, val_data, key=run_key,
                                              start=start, epochs=config.epochs, batch_size=config.batch_size,
                                              lr=config.lr, augment=config.augment, n_grasps=config.n_grasps,
                                              progress=progress):
        meta = {**meta, "epoch": metrics["epoch"], "history": meta["history"] + [metrics]}
        iou = metrics.get("val/iou")
        if iou is not None and (meta["best_val_iou"] is None or iou > meta["best_val_iou"]):
            meta["best_val_iou"] = iou
            save_checkpoint(out / BEST, arch=arch, params=params, config=cfg, meta=meta)
        save_checkpoint(last, arch=arch, params=params, opt_state=opt_state, config=cfg, meta=meta)
        if callback is not None:
            callback(metrics)
    return Checkpoint(arch, params, opt_state, cfg, meta)
