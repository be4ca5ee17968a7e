"""Training speed of GG-CNN: one epoch of jitted RMSProp steps on synthetic 300×300 images.

    python benchmarks/train_speed.py --images 256 --batch 4 32 --out results/train_speed.json

Prints compile time (first epoch) and warm epoch time / images per second, with and without
augmentation, and the device it ran on.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from gg.nets import GGCNN, init
from gg.nets import train as T


def synthetic_data(n: int) -> T.Data:
    depth = np.full((n, 300, 300), 0.6, np.float32)
    depth[:, 120:180, 135:165] = 0.55  # a box 5 cm above the table
    box = np.array([[142, 150], [158, 150], [158, 156], [142, 156]], np.float32)
    rects = np.tile(box[None, None], (n, 25, 1, 1))
    return T.as_data((depth, rects, np.ones((n, 25), bool)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=256)
    ap.add_argument("--batch", type=int, nargs="+", default=[4, 32])
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    data = synthetic_data(args.images)
    params = init(jax.random.key(0), GGCNN)
    opt = T.make_optimizer().init(params)
    rows = []
    for bs in args.batch:
        for aug in (False, True):
            t = time.perf_counter()
            jax.block_until_ready(T.train_epoch(GGCNN, params, opt, data, jax.random.key(1), batch_size=bs,
                                                augment=aug))
            first = time.perf_counter() - t
            t = time.perf_counter()
            jax.block_until_ready(T.train_epoch(GGCNN, params, opt, data, jax.random.key(2), batch_size=bs,
                                                augment=aug))
            epoch = time.perf_counter() - t
            row = {"batch": bs, "augment": aug, "first_epoch_s": first, "epoch_s": epoch,
                   "images_per_s": (args.images // bs) * bs / epoch}
            rows.append(row)
            print(f"batch {bs:4d} augment={aug!s:5}: first epoch {first:7.2f} s, warm epoch {epoch:7.3f} s, "
                  f"{row['images_per_s']:8.1f} img/s")
    result = {"device": jax.devices()[0].device_kind, "host": platform.node(), "images": args.images, "rows": rows}
    print(json.dumps({"device": result["device"]}))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
