"""Compiles MuJoCo Warp's box-trial kernels for NVIDIA GPUs ahead of time, on a host without one.

A first Warp trial on a fresh GPU machine spends minutes in NVRTC, compiling each of MuJoCo
Warp's ~70 kernel modules; on the device tool that is device time. This script runs two box
trials with backend="warp" on the CPU, so that MuJoCo Warp builds the same kernels it builds on a
GPU, then compiles every module for sm_90 (CUBIN, H100/H200) and sm_75 (PTX, what Warp loads when
the driver is at least its CUDA toolkit) into Warp's kernel-cache layout, as one .tar.xz:

    python benchmarks/warp_aot.py --out .wpb/kc.tar.xz     (about 7 minutes on 2 cores)

tools/gpu/gpu_suite.sh unpacks it into ~/.cache/warp/1.18.0 on the GPU machine. Warp looks a
module up by a hash of its source and options, so a stale or missing entry is compiled as usual.
"""

import argparse
import pathlib
import shutil
import sys
import tarfile
import tempfile
import time

import jax

from gg.sim import trials
from sim_sets import sim_object, top_down_set  # benchmarks/ is on sys.path when this script runs


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, required=True, help="the .tar.xz to write")
    a = p.parse_args()
    import warp as wp  # pylint: disable=import-outside-toplevel
    from warp._src import context  # pylint: disable=import-outside-toplevel

    trials.run_trials(*top_down_set(sim_object("box"), 2), jax.random.key(1), backend="warp")
    modules = [m for m in context.user_modules.values() if m.kernels]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        layout = pathlib.Path(tmp)
        for m in modules:
            for arch, ptx in ((90, False), (75, True)):
                try:
                    wp.compile_aot_module(m, arch=arch, module_dir=layout / "build", use_ptx=ptx)
                except RuntimeError as e:  # generic kernels without overloads: Warp compiles them on the GPU
                    print(f"skipped {m.name}: {e}", file=sys.stderr)
                    break
            for meta in (layout / "build").glob("*.meta"):  # Warp's layout: <identifier>/<identifier>.*
                dest = layout / "cache" / meta.stem
                dest.mkdir(parents=True, exist_ok=True)
                for f in (layout / "build").glob(meta.stem + ".*"):
                    if f.suffix in (".meta", ".ptx", ".cubin"):
                        shutil.move(f, dest / f.name)
            shutil.rmtree(layout / "build", ignore_errors=True)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        part = a.out.with_suffix(".part")
        with tarfile.open(part, "w:xz", preset=9) as tar:
            for d in sorted((layout / "cache").iterdir()):
                tar.add(d, arcname=d.name)
        part.replace(a.out)
        n = len(list((layout / "cache").iterdir()))
    print(f"{n} modules for sm_90 and sm_75 in {time.perf_counter() - t0:.0f} s: {a.out} "
          f"({a.out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
