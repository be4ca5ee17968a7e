"""Store a scenes file compactly, for the repo: poses and seeds, with the objects named, not their meshes.

    python tools/store_scenes.py results/offnadir_1000_pad125_work/scenes.h5 results/offnadir_scenes

`gg.sim.save_scenes` files hold every object's convex pieces (2 MB for 100 objects), and the
experiments' work folders that hold them are git-ignored. This writes `DST/scenes.npz`
(`gg.sim.datagen.write_scenes`: object index, position, quaternion, seed, settings) and
`DST/objects.json` (each object's name and mesh hash, in the scenes' order), a few tens of kB.
`experiments/offnadir.py`'s `compact_scenes` reads such a copy back: the objects reloaded by name,
checked against `objects.json`, the poses read by `gg.sim.datagen.read_scenes`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("src", help="a gg.sim.save_scenes HDF5 file")
    p.add_argument("dst", help="output folder (created)")
    a = p.parse_args(argv)

    from gg.io import write_bytes_atomic
    from gg.sim import load_scenes
    from gg.sim.datagen import write_scenes

    scenes = load_scenes(a.src)
    dst = Path(a.dst)
    dst.mkdir(parents=True, exist_ok=True)
    write_scenes(dst, scenes)
    objects = [{"name": o.name, "mesh_hash": o.mesh_hash} for o in scenes.objects]
    write_bytes_atomic(dst / "objects.json", (json.dumps({"source": str(a.src), "objects": objects}, indent=1)
                                              + "\n").encode())
    print(f"{dst}: {len(scenes.position)} scenes of {len(objects)} objects")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
