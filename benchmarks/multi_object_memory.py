"""Device memory of the multi-object batch vs number of distinct objects (100/500/1,000).

For each N: builds N procedural objects (`envs_mjx.assets.multi.make_object_set`), puts
their tables on the device, and runs one jitted batch of `--worlds` worlds (plane + the
slot body; world w holds object w % N) for `--steps` physics steps, checking every world
rests at its own object's height. Reports table bytes (exact, from the arrays), bytes per
object, the device's peak/in-use memory when the backend exposes `memory_stats()` (GPU),
the compiled program's temp/argument sizes, and wall times. Writes JSON atomically.

    python benchmarks/multi_object_memory.py --objects 100,500,1000 --worlds 4096 \
        --out benchmarks/results/$(date +%F)_multi_object_memory_h100.json
    python benchmarks/multi_object_memory.py --objects 8,16 --worlds 16 --steps 50 --out /tmp/m.json  # CPU
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.assets import multi
from genjax.atomic import write_json


def _scene(objset: multi.ObjectSet, timestep: float):
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05])
    multi.add_object_slots(spec, objset, "object", pos=(0.0, 0.0, 0.3))
    m = spec.compile()
    return m, multi.SlotLayout.from_model(m, "object", objset.slots)


def _mem() -> dict:
    stats = jax.devices()[0].memory_stats() or {}
    return {k: int(stats[k]) for k in ("bytes_in_use", "peak_bytes_in_use") if k in stats}


def run(n: int, worlds: int, steps: int, slots: int, max_vertices: int, seed: int) -> dict:
    t0 = time.time()
    objset = multi.make_object_set(n, seed, (0.06, 0.12), slots, max_vertices)
    t_build = time.time() - t0
    m, layout = _scene(objset, 0.004)
    mx = mjx.put_model(m)
    mem0 = _mem()
    table = objset.table()
    jax.block_until_ready(table)
    mem_table = _mem()
    ids = jnp.arange(worlds, dtype=jnp.int32) % n

    def drop(oid):
        model = table.apply(mx, oid, layout)
        d = mjx.make_data(model)
        d = d.replace(qpos=d.qpos.at[2].set(table.rest_height[oid] + 0.01))
        d, _ = jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, (), steps)
        return d.qpos[2]

    fn = jax.jit(jax.vmap(drop))
    t0 = time.time()
    compiled = fn.lower(ids).compile()
    t_compile = time.time() - t0
    t0 = time.time()
    z = np.asarray(jax.block_until_ready(compiled(ids)))
    t_run = time.time() - t0
    err = np.abs(z - objset.rest_height[np.asarray(ids)])
    ma = compiled.memory_analysis()
    table_bytes = int(sum(x.nbytes for x in jax.tree.leaves(table)))
    out = {
        "objects": n,
        "worlds": worlds,
        "steps": steps,
        "slots": slots,
        "max_hull_vertices": max_vertices,
        "distinct_objects_in_batch": int(len(np.unique(np.asarray(ids)))),
        "table_bytes": table_bytes,
        "bytes_per_object": table.bytes_per_object(),
        "convex_shapes": [{k: list(v.shape[1:]) for k, v in c.items()} for c in objset.convex],
        "rest_height_err_p95_m": float(np.percentile(err, 95)),
        "build_s": round(t_build, 2),
        "compile_s": round(t_compile, 2),
        "run_s": round(t_run, 3),
        "device_bytes_before_table": mem0,
        "device_bytes_with_table": mem_table,
        "device_bytes_after_run": _mem(),
    }
    if ma is not None:
        out["program"] = {
            k: int(getattr(ma, k))
            for k in (
                "argument_size_in_bytes",
                "output_size_in_bytes",
                "temp_size_in_bytes",
                "generated_code_size_in_bytes",
            )
            if hasattr(ma, k)
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--objects", default="100,500,1000", help="comma-separated numbers of distinct objects"
    )
    p.add_argument("--worlds", type=int, default=4096, help="worlds in the batch")
    p.add_argument("--steps", type=int, default=100, help="physics steps per world")
    p.add_argument("--slots", type=int, default=1, help="collision hulls per object")
    p.add_argument("--max-vertices", type=int, default=32, help="vertex cap per hull")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="JSON file to write")
    a = p.parse_args(argv)
    rows = []
    for n in (int(x) for x in a.objects.split(",")):
        rows.append(run(n, a.worlds, a.steps, a.slots, a.max_vertices, a.seed))
        print(json.dumps(rows[-1]), flush=True)
    rec = {
        "benchmark": "multi_object_memory",
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "results": rows,
    }
    write_json(a.out, rec)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
