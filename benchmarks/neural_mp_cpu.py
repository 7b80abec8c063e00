"""CPU benchmark of the Neural MP data engine (issue 5): scene generation time, batched
sphere-model collision checks/s, expert success and CPU-seconds per accepted smoothed
trajectory, by planner. Run on the machine whose CPUs you report:

    python benchmarks/neural_mp_cpu.py --scenes 3 --problems 4 --budget 2.0 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np

from envs_mjx.assets.scenes import generate_scene, sample_problems
from genjax.atomic import write_json
from genjax.planning import (
    CheckerConfig,
    CollisionChecker,
    ExpertConfig,
    Obstacles,
    plan,
    smooth_path,
)


def _obstacles(problem) -> Obstacles:
    boxes, spheres = [], []
    for o in problem.obstacles:
        if o["type"] == "box":
            boxes.append((o["position"], o["quaternion_wxyz"], o["half_extents"]))
        elif o["type"] == "sphere":
            spheres.append((o["position"], o["radius"]))
        elif o["type"] == "cylinder":  # bounding box of the cylinder
            r, h = o["radius"], o["half_length"]
            boxes.append((o["position"], o["quaternion_wxyz"], [r, r, h]))
        # meshes: the exact checker handles them; the sphere checker skips them here
    return Obstacles.make(boxes=boxes, spheres=spheres)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--problems", type=int, default=4, help="problems per scene")
    ap.add_argument("--budget", type=float, default=2.0, help="planner time budget (s)")
    ap.add_argument("--planners", default="BITstar,AORRTC,RRTConnect")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    t0 = time.perf_counter()
    scenes = [generate_scene(seed) for seed in range(args.scenes)]
    scene_s = (time.perf_counter() - t0) / args.scenes
    t0 = time.perf_counter()
    problems = [p for i, s in enumerate(scenes) for p in sample_problems(s, args.problems, seed=i)]
    sample_s = (time.perf_counter() - t0) / max(len(problems), 1)

    # Batched collision checks/s on the first problem's obstacles.
    checker = CollisionChecker(_obstacles(problems[0]), CheckerConfig())
    rng = np.random.default_rng(0)
    kin_lo = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # Franka
    kin_hi = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])  # limits, rad
    qs = rng.uniform(kin_lo, kin_hi, (4096, 7)).astype(np.float32)
    checker.check(qs)
    t0 = time.perf_counter()
    for _ in range(5):
        checker.check(qs)
    checks_per_s = 5 * len(qs) / (time.perf_counter() - t0)

    rows = {}
    for name in args.planners.split(","):
        cfg = ExpertConfig(planner=name, time_limit=args.budget)
        ok = exact = relab = 0
        cpu0 = time.process_time()
        by_type: dict[str, list[int]] = {}
        for p in problems:
            held = None
            if p.in_hand and p.in_hand.get("type") == "box":
                held = (
                    p.in_hand["position"],
                    p.in_hand["quaternion_wxyz"],
                    p.in_hand["half_extents"],
                )
            ck = CollisionChecker(_obstacles(p), CheckerConfig(), held_box=held)
            res = plan(ck, np.asarray(p.start), np.asarray(p.goal), cfg)
            good = False
            if res.path is not None:
                sm = smooth_path(res.path, checker=ck)
                good = bool(sm.ok)
            ok += good
            exact += bool(res.exact)
            relab += bool(res.relabelled)
            kind = ("tight" if "_tight" in p.name else "free") + ("+inhand" if p.in_hand else "")
            by_type.setdefault(kind, []).append(int(good))
        cpu = time.process_time() - cpu0
        rows[name] = {
            "problems": len(problems),
            "accepted_smoothed": ok,
            "exact": exact,
            "relabelled": relab,
            "cpu_s_total": round(cpu, 1),
            "cpu_s_per_accepted": round(cpu / ok, 1) if ok else None,
            "success_by_type": {k: f"{sum(v)}/{len(v)}" for k, v in by_type.items()},
        }
        print(name, rows[name], flush=True)

    out = {
        "name": "neural_mp_data_engine_cpu",
        "command": f"python benchmarks/neural_mp_cpu.py --scenes {args.scenes} --problems {args.problems} --budget {args.budget}",
        "machine": f"{os.cpu_count()}-core CPU ({platform.processor() or platform.machine()})",
        "date": time.strftime("%Y-%m-%d"),
        "versions": {"python": platform.python_version(), "jax": jax.__version__},
        "scene_generation_s": round(scene_s, 3),
        "problem_sampling_s_per_problem": round(sample_s, 3),
        "sphere_checks_per_s_batched_4096": round(checks_per_s),
        "obstacles_per_problem_mean": round(
            float(np.mean([len(p.obstacles) for p in problems])), 1
        ),
        "planners": rows,
    }
    print(json.dumps(out), flush=True)
    if args.json:
        write_json(args.json, out, indent=1)


if __name__ == "__main__":
    main()
