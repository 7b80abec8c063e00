"""Merge `genjax mp-eval` reports (e.g. the `--shard K/N` parts of one planner) and break
them down by problem type (the problem name's suffix: free, free_inhand, tight, tight_inhand).

    python benchmarks/mp_eval_report.py --json OUT.json NAME=REPORT[,REPORT...] [NAME=...]

prints one line per planner and writes {NAME: {aggregate, by_type, tto?}} to OUT.json.
A problem evaluated in two parts counts once (the first part that holds it).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from envs_mjx.assets.scenes.problems import PROBLEM_TYPES, type_from_name
from genjax.atomic import write_json
from genjax.neural_mp.evaluate import aggregate


def merge(paths: list[str]) -> dict:
    """{planner, budget_s, aggregate, by_type, tto?, num_parts} of the union of reports."""
    results, seen, planner, budget = [], set(), None, None
    for p in paths:
        with open(p) as f:
            rep = json.load(f)
        if planner is not None and (rep["planner"], rep["budget_s"]) != (planner, budget):
            raise SystemExit(f"{p}: planner: {rep['planner']} at {rep['budget_s']} s, not {planner}")
        planner, budget = rep["planner"], rep["budget_s"]
        for r in rep["problems"]:
            if r["name"] not in seen:
                seen.add(r["name"])
                results.append(r)
    by_type = {}
    for t in (*PROBLEM_TYPES, "other"):
        rs = [r for r in results if type_from_name(r["name"]) == t]
        if rs:
            a = aggregate(rs)
            by_type[t] = {
                "n": a["num_problems"],
                "success_rate": a["success_rate"],
                "collision_rate": a["collision_rate"],
                "reached_goal_rate": a["reached_goal_rate"],
            }
    out = {
        "planner": planner,
        "budget_s": budget,
        "num_parts": len(paths),
        "aggregate": aggregate(results),
        "by_type": by_type,
    }
    if results and "tto_num_reached" in results[0]:
        reached = np.array([r.get("tto_num_reached", 0) for r in results], float)
        out["tto"] = {
            "problems_with_a_rollout_in_reach": float(np.mean(reached > 0)),
            "mean_rollouts_in_reach": float(reached.mean()),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="NAME=REPORT[,REPORT...]")
    ap.add_argument("--json", default=None, help="write the merged reports here")
    a = ap.parse_args()
    merged = {}
    for spec in a.runs:
        name, _, files = spec.partition("=")
        if not files:
            raise SystemExit(f"runs: expected NAME=REPORT[,REPORT...], got {spec!r}")
        merged[name] = m = merge(files.split(","))
        g = m["aggregate"]
        print(
            f"{name}: {g['num_problems']} problems, success {g['success_rate']:.3f}, "
            f"collision {g['collision_rate']:.3f}, median plan {g['median_planning_time_s']:.3f} s; "
            + ", ".join(f"{t} {v['success_rate']:.3f}" for t, v in m["by_type"].items())
        )
    if a.json:
        write_json(a.json, merged, indent=1)


if __name__ == "__main__":
    main()
