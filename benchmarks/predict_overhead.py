"""The host-side cost of `predict_grasp`'s input checks: one fused call against two round trips.

    python benchmarks/predict_overhead.py [--size 48] [--rounds 400] [--out results/predict_overhead_cpu.json]

`predict_grasp` computes the inputs' value report (params finite, depth units) inside its jitted
call and fetches it with the result: one dispatch and one host transfer. Before, the report was
its own jitted call and transfer, and the "has a valid pixel" flag a second fetch. This times
both ways interleaved, on a small image (where the host side dominates), with the shipped GG-CNN:
`fused` is the public `predict_grasp` (its Python checks included); `two round trips` is
`gg.checks.check_values` followed by the jitted core and the flag's fetch (without the Python
checks, so the difference is a lower bound on the saving).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from gg.checks import check_values
from gg.nets import postprocess as pp
from gg.nets.pretrained import load_pretrained
from gg.provenance import machine_info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=48)
    p.add_argument("--rounds", type=int, default=400)
    p.add_argument("--out", default="")
    p.add_argument("--note", default="", help="recorded with the result (e.g. what else ran on the machine)")
    a = p.parse_args()
    arch, params = load_pretrained("ggcnn")
    x = np.full((a.size, a.size), 0.5, np.float32)
    x[a.size // 3:a.size // 2, a.size // 3:a.size // 2] = 0.45
    kw = dict(batched=False, k=1, sigmas=(2.0, 2.0, 1.0), mode="nearest", min_distance=20, threshold=0.2,
              border=None, tta=False)

    def two_round_trips():
        xj = jnp.asarray(x)
        check_values(params, xj, batched=False)
        g, ok, _ = pp._predict_grasp_jit(arch, params, xj, **kw)
        np.asarray(ok)
        return jax.block_until_ready(g)

    def fused():
        return jax.block_until_ready(pp.predict_grasp(arch, params, x))

    times = {"two_round_trips": [], "fused": []}
    for f in (two_round_trips, fused):
        f()
    for _ in range(a.rounds):
        for name, f in (("two_round_trips", two_round_trips), ("fused", fused)):
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    out = {"benchmark": "predict_overhead", "note": a.note, "machine": machine_info(), "device": str(jax.devices()[0]),
           "size": a.size, "rounds": a.rounds, "median_ms": ms, "ratio": ms["two_round_trips"] / ms["fused"]}
    print(f"{a.size}x{a.size}, {a.rounds} interleaved rounds on {out['device']}: two round trips "
          f"{ms['two_round_trips']:.3f} ms, fused {ms['fused']:.3f} ms ({out['ratio']:.2f}x)")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
