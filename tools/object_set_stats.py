"""The random_urdfs object set as gg.sim.objects sees it: pieces per object and hull sizes.

    python tools/object_set_stats.py   # writes results/object_set_cpu.json, prints it

For each of pybullet_data's 1,000 random_urdfs objects: the OBJ groups (pieces, before any
merging), each piece's convex-hull vertex count, and for the pieces over the hull budget the
volume `gg.sim.objects.reduce_hull` keeps. These are the facts behind `load_objects`' defaults
(`max_hull_vertices`, `max_pieces`); docs/simulator.md quotes them.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import trimesh

from gg.io import write_bytes_atomic
from gg.provenance import machine
from gg.sim.objects import parse_obj_groups, random_urdfs_paths, reduce_hull

HULL_BUDGET = 32  # gg.sim.objects.load_objects' default max_hull_vertices
PIECE_BUDGETS = (8, 12)  # the default max_pieces, and a larger one for comparison
OUT = "results/object_set_cpu.json"


def pieces_of(urdf: str) -> list[np.ndarray]:
    """The (V, 3) vertex groups of a random_urdfs object's OBJ mesh (scaled as its URDF says)."""
    mesh = ET.parse(urdf).getroot().find(".//collision/geometry/mesh")
    scale = np.array([float(s) for s in mesh.get("scale", "1 1 1").split()])
    return [g * scale for g in parse_obj_groups(os.path.join(os.path.dirname(urdf), mesh.get("filename")))]


def main() -> dict:
    n_pieces, hull_sizes, kept, skipped = [], [], [], []
    for urdf in random_urdfs_paths("all"):
        groups = pieces_of(urdf)
        if not groups or any(not np.isfinite(g).all() for g in groups):
            skipped.append(os.path.basename(os.path.dirname(urdf)))
            continue
        n_pieces.append(len(groups))
        for g in groups:
            size = len(trimesh.convex.convex_hull(g, qhull_options="QbB Pp QJ").vertices)
            hull_sizes.append(size)
            if size > HULL_BUDGET:
                kept.append(reduce_hull(g, HULL_BUDGET)[1])
    n_pieces, hull_sizes = np.array(n_pieces), np.array(hull_sizes)
    out = {
        "command": "python tools/object_set_stats.py", "machine": machine(),
        "objects": len(n_pieces) + len(skipped), "skipped_non_finite": skipped,
        "pieces": {"min": int(n_pieces.min()), "median": float(np.median(n_pieces)), "max": int(n_pieces.max()),
                   "total": int(n_pieces.sum())},
        **{f"objects_with_at_most_{b}_pieces": int((n_pieces <= b).sum()) for b in PIECE_BUDGETS},
        "hull_budget": HULL_BUDGET,
        "pieces_over_hull_budget": int((hull_sizes > HULL_BUDGET).sum()),
        "fraction_over_hull_budget": float((hull_sizes > HULL_BUDGET).mean()),
        "max_hull_vertices": int(hull_sizes.max()),
        "min_volume_kept": float(min(kept)) if kept else 1.0,
    }
    write_bytes_atomic(OUT, (json.dumps(out, indent=1) + "\n").encode())
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
