"""Does the reach to a tall object's pre-grasp knock it over? (CPU, the robosuite peer venv.)

Runs PSL episodes of robosuite:`--task` with the scripted local policy, as `genjax psl
--skills scripted` does, and reads the grasp target's true body position (diagnostics only,
never used for control) before each reach and at the first step of each stage. A stage
whose object moved > 2 cm between the two was knocked by the reach (or its settle).
`--grasp-clearance` (m above the object's top for the pre-grasp TCP; the scene's default
0.04) and `--close-above` (the policy's early close, default 0.03) are the two knobs the
trade-off is about: a higher pre-grasp clears a tall box but costs descent steps inside the
25-step grasp stage. Per stage it also records the policy's phase trace (phase, TCP z, finger
opening). Writes JSON atomically.

    MUJOCO_GL=egl python benchmarks/psl_reach_topple_probe.py --task PickPlaceCereal \\
        --seeds 0,4,5,6,7,8 --grasp-clearance 0.04 --json /tmp/topple.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from genjax.atomic import write_json


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PickPlaceCereal", help="robosuite task with a PSL mapping")
    p.add_argument("--seeds", default="0", help="comma-separated episode seeds")
    p.add_argument(
        "--grasp-clearance", type=float, default=0.04, help="pre-grasp TCP over the top (m)"
    )
    p.add_argument(
        "--grasp-approach",
        type=float,
        default=None,
        help="vertical approach above a tall object's pre-grasp (m; the scene's default 0.04)",
    )
    p.add_argument("--close-above", type=float, default=None, help="policy close_above (m)")
    p.add_argument(
        "--trace-object",
        action="store_true",
        help="per step also record the object's estimated z (base frame), true z (world) and "
        "whether the grasp condition sees it caged",
    )
    p.add_argument("--json", required=True, help="JSON file to write")
    a = p.parse_args(argv)

    from genjax.deploy.plan import robosuite_scene as R

    seeds = [int(s) for s in a.seeds.split(",")]
    scene = R.RobosuiteScene(a.task, seed=seeds[0])
    scene.seq_cfg = dataclasses.replace(scene.seq_cfg, grasp_clearance=a.grasp_clearance)
    if a.grasp_approach is not None:
        scene.seq_cfg = dataclasses.replace(scene.seq_cfg, grasp_approach=a.grasp_approach)
    policy = R.scripted_policy(a.task)
    if a.close_above is not None:
        policy.close_above = a.close_above
    held = [None]  # the object of the last grasp stage: what a place stage carries

    def truth(label: str, condition: str) -> list[float]:
        if condition == "grasp":
            held[0] = label
        body = scene.spec.objects[held[0]][0]
        hdr, _ = scene.env.call("psl_obs", cameras=[], true_bodies=[body])
        return [round(float(x), 4) for x in hdr["true_pos"][body]]

    stages: list[dict] = []

    class Traced:  # the scripted policy, recording each stage's start pose and phases
        def reset(self, condition):
            stages[-1]["at_stage_start"] = truth(stages[-1]["label"], condition)
            stages[-1]["trace"] = []
            policy.reset(condition)

        def __call__(self, obs):
            act = policy(obs)
            row = [policy.phase, round(float(obs["tcp"][2]), 3), round(float(obs["opening"]), 4)]
            if a.trace_object:  # + estimated and true object z (base / world frame)
                caged = pipe.grasp.caged(obs["object_points"], *obs["hand"], obs["opening"])
                row += [round(float(obs["object_pos"][2]), 4), truth(stages[-1]["label"], "")[2],
                        bool(caged)]  # fmt: skip
            stages[-1]["trace"].append(row)
            return act

    pipe = R.pipeline(scene, Traced())  # as `genjax psl --task robosuite:T --skills scripted`
    reach = pipe.sequencer.reach

    def traced_reach(frames, q, label, condition, **kw):
        if (
            not stages
            or stages[-1].get("at_stage_start") is not None
            or stages[-1]["label"] != label
        ):
            stages.append({"label": label, "condition": condition, "before_reach": truth(label, condition),
                           "at_stage_start": None, "reaches": []})  # fmt: skip
        r = reach(frames, q, label, condition, **kw)
        stages[-1]["reaches"].append(r.status)
        return r

    pipe.sequencer.reach = traced_reach
    episodes = []
    try:
        for s in seeds:
            stages.clear()
            held[0] = None
            r = pipe.run_episode(s)
            for st in stages:
                if st["at_stage_start"] is not None and st["condition"] == "grasp":
                    moved = np.subtract(st["at_stage_start"], st["before_reach"])
                    st["knocked"] = bool(np.linalg.norm(moved) > 0.02)
            episodes.append({"seed": s, "success": bool(r.success),
                             "stages_completed": int(r.stages_completed),
                             "steps": [x.steps for x in r.stages], "stages": list(stages)})  # fmt: skip
            print(
                f"seed {s}: success={r.success:d} steps={episodes[-1]['steps']} knocked="
                f"{[st.get('knocked') for st in stages if st['condition'] == 'grasp']}",
                flush=True,
            )
    finally:
        scene.close()
    grasps = [st for e in episodes for st in e["stages"] if "knocked" in st]
    out = {"task": f"robosuite:{a.task}", "grasp_clearance": a.grasp_clearance,
           "grasp_approach": scene.seq_cfg.grasp_approach,
           "close_above": policy.close_above, "stage_timeout": pipe.timeout, "seeds": seeds,
           "successes": sum(e["success"] for e in episodes), "episodes": len(episodes),
           "grasp_reaches_knocking_the_object": sum(st["knocked"] for st in grasps),
           "grasp_reaches": len(grasps), "per_episode": episodes}  # fmt: skip
    write_json(a.json, out)
    print(json.dumps({k: v for k, v in out.items() if k != "per_episode"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
