"""Training on simulated candidates and their verdicts: verdict quality targets, crops, resumable runs.

The network input of every image is computed once on the full frame (`gg.data.labels.net_input`:
depth minus the frame's mean), exactly as `predict_grasp` sees it; a training step then takes a
`crop`×`crop` window of that input at a random offset around the image centre (the object: the
cameras of `gg.sim.datagen` aim at it), draws the label maps of the window from the candidates
(`training_maps`: every head on every pixel, or angle and width only where a successful
candidate covers the pixel) and applies a random flip and quarter turn (exact on the
pixel grid, so the angle targets transform exactly: a quarter turn negates cos 2θ and sin 2θ,
a flip negates sin 2θ). The network is fully convolutional, so weights trained on crops run on
full frames; crops cut the cost of a step by (H / crop)².

`run(...)` is a resumable run: one checkpoint per epoch (params, optimizer state, history), an
evaluation callback after each epoch (e.g. validation IoU and simulated success on held-out
objects), and the epoch with the best value of a chosen metric kept apart.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.data.labels import net_input, verdict_label_maps, verdict_masked_maps
from gg.data.rect import Rect, rect_to_corners
from gg.nets.arch import Arch, apply, init
from gg.nets.train import HEADS
from gg.nets.train import make_optimizer as train_optimizer
from gg.types import GGError, GraspMaps, Params, PRNGKey


class VerdictData(NamedTuple):
    """Training images with their simulated candidates.

    x: (N, H, W) float32 network input of the full frame (`net_input`).
    rects: (N, R, 4, 2) float32 candidate rectangle corners, [row, col] pixels.
    valid: (N, R) bool, simulated candidates. success: (N, R) bool, their verdicts.
    """

    x: jax.Array
    rects: jax.Array
    valid: jax.Array
    success: jax.Array


def candidate_corners(row, col, angle, width_px) -> np.ndarray:
    """(..., 4, 2) rectangle corners of candidates (jaw size = half the opening, as GG-CNN's rectangles)."""
    row, col, angle, width_px = (np.asarray(a, np.float32) for a in (row, col, angle, width_px))
    rect = Rect(np.stack([row, col], -1), angle, width_px, width_px / 2)
    return np.asarray(rect_to_corners(rect), np.float32)


@jax.jit
def _net_inputs(depth):
    return jax.vmap(net_input)(depth)


def make_verdict_data(depth_m: np.ndarray, row, col, angle, width_px, valid, success, *,
                      batch: int = 64) -> VerdictData:
    """`VerdictData` from (N, H, W) z-depth (metres, holes filled) and (N, R) candidate arrays."""
    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.ndim != 3 or not np.all(np.isfinite(depth_m)):
        raise GGError(f"depth_m must be a finite (N, H, W) array, got shape {depth_m.shape}")
    x = np.concatenate([np.asarray(_net_inputs(depth_m[s:s + batch])) for s in range(0, len(depth_m), batch)])
    return VerdictData(x=x, rects=candidate_corners(row, col, angle, width_px),
                       valid=np.asarray(valid, bool), success=np.asarray(success, bool) & np.asarray(valid, bool))


def rescale_verdict_data(data: VerdictData, scale, size: int) -> VerdictData:
    """Every image seen at one object scale: resampled by its own factor, centre window kept.

    Image i is resampled by scale[i] (nearest neighbour, as `gg.nets.scale.resample_depth`: the
    resampled (H', W') = round(H·s), round(W·s), pixel centres aligned) and its central
    (size, size) window is kept (rows and columns beyond the frame repeat its edge). Candidate
    corners follow: c' = (c + 0.5) · (H' / H) - 0.5 - offset. With scale = distance / r
    (`gg.nets.scale.scale_for_distance`) every object appears at the size it has from r metres,
    which is how `predict_grasp_scaled` runs the trained network.

    Args:
      data: (N, H, W) inputs and their candidates (`make_verdict_data`; the input's mean is the
        full frame's, which nearest-neighbour resampling keeps).
      scale: (N,) finite factors in [gg.nets.scale.MIN_SCALE, MAX_SCALE].
      size: the kept window's side, pixels (at least the training crop plus twice its shift).

    Returns:
      `VerdictData` with (N, size, size) inputs; valid and success unchanged.
    """
    from gg.nets.scale import MAX_SCALE, MIN_SCALE  # pylint: disable=import-outside-toplevel

    x = np.asarray(data.x, np.float32)
    scale = np.asarray(scale, np.float64).reshape(-1)
    if scale.shape[0] != x.shape[0]:
        raise GGError(f"rescale_verdict_data needs one scale per image: {scale.shape[0]} scales, {x.shape[0]} images")
    if not (np.all(np.isfinite(scale)) and np.all((scale >= MIN_SCALE) & (scale <= MAX_SCALE))):
        raise GGError(f"scales must be finite and in [{MIN_SCALE}, {MAX_SCALE}], got {scale.min()}..{scale.max()}")
    if int(size) != size or size < 1:
        raise GGError(f"size must be a positive integer, got {size!r}")
    n, h, w = x.shape
    out = np.empty((n, size, size), np.float32)
    rects = np.array(data.rects, np.float32, copy=True)
    for i in range(n):
        hs, ws = max(1, round(h * scale[i])), max(1, round(w * scale[i]))
        r0, c0 = (hs - size) // 2, (ws - size) // 2
        rows = np.clip(((np.arange(size) + r0 + 0.5) * h / hs).astype(np.int64), 0, h - 1)
        cols = np.clip(((np.arange(size) + c0 + 0.5) * w / ws).astype(np.int64), 0, w - 1)
        out[i] = x[i][rows[:, None], cols[None, :]]
        factor = np.array([hs / h, ws / w], np.float32)
        rects[i] = (rects[i] + 0.5) * factor - 0.5 - np.array([r0, c0], np.float32)
    return VerdictData(x=out, rects=rects, valid=np.asarray(data.valid), success=np.asarray(data.success))


def _augment(key, x, maps: GraspMaps, mask):
    """Random flip and quarter turn of one (H, W) input, its maps and its loss mask (square crops)."""
    k_flip, k_rot = jax.random.split(key)
    flip = jax.random.bernoulli(k_flip)
    turns = jax.random.randint(k_rot, (), 0, 4)
    fields = (x, *maps, mask)

    def apply_flip(a):
        return jnp.where(flip, a[:, ::-1], a)

    fields = [apply_flip(a) for a in fields]
    sign_flip = jnp.where(flip, -1.0, 1.0)
    fields[3] = fields[3] * sign_flip  # sin 2θ under a left-right flip
    rotated = [lax.switch(turns, [lambda a, k=k: jnp.rot90(a, k) for k in range(4)], a) for a in fields]
    odd = (turns % 2) == 1
    rotated[2] = jnp.where(odd, -rotated[2], rotated[2])  # a quarter turn adds 90° to θ
    rotated[3] = jnp.where(odd, -rotated[3], rotated[3])
    return rotated[0], GraspMaps(*rotated[1:5]), rotated[5]


LOSSES = ("dense", "success_mean", "masked")


def training_maps(rects, valid, success, *, shape: tuple[int, int], loss: str) -> tuple[GraspMaps, jax.Array]:
    """(maps, mask) of one image for a loss.

    "dense": `verdict_label_maps` with an all-True mask (every head on every pixel, as the
    original's MSE; angle and width of the last covering candidate, successes first).
    "success_mean": every head on every pixel too, but angle and width are the means over the
    successful covering candidates and the background values (cos 1, sin 0, width 0) wherever
    no success covers the pixel (`verdict_masked_maps`'s maps, all-True mask): failed
    candidates teach quality only. "masked": `verdict_masked_maps` with its mask (angle and
    width only where a successful candidate covers the pixel; quality everywhere).
    """
    if loss == "dense":
        return verdict_label_maps(rects, valid, success, shape=shape), jnp.ones(shape, bool)
    if loss == "success_mean":
        return verdict_masked_maps(rects, valid, success, shape=shape)[0], jnp.ones(shape, bool)
    if loss == "masked":
        return verdict_masked_maps(rects, valid, success, shape=shape)
    raise GGError(f"loss must be one of {LOSSES}, got {loss!r}")


def crop_example(key, x, rects, valid, success, *, crop: int, max_shift: int, loss: str = "dense"):
    """One training window: (crop, crop) input, label maps and loss mask, randomly shifted and turned."""
    h, w = x.shape
    k_off, k_aug = jax.random.split(key)
    off = jax.random.randint(k_off, (2,), -max_shift, max_shift + 1)
    r0 = jnp.clip((h - crop) // 2 + off[0], 0, h - crop)
    c0 = jnp.clip((w - crop) // 2 + off[1], 0, w - crop)
    window = lax.dynamic_slice(x, (r0, c0), (crop, crop))
    shifted = rects - jnp.stack([r0, c0]).astype(jnp.float32)
    maps, mask = training_maps(shifted, valid, success, shape=(crop, crop), loss=loss)
    return _augment(k_aug, window, maps, mask)


def masked_loss(arch: Arch, params: Params, x: jax.Array, targets: GraspMaps, mask: jax.Array):
    """Quality MSE over every pixel plus the angle and width MSEs over the mask's pixels.

    x: (B, H, W, 1) input; targets: `GraspMaps` of (B, H, W); mask: (B, H, W) bool. With an
    all-True mask this is the original's summed per-head MSE (`gg.nets.train.loss_fn`). An
    empty mask contributes 0 to the angle and width terms.

    Returns (loss, {head: mse}).
    """
    pred = apply(arch, params, x)
    if pred.quality.shape != targets.quality.shape:
        raise GGError(f"network output {pred.quality.shape} does not match label maps {targets.quality.shape} "
                      f"for arch {arch.name or arch}")
    m = mask.astype(jnp.float32)
    per_head = {"quality": jnp.mean(jnp.square(pred.quality - targets.quality))}
    for name in HEADS[1:]:
        err = jnp.square(getattr(pred, name) - getattr(targets, name))
        per_head[name] = jnp.sum(m * err) / jnp.maximum(jnp.sum(m), 1.0)
    return sum(per_head.values()), per_head


SCHEDULES = ("constant", "cosine")


def make_optimizer(lr: float, schedule: str = "constant", total_steps: int = 1) -> optax.GradientTransformation:
    """Keras-default RMSProp (`gg.nets.train.make_optimizer`) with a learning-rate schedule.

    "constant": lr throughout. "cosine": lr decays along a half cosine to lr / 10 over
    `total_steps` (the run's epochs × steps per epoch), so the last epochs move the weights
    less and the per-epoch validation picks among steadier models.
    """
    if schedule == "constant":
        return train_optimizer(lr)
    if schedule == "cosine":
        return train_optimizer(optax.cosine_decay_schedule(lr, max(int(total_steps), 1), alpha=0.1))
    raise GGError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")


@functools.lru_cache(maxsize=64)
def _step_fn(arch: Arch, lr: float, crop: int, max_shift: int, loss: str, schedule: str, total_steps: int):
    opt = make_optimizer(lr, schedule, total_steps)

    def step(params, opt_state, data: VerdictData, idx, key):
        keys = jax.random.split(key, idx.shape[0])
        x, maps, mask = jax.vmap(functools.partial(crop_example, crop=crop, max_shift=max_shift, loss=loss))(
            keys, data.x[idx], data.rects[idx], data.valid[idx], data.success[idx])
        (value, _), grads = jax.value_and_grad(masked_loss, argnums=1, has_aux=True)(arch, params, x[..., None],
                                                                                      maps, mask)
        updates, opt_state = opt.update(grads, opt_state, params)
        return jax.tree_util.tree_map(jnp.add, params, updates), opt_state, value

    return jax.jit(step)


def train_epoch(arch: Arch, params: Params, opt_state: Any, data: VerdictData, key: PRNGKey, *,
                batch_size: int, lr: float, crop: int, max_shift: int, loss: str = "dense",
                schedule: str = "constant", total_steps: int = 1,
                progress: Callable[[int, int], None] | None = None) -> tuple[Params, Any, float]:
    """One shuffled pass of N // batch_size jitted RMSProp steps on random windows.

    loss: "dense" or "masked" (`training_maps`, `masked_loss`). schedule, total_steps: the
    learning rate (`make_optimizer`); opt_state carries the step count across epochs.

    Returns (params, opt_state, mean loss before each update).
    """
    n = data.x.shape[0]
    if batch_size < 1 or n < batch_size:
        raise GGError(f"batch_size must be in [1, {n}] (the number of training images), got {batch_size}")
    if crop % 12 or crop > min(data.x.shape[1:]):
        raise GGError(f"crop must be a multiple of 12 (the GG-CNN family's stride) and fit the "
                      f"{data.x.shape[1]}×{data.x.shape[2]} images, got {crop}")
    data = VerdictData(*(jax.device_put(a) for a in data))  # once, not a host copy of the set every step
    k_perm, k_steps = jax.random.split(key)
    order = np.asarray(jax.random.permutation(k_perm, n))[: (n // batch_size) * batch_size].reshape(-1, batch_size)
    if loss not in LOSSES:
        raise GGError(f"loss must be one of {LOSSES}, got {loss!r}")
    step_fn = _step_fn(arch, float(lr), int(crop), int(max_shift), loss, schedule, int(total_steps))
    losses = []
    for i, idx in enumerate(order):
        params, opt_state, loss = step_fn(params, opt_state, data, idx, jax.random.fold_in(k_steps, i))
        losses.append(loss)
        if progress is not None:
            progress(i + 1, len(order))
    return params, opt_state, float(jnp.mean(jnp.stack(losses)))


LAST = "last.msgpack"
BEST = "best.msgpack"


def epoch_path(out_dir: Path, epoch: int) -> Path:
    return Path(out_dir) / f"epoch_{epoch:03d}.msgpack"


def run(arch: Arch, data: VerdictData, out_dir: str | Path, *, epochs: int, seed: int, batch_size: int,
        lr: float, crop: int, max_shift: int, settings: dict, evaluate_fn: Callable[[Arch, Params, int], dict],
        select: str, loss: str = "dense", schedule: str = "constant", init_params: Params | None = None,
        init_scheme: str = "glorot", progress: bool = True, log: Callable[[dict], None] | None = None) -> dict:
    """A resumable training run with an evaluation after every epoch.

    Args:
      arch: the architecture. init_params: where to start (None: `init(key, arch, scheme=init_scheme)`,
        `gg.nets.arch.INIT_SCHEMES`).
      data: training images (`make_verdict_data`).
      out_dir: checkpoints: `last.msgpack` (resume point), `epoch_NNN.msgpack` (params of each
        epoch) and `best.msgpack` (the epoch with the highest `select` metric).
      epochs, seed, batch_size, lr, crop, max_shift, loss, schedule: training settings
        (`train_epoch`; a cosine schedule spans all `epochs`).
      settings: everything else that changes the result (dataset fingerprint, init source...);
        a resume with other settings is refused.
      evaluate_fn: `(arch, params, epoch) -> metrics dict` (namespaced keys), after each epoch.
      select: the metric whose maximum picks `best.msgpack` (ties: the earlier epoch).

    Returns:
      {"history": [per-epoch metrics], "best_epoch": int, "best": metrics of that epoch}.
    """
    out = Path(out_dir)
    if loss not in LOSSES:
        raise GGError(f"loss must be one of {LOSSES}, got {loss!r}")
    n_images = int(data.x.shape[0])
    total_steps = int(epochs) * (n_images // max(int(batch_size), 1))
    run_settings = {"arch": arch.to_dict(), "seed": seed, "batch_size": batch_size, "lr": lr, "crop": crop,
                    "max_shift": max_shift, "loss": loss, "schedule": schedule, **settings}
    if schedule != "constant":  # the schedule's length: a run extended by more epochs is another run
        run_settings["total_steps"] = total_steps
    if init_params is None and init_scheme != "glorot":  # absent for Glorot, so that earlier runs still resume
        run_settings["init_scheme"] = init_scheme
    run_settings = _json_normal(run_settings)
    opt = make_optimizer(lr, schedule, total_steps)
    k_init, run_key = jax.random.split(jax.random.key(seed))
    last = out / LAST
    if last.is_file():
        ck = load_checkpoint(last, optimizer=opt)
        old = (ck.config or {}).get("settings")
        if old != run_settings:
            keys = sorted(k for k in set(old or {}) | set(run_settings) if (old or {}).get(k) != run_settings.get(k))
            raise GGError(f"{out} holds a run with other settings ({', '.join(keys)}); use a new folder "
                          "or the same settings to resume")
        params, opt_state, history = ck.params, ck.opt_state, list(ck.meta["history"])
    else:
        params = init(k_init, arch, scheme=init_scheme) if init_params is None else init_params
        opt_state = opt.init(params)
        history = []
    data = VerdictData(*(jax.device_put(a) for a in data))
    for epoch in range(len(history) + 1, epochs + 1):
        bar = None
        if progress:
            from tqdm import tqdm  # pylint: disable=import-outside-toplevel
            bar = tqdm(total=data.x.shape[0] // batch_size, desc=f"epoch {epoch}/{epochs}", unit="step", leave=False)

        def tick(i, n, bar=bar):
            if bar is not None:
                bar.update(1)

        params, opt_state, mean_loss = train_epoch(
            arch, params, opt_state, data, jax.random.fold_in(run_key, epoch), batch_size=batch_size, lr=lr,
            crop=crop, max_shift=max_shift, loss=loss, schedule=schedule, total_steps=total_steps, progress=tick)
        if bar is not None:
            bar.close()
        if not math.isfinite(mean_loss):
            raise GGError(f"training diverged at epoch {epoch}: loss {mean_loss}")
        metrics = {"epoch": epoch, "train/loss": mean_loss, **evaluate_fn(arch, params, epoch)}
        history.append(metrics)
        config = {"settings": run_settings}
        save_checkpoint(epoch_path(out, epoch), arch=arch, params=params, config=config, meta={"epoch": epoch})
        save_checkpoint(last, arch=arch, params=params, opt_state=opt_state, config=config,
                        meta={"epoch": epoch, "history": history})
        if log is not None:
            log(metrics)
    if not history:
        raise GGError("run trained no epoch (epochs < 1)")
    best_i = int(np.argmax([h.get(select, -np.inf) for h in history]))
    best = history[best_i]
    ck = load_checkpoint(epoch_path(out, best["epoch"]))
    save_checkpoint(out / BEST, arch=ck.arch, params=ck.params, config=ck.config,
                    meta={"epoch": best["epoch"], "history": history, "select": select})
    return {"history": history, "best_epoch": best["epoch"], "best": best}


def _json_normal(obj):
    import json  # pylint: disable=import-outside-toplevel

    return json.loads(json.dumps(obj))
