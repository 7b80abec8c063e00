"""Memory and step cost of the multi-handle batch vs number of distinct handles (100/500/1,000).

For each N builds the articulated skill (`--skill`, default grasp_handle) with
`num_handles=N` (`envs_mjx.assets.articulated.handle_set`: typed per-world slots), wraps it
for training with the door/drawer randomisation over `--worlds` worlds (each world draws its
handle per reset), and runs `--steps` jitted env steps. Reports the handle-table bytes
(geometry/key-point rows, exact from the arrays), the skill's per-handle tables (pre-grasps,
open/close start states), bytes per handle, how many distinct handles the batch holds, the
device's in-use/peak memory when the backend exposes `memory_stats()` (GPU), the compiled
step's temp/argument sizes, construction/compile times and the per-step wall time.
`--baseline` adds the single-handle env (N = 0) first, in the same process, so the step-time
ratio is measured on the same machine and run; steps are timed as one jitted `lax.scan` of
`--steps` steps after two warm-up calls, and `program` is that scan's memory analysis. The
scripted grasp check (`--grasp-check`) is off by default: it simulates 80 control steps per
candidate (see the report numbers) and is not what this benchmark measures. Writes JSON atomically.

    python benchmarks/multi_handle_memory.py --handles 100,500,1000 --worlds 4096 --steps 20 \\
        --baseline --out benchmarks/results/$(date +%F)_multi_handle_memory_h100.json
    python benchmarks/multi_handle_memory.py --handles 8,16 --worlds 8 --steps 3 --baseline \\
        --grasp-candidates 8 --out /tmp/mh.json  # CPU
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import mujoco
import numpy as np

import envs_mjx
from genjax.atomic import write_json


def _mem() -> dict:
    stats = jax.devices()[0].memory_stats() or {}
    return {k: int(stats[k]) for k in ("bytes_in_use", "peak_bytes_in_use") if k in stats}


def _nbytes(tree) -> int:
    return int(sum(x.nbytes for x in jax.tree.leaves(tree)))


def run(n: int, a) -> dict:
    over = dict(
        num_handles=n,
        grasp_check=a.grasp_check,
        grasp_candidates=a.grasp_candidates,
        num_grasps=a.num_grasps,
        impl=a.impl,
    )
    if a.skill in ("open", "close"):
        over.update(start_candidates=a.start_candidates, num_start_states=a.start_states)
    mem0 = _mem()
    t0 = time.time()
    env = envs_mjx.make(a.skill, **over)
    t_build = time.time() - t0
    mem_env = _mem()
    skill_tables = {"grasp_pos": env._grasp_pos, "grasp_rot": env._grasp_rot}
    if hasattr(env, "_starts"):
        skill_tables["starts"] = env._starts
    out = {"handles": n, "worlds": a.worlds, "steps": a.steps, "construct_s": round(t_build, 2)}
    if n:
        table = env._htable
        out.update(
            slots=list(env.handle_set.slot_types),
            handle_table_bytes=_nbytes(table),
            handle_table_bytes_per_handle=table.bytes_per_handle(),
            skill_table_bytes=_nbytes(skill_tables),
            bytes_per_handle=table.bytes_per_handle() + _nbytes(skill_tables) // n,
            handles_with_grasps=int(env.has_grasps.sum()),
        )
    benv = envs_mjx.wrap_for_training(
        env, randomization_fn=env.randomization_fn(), num_worlds=a.worlds
    )
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.worlds)
    t0 = time.time()
    s = jax.block_until_ready(jax.jit(benv.reset)(keys))
    t_reset = time.time() - t0
    shape = (a.worlds, env.action_size)

    def rollout(s, ks):  # `steps` env steps under uniform random actions, one program
        def body(s, k):
            return benv.step(s, jax.random.uniform(k, shape, minval=-1, maxval=1)), None

        return jax.lax.scan(body, s, ks)[0]

    ks = jax.random.split(jax.random.PRNGKey(a.seed + 1), max(a.steps, 1))
    t0 = time.time()
    step = jax.jit(rollout).lower(s, ks).compile()
    t_compile = time.time() - t0
    for _ in range(2):  # warm-up twice (a jitted program can run slower on its first calls)
        s = jax.block_until_ready(step(s, ks))
    t0 = time.time()
    s = jax.block_until_ready(step(s, ks))
    t_step = (time.time() - t0) / max(a.steps, 1)
    out.update(
        distinct_handles_in_batch=int(len(np.unique(np.asarray(s.data.userdata[:, 0]))))
        if n
        else 1,
        finite=bool(np.all(np.isfinite(np.asarray(s.obs)))),
        reset_compile_s=round(t_reset, 2),
        step_compile_s=round(t_compile, 2),
        step_ms=round(1e3 * t_step, 2),
        device_bytes_before_env=mem0,
        device_bytes_with_env=mem_env,
        device_bytes_after_run=_mem(),
    )
    ma = step.memory_analysis()
    if ma is not None:
        out["program"] = {
            k: int(getattr(ma, k))
            for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")
            if hasattr(ma, k)
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--handles", default="100,500,1000", help="comma-separated handle counts")
    p.add_argument("--skill", default="grasp_handle", choices=("grasp_handle", "open", "close"))
    p.add_argument("--worlds", type=int, default=4096, help="worlds in the batch")
    p.add_argument("--steps", type=int, default=20, help="timed env steps after a warm-up")
    p.add_argument("--baseline", action="store_true", help="also run the single-handle env")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--grasp-check", action="store_true", help="run the scripted grasp check")
    p.add_argument("--grasp-candidates", type=int, default=32, help="candidates per handle")
    p.add_argument("--num-grasps", type=int, default=64, help="pre-grasps kept per handle")
    p.add_argument("--start-candidates", type=int, default=16, help="open/close, per handle")
    p.add_argument("--start-states", type=int, default=16, help="open/close, kept per handle")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)
    counts = ([0] if a.baseline else []) + [int(x) for x in a.handles.split(",")]
    rows = []
    for n in counts:
        rows.append(run(n, a))
        print(json.dumps(rows[-1]), flush=True)
        # Rewritten (atomically) after every row: a run cut by a time limit keeps its rows.
        write_json(a.out, _record(a, rows, complete=len(rows) == len(counts)))
    return 0


def _record(a, rows: list[dict], complete: bool) -> dict:
    base = next((r for r in rows if r["handles"] == 0), None)
    if base is not None:
        for r in rows:
            r["step_time_ratio_vs_single"] = round(r["step_ms"] / base["step_ms"], 3)
    return {
        "benchmark": "multi_handle_memory",
        "skill": a.skill,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "args": vars(a),
        "complete": complete,
        "results": rows,
    }


if __name__ == "__main__":
    raise SystemExit(main())
