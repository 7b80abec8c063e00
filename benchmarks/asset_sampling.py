"""Host-side build cost: antipodal pre-grasp sampling of a procedural handle set, serial vs
on threads (`envs_mjx.assets._parallel.seeded_thread_map`), in one process.

The sampling is what dominates building a many-handle grasp_handle env (`num_handles`).
Each row times the same handle set with `workers` threads after a serial run and checks
the grasps are identical. Writes JSON atomically.

    python benchmarks/asset_sampling.py --handles 40 --workers 2,4 --json OUT.json
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from envs_mjx.assets._parallel import seeded_thread_map
from envs_mjx.assets.articulated.handle_set import make_handle_set
from envs_mjx.assets.articulated.handles import sample_handle_grasps
from genjax.atomic import write_json


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--handles", type=int, default=40, help="handles in the set")
    p.add_argument("--grasps", type=int, default=64, help="pre-grasps per handle")
    p.add_argument("--workers", default="2,4", help="comma-separated thread counts to time")
    p.add_argument("--json", default="", help="write the report here")
    a = p.parse_args(argv)
    hs = make_handle_set(a.handles, 0, vertical=True)

    def sample(workers: int):
        t0 = time.perf_counter()
        out = seeded_thread_map(
            lambda h, rng: sample_handle_grasps(h, a.grasps, rng), hs.assets, 0, workers
        )
        return out, time.perf_counter() - t0

    ref, serial_s = sample(1)
    rows = []
    for w in (int(x) for x in a.workers.split(",")):
        got, s = sample(w)
        same = all(np.array_equal(x.pos, y.pos) and np.array_equal(x.rot, y.rot)
                   for x, y in zip(ref, got, strict=True))  # fmt: skip
        rows.append({"workers": w, "wall_s": round(s, 3), "speedup": round(serial_s / s, 2),
                     "identical_to_serial": bool(same)})  # fmt: skip
        print(f"{a.handles} handles: serial {serial_s:.2f} s, {w} threads {s:.2f} s "
              f"({serial_s / s:.2f}x), identical={same}")  # fmt: skip
    import datetime

    import trimesh

    report = {"date": datetime.date.today().isoformat(), "command": "python benchmarks/asset_sampling.py "
              + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
              "versions": {"python": platform.python_version(), "numpy": np.__version__,
                           "trimesh": trimesh.__version__},
              "handles": a.handles, "grasps_per_handle": a.grasps, "serial_s": round(serial_s, 3),
              "rows": rows, "cpu_count": os.cpu_count(), "machine": platform.processor() or
              platform.machine()}  # fmt: skip
    if a.json:
        write_json(a.json, report)
    return report


if __name__ == "__main__":
    main()
