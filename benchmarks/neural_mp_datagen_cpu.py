"""CPU measurement of `genjax datagen neural-mp` (issue 5): summarises a generated dataset
(CPU-seconds per accepted smoothed trajectory and expert success, overall and by problem
type) and measures collision checks/s of the sphere checker and scene generation time on
this machine. First run the generator, e.g. for ~10 minutes with 2 workers:

    genjax datagen neural-mp --num-trajectories 5000 --out /tmp/dg --workers 2 --shard-size 2
    python benchmarks/neural_mp_datagen_cpu.py --data /tmp/dg --json OUT.json [--load-log F]

(stop the generator with Ctrl-C or a kill whenever: the shards written so far are complete).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from envs_mjx.assets.scenes import generate_scene, sample_problems
from genjax.atomic import write_json
from genjax.datagen import read_dataset, read_manifest
from genjax.planning import CheckerConfig, CollisionChecker, Obstacles


def summarise(data: str) -> dict:
    p = read_dataset(data, "problems")
    t = read_dataset(data)
    m = read_manifest(data)
    out = {
        "units": m["units_done"],
        "stored_trajectories": m["num_trajectories"],
        "problems_attempted": int(len(p["accepted"])),
        "by_type": {},
    }
    kinds = sorted(set(p["problem_type"].tolist()))
    for k in [None, *kinds]:
        sel = np.ones(len(p["accepted"]), bool) if k is None else p["problem_type"] == k
        acc = int(p["accepted"][sel].sum())
        cpu = float(p["cpu_s"][sel].sum())
        row = {
            "attempted": int(sel.sum()),
            "accepted": acc,
            "success_rate": round(acc / max(int(sel.sum()), 1), 3),
            "exact_plans": int(p["exact"][sel].sum()),
            "relabelled_accepted": int((p["relabelled"] & p["accepted"])[sel].sum()),
            "cpu_s": round(cpu, 1),
            "cpu_s_per_accepted_smoothed": round(cpu / acc, 2) if acc else None,
            "cpu_s_per_stored_incl_reversed": round(cpu / (2 * acc), 2) if acc else None,
            "mean_collision_checks": round(float(p["collision_checks"][sel].mean()), 1)
            if sel.any()
            else None,
        }
        if k is None:
            out["overall"] = row
        else:
            out["by_type"][k] = row
    if len(t.get("start", [])):
        out["mean_path_length_rad"] = round(float(t["path_length"].mean()), 3)
        out["mean_duration_s"] = round(float(t["duration"].mean()), 3)
    return out


def checks_per_s() -> dict:
    """Same obstacles as `neural_mp_cpu.py` (scene 0, its first sampled problem)."""
    scene = generate_scene(0)
    prob = sample_problems(scene, 4, seed=0)[0]
    obs = Obstacles.from_shapes(prob.obstacles)
    ck = CollisionChecker(obs, CheckerConfig())
    rng = np.random.default_rng(0)
    qs = rng.uniform(ck.lower, ck.upper, (4096, 7)).astype(np.float32)
    ck.check(qs)
    ck.check(qs[:1])
    t0 = time.perf_counter()
    for _ in range(5):
        ck.check(qs)
    batched = 5 * len(qs) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for i in range(300):
        ck.check(qs[i : i + 1])
    single = 300 / (time.perf_counter() - t0)
    return {
        "obstacles": len(prob.obstacles),
        "pairs_tested": ck.n_pairs,
        "pairs_all": ck.n_pairs_all,
        "batched_4096_per_s": round(batched),
        "single_config_per_s": round(single),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a `genjax datagen neural-mp` output directory")
    ap.add_argument("--json", default=None)
    ap.add_argument("--load-log", default=None, help="file of `uptime` lines taken during the run")
    ap.add_argument("--extra", default=None, help="JSON object merged into the result")
    args = ap.parse_args()
    t0 = time.perf_counter()
    for s in range(5):
        generate_scene(100 + s)
    scene_s = (time.perf_counter() - t0) / 5
    out = {
        "name": "neural_mp_datagen_cpu",
        "machine": f"{os.cpu_count()}-core CPU ({platform.machine()})",
        "date": time.strftime("%Y-%m-%d"),
        "versions": {"python": platform.python_version()},
        "manifest_config": read_manifest(args.data)["config"],
        "dataset": summarise(args.data),
        "collision_checks": checks_per_s(),
        "scene_generation_s": round(scene_s, 3),
    }
    if args.load_log:
        loads = [
            float(line.split("load average:")[1].split(",")[0])
            for line in open(args.load_log)
            if "load average" in line
        ]
        out["load_1min_during_run"] = {
            "min": min(loads),
            "mean": round(float(np.mean(loads)), 1),
            "max": max(loads),
        }
    if args.extra:
        out.update(json.loads(args.extra))
    print(json.dumps(out, indent=1), flush=True)
    if args.json:
        write_json(args.json, out, indent=1)


if __name__ == "__main__":
    main()
