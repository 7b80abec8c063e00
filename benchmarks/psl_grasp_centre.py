"""Grasp-centre estimate error in robosuite PickPlace (CPU, the robosuite peer venv).

For each reset: the segmented cloud of each named object from the PSL cameras (arm at
home, nothing occluding), and three xy centre estimates against the body's true position:
the points' mean (the thesis' target), the mean of the top 1 cm, and the middle of the top
1 cm's xy bounding box (`robosuite_scene.top_centre`, what a plain grasp now aims at).

    python benchmarks/psl_grasp_centre.py --task PickPlaceCanBread --resets 12 --json OUT
"""

from __future__ import annotations

import argparse

import numpy as np

OBJECTS = {
    "PickPlaceCanBread": (("can", "Can_main"), ("bread slice", "Bread_main")),
    "PickPlaceCerealMilk": (("cereal box", "Cereal_main"), ("milk carton", "Milk_main")),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PickPlaceCanBread", choices=sorted(OBJECTS))
    p.add_argument("--resets", type=int, default=12, help="resets (seeds 0..N-1)")
    p.add_argument("--json", default=None, help="write the result here (atomically)")
    args = p.parse_args(argv)

    from genjax.datagen.shards import write_json_atomic
    from genjax.deploy.plan import robosuite_scene as R
    from genjax.deploy.plan.pipeline import PSLPipeline

    objs = OBJECTS[args.task]
    scene = R.RobosuiteScene(args.task, seed=0)
    pipe = PSLPipeline(scene, R.scripted_policy(args.task), backend="cached")
    errs: dict[str, dict[str, list]] = {}
    try:
        for seed in range(args.resets):
            scene.reset(seed)
            frames = scene.frames()
            hdr, _ = scene.env.call("psl_obs", cameras=[], true_bodies=[b for _, b in objs])
            true = {k: R.to_base(scene.w2b, v) for k, v in hdr["true_pos"].items()}
            for label, body in objs:
                try:
                    mean, pts = pipe.sequencer.estimate(frames, label)
                except LookupError:
                    continue
                top = R.top_layer(pts)
                est = {"mean": mean[:2], "top_mean": top[:, :2].mean(0),
                       "top_bbox_centre": R.top_centre(pts)}  # fmt: skip
                for k, v in est.items():
                    e = 1000 * (np.asarray(v) - np.asarray(true[body])[:2])
                    errs.setdefault(label, {}).setdefault(k, []).append(e.tolist())
    finally:
        scene.close()
    out = {"benchmark": "psl_grasp_centre", "task": args.task, "resets": args.resets,
           "frame": "robot base (x away from the robot), mm", "objects": {}}  # fmt: skip
    for label, by in errs.items():
        out["objects"][label] = {}
        for k, v in by.items():
            v = np.asarray(v)
            out["objects"][label][k] = {"mean_mm": np.round(v.mean(0), 1).tolist(),
                                        "rms_mm": np.round(np.sqrt((v**2).mean(0)), 1).tolist(),
                                        "max_abs_mm": np.round(np.abs(v).max(0), 1).tolist()}  # fmt: skip
            print(label, k, out["objects"][label][k], flush=True)
    if args.json:
        write_json_atomic(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
