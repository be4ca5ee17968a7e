"""Writes tests/data/golden_trials.json: 12 MuJoCo C trials on 3 train objects (gg.sim.golden).

    python tests/data/make_golden_trials.py

Rerun only on purpose (a deliberate change of physics): the file is the evidence that a code
change kept the trials as they were, and `gg.sim.restamp` migrates stored datasets on its say.
"""

import json
from pathlib import Path

import jax
import numpy as np

from gg.provenance import simulator_digest
from gg.sim import Grasp6D, make_scenes, run_trials
from gg.sim.golden import FORMAT, GOLDEN_PATH, inputs, to_json
from gg.sim.objects import load_objects, random_urdfs_paths
from gg.sim.types import Scenes

TOP_DOWN = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)  # approach -z, closing +x
TOP_DOWN_90 = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], np.float32)  # closing +y
# per object: (height above the COM m, width m, rotation, x offset m): two wide top-down grasps,
# a narrow one, and one 15 cm beside the object (an empty close)
CASES = [(0.01, 0.08, TOP_DOWN, 0.0), (0.01, 0.10, TOP_DOWN_90, 0.0), (0.0, 0.04, TOP_DOWN, 0.0),
         (0.01, 0.08, TOP_DOWN, 0.15)]


def main(path: Path = GOLDEN_PATH) -> None:
    objects = load_objects([random_urdfs_paths("train")[i] for i in (0, 1, 2)])
    rest = make_scenes(objects, 1, jax.random.key(0))
    idx = np.repeat(np.arange(len(objects)), len(CASES))
    scenes = Scenes(objects, idx, rest.position[idx], rest.quaternion[idx], np.asarray(rest.seed)[idx])
    pos = np.array([rest.position[i] + [dx, 0.0, dz] for i, (dz, _, _, dx) in zip(idx, CASES * 3)], np.float32)
    grasps = Grasp6D(pos, np.stack([c[2] for c in CASES * 3]), np.array([c[1] for c in CASES * 3], np.float32))
    golden = {
        "format": FORMAT, "simulator": simulator_digest(), "backend": "c", "key": 0,
        "objects": [o.name for o in objects], "mesh_sha256": [o.mesh_hash for o in objects],
        "scenes": {"object_index": to_json(scenes.object_index), "position": to_json(scenes.position),
                   "quaternion": to_json(scenes.quaternion), "seed": to_json(scenes.seed)},
        "grasps": {"position": to_json(grasps.position), "rotation": to_json(grasps.rotation),
                   "width": to_json(grasps.width)},
    }
    res = run_trials(*inputs(golden), backend="c")  # from the stored inputs, exactly as a rerun reads them
    golden["results"] = {f: to_json(x) for f, x in res._asdict().items()}
    path.write_text(json.dumps(golden, indent=1) + "\n")
    print(f"{path}: stages {res.stage.tolist()}, simulator {golden['simulator']}")


if __name__ == "__main__":
    main()
