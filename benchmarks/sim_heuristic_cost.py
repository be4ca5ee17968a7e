"""Cost of the sim heuristic: one beam level (GG-CNN's conv children) scored on S held-out scenes in ONE run.

    python benchmarks/sim_heuristic_cost.py --objects 20 --scenes 5 --backend mjx   # thesis-size level
    python benchmarks/sim_heuristic_cost.py --objects 2 --scenes 1 --backend c      # quick CPU check
"""
import argparse
import json
import time

import jax
import numpy as np

from gg.nets.arch import GGCNN, init
from gg.search.net2net import apply_op, expansion_ops
from gg.search.sim_heuristic import make_sim_score_batch_fn, validation_objects
from gg.sim import Camera, make_scenes

p = argparse.ArgumentParser()
p.add_argument("--objects", type=int, default=20)
p.add_argument("--scenes", type=int, default=5)
p.add_argument("--backend", default="mjx")
a = p.parse_args()
clock = time.perf_counter
t = clock()
scenes = make_scenes(validation_objects(a.objects), a.scenes, jax.random.key(0))
t_scenes = clock() - t
params = init(jax.random.key(1), GGCNN)
kids = [apply_op(GGCNN, params, op, jax.random.key(i)) for i, op in enumerate(expansion_ops(GGCNN))]
t = clock()
# threshold -1e9: untrained nets still give a grasp per scene, so every trial runs
fn = make_sim_score_batch_fn(scenes, Camera(), jax.random.key(2), backend=a.backend, threshold=-1e9)
t_render = clock() - t
times = []
for _ in range(2):
    t = clock()
    scores = fn(kids)
    times.append(clock() - t)
print(json.dumps({"device": str(jax.devices()[0]), "backend": a.backend, "scenes": len(scenes),
                  "candidates": len(kids), "trials": len(kids) * len(scenes), "make_scenes_s": round(t_scenes, 2),
                  "render_s": round(t_render, 2), "level_first_s (compiles)": round(times[0], 2),
                  "level_warm_s": round(times[1], 2), "scores": np.round(scores, 3).tolist()}))
