"""Collision-check cost of PSL's reach planning on a real robosuite camera cloud (CPU, the
robosuite peer venv): the host k-d tree for the voxelised cloud vs the JAX kernel.

Builds the sequencer's obstacle spheres from robosuite's cameras at an episode's start (the
scene cloud, `collision_voxel` cells), then checks the same random configurations near the
start joints with both checkers (`CheckerConfig.cloud_tree_min` default vs 0), interleaved
over `--repeats`, in batches of `--batch` (OMPL's motion validator asks for one densified
edge, ~10-30 configurations, per call). Both are warmed up twice per shape first; compile
times are reported apart. Verdicts must agree. Writes JSON atomically.

    MUJOCO_GL=egl python benchmarks/psl_check_cost.py --task PickPlaceCanBread --json OUT
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from genjax.atomic import write_json


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="PickPlaceCanBread", help="robosuite task with a PSL mapping")
    p.add_argument("--seed", type=int, default=0, help="episode seed (robosuite's placement)")
    p.add_argument("--configs", type=int, default=4096, help="configurations per arm and repeat")
    p.add_argument("--batch", type=int, default=16, help="configurations per check call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", required=True, help="JSON file to write")
    a = p.parse_args(argv)

    from genjax.deploy.plan import perception as P
    from genjax.deploy.plan import robosuite_scene as R
    from genjax.deploy.plan.sequencing import obstacle_spheres
    from genjax.planning import CollisionChecker

    scene = R.RobosuiteScene(a.task, seed=a.seed)
    try:
        scene.reset(a.seed)
        cloud = P.scene_cloud(scene.frames(), scene.segmenter, (), scene.cloud)
        q0 = np.asarray(scene.q, np.float32)
    finally:
        scene.close()
    seq = scene.seq_cfg
    obs = obstacle_spheres(cloud, seq.collision_voxel)
    rng = np.random.default_rng(a.seed)
    arms = {
        "tree": seq.checker,
        "kernel": dataclasses.replace(seq.checker, cloud_tree_min=0),
    }
    checkers, compile_s = {}, {}
    for name, cfg in arms.items():
        t0 = time.perf_counter()
        ck = CollisionChecker(obs, cfg, getattr(scene, "kinematics", None))
        for _ in range(2):
            ck.check(np.repeat(q0[None], a.batch, 0))
        compile_s[name] = time.perf_counter() - t0
        checkers[name] = ck
    rows = {name: [] for name in arms}
    agree = True
    for _ in range(a.repeats):
        qs = np.clip(
            q0 + rng.uniform(-0.8, 0.8, (a.configs, 7)).astype(np.float32),
            checkers["tree"].lower,
            checkers["tree"].upper,
        )
        verdicts = {}
        for name, ck in checkers.items():
            t0 = time.perf_counter()
            v = np.concatenate([ck.check(qs[i : i + a.batch]) for i in range(0, len(qs), a.batch)])
            rows[name].append((time.perf_counter() - t0) / len(qs) * 1e3)
            verdicts[name] = v
        agree &= bool(np.array_equal(verdicts["tree"], verdicts["kernel"]))
    ms = {k: float(np.median(v)) for k, v in rows.items()}
    out = {
        "benchmark": "psl_check_cost",
        "task": f"robosuite:{a.task}",
        "seed": a.seed,
        "cloud_points": int(len(cloud)),
        "obstacle_spheres": int(len(obs.sphere_pos)),
        "collision_voxel": seq.collision_voxel,
        "batch": a.batch,
        "configs_per_repeat": a.configs,
        "free_fraction": float(verdicts["tree"].mean()),
        "ms_per_config": ms,
        "ms_per_config_all": rows,
        "kernel_over_tree": ms["kernel"] / ms["tree"],
        "setup_and_warmup_s": compile_s,
        "verdicts_agree": agree,
    }
    write_json(a.json, out)
    print(json.dumps({k: v for k, v in out.items() if k != "ms_per_config_all"}))
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
