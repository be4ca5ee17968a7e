"""Pictures of the simulator (issue 3, validation): trial frame strips and a scene contact sheet.

    MUJOCO_GL=egl python experiments/sim_pictures.py --objects 13,17,8 --out results/sim_pictures

For each test object (indices into the sorted random_urdfs test split) it drops
`scenes_per_object` scenes, renders their depth images (nadir and 45° cameras) into one contact
sheet, and replays one top-down grasp per object in MuJoCo C (the controls of run_trials) as a
labelled frame strip PNG and a GIF. Writes <out>/contact_sheet.png, <out>/trial_<object>.png,
<out>/trial_<object>.gif and <out>/index.json (verdicts of the rendered trials).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

import json  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

from gg.io import write_bytes_atomic  # noqa: E402
from gg.sim import Camera, objects, pictures, render_depth, scenes, trials  # noqa: E402
from gg.sim.agreement import Config as AgreementConfig, parse_config, top_down_grasps  # noqa: E402
from configs.sim_pictures import Config  # noqa: E402


def main(cfg: Config) -> dict:
    key = jax.random.key(cfg.seed)
    objs = objects.load_objects("test", indices=[int(i) for i in cfg.objects.split(",")])
    sc = scenes.make_scenes(objs, cfg.scenes_per_object, jax.random.fold_in(key, 0))
    cams = {
        "nadir": Camera(elevation_deg=90.0, distance_m=0.6, height=cfg.depth_size, width=cfg.depth_size),
        "45deg": Camera(elevation_deg=45.0, distance_m=0.6, height=cfg.depth_size, width=cfg.depth_size),
    }
    depth = {name: render_depth(sc, cam, backend=cfg.depth_backend) for name, cam in cams.items()}
    os.makedirs(cfg.out, exist_ok=True)
    index = {"contact_sheet": pictures.contact_sheet(sc, os.path.join(cfg.out, "contact_sheet.png"), depth=depth,
                                                     max_scenes=len(sc)),
             "trials": []}
    # one grasp per object: on its first scene, a top-down grasp near the centre of mass
    first = np.array([np.nonzero(sc.object_index == o)[0][0] for o in range(len(objs))])
    sub = sc.take(first)
    acfg = AgreementConfig(offset=0.005, min_width=0.06, max_width=0.09)
    _, grasps = top_down_grasps(sub, len(sub), np.random.default_rng(cfg.seed), acfg)
    tkey = jax.random.fold_in(key, 1)
    for i, obj in enumerate(objs):
        stem = obj.name.replace("/", "_")
        tf = pictures.trial_frames(sub, grasps, i, tkey, height=cfg.frame_height, width=cfg.frame_width)
        title = f"{obj.name}: {trials.STAGE_NAMES[tf.stage]} (width {float(grasps.width[i]) * 100:.1f} cm)"
        png = pictures.save_frame_strip(tf.frames, os.path.join(cfg.out, f"trial_{stem}.png"), labels=tf.labels,
                                        title=title, columns=4)
        anim = pictures.trial_frames(sub, grasps, i, tkey, n_frames=cfg.gif_frames, height=cfg.frame_height,
                                     width=cfg.frame_width)
        gif = pictures.save_gif(anim.frames, os.path.join(cfg.out, f"trial_{stem}.gif"), fps=10)
        index["trials"].append(dict(object=obj.name, stage=trials.STAGE_NAMES[tf.stage], png=png, gif=gif))
    write_bytes_atomic(os.path.join(cfg.out, "index.json"), json.dumps(index, indent=1).encode())
    return index


if __name__ == "__main__":
    print(json.dumps(main(parse_config(Config, __doc__)), indent=1))
