"""How often does a skill's reset start the arm off its sampled start pose? Runs `reset` of a
skill in many worlds and counts starts whose IK error (m + rad, `info['ik_error']`) exceeds a
tolerance, once per `init_ik_tries` value: 0 = the start sampler alone (one draw, used whether
the arm reaches it or not), N = up to N draws, each with its half-turn twin, the first reached
(`PickEnv._reachable_start`, `GraspHandleEnv._reachable_start`); each row also times one
batched reset against one batched env step in the same process (what the retry costs).

Usage: python benchmarks/start_reach.py [--skill pick|grasp_handle] [--worlds 1024]
  [--tries 0,4] [--set FIELD=VALUE ...] [--json OUT]   (CPU: MuJoCo Warp on its LLVM device)
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.core.config import ConfigError, parse_assignments
from envs_mjx.core.wrappers import wrap_for_training
from genjax.atomic import write_json


def _best_of(fn, args: tuple, n: int) -> float:
    """Best wall time (s) of n calls of a compiled fn(*args)."""
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--skill", default="pick", choices=("pick", "grasp_handle"))
    ap.add_argument("--worlds", type=int, default=1024)
    ap.add_argument("--tries", default="0,4", help="init_ik_tries values, comma-separated")
    ap.add_argument("--impl", default="warp", choices=("warp", "jax"))
    ap.add_argument("--tolerance", type=float, default=0.01, help="IK error counted as a miss")
    ap.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="env config override, e.g. object_family=cylinder or asset.kind=drawer",
    )
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    try:
        sets = parse_assignments(a.set)
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
    out = {"skill": a.skill, "worlds": a.worlds, "impl": a.impl, "tolerance": a.tolerance,
           "overrides": sets, "backend": jax.default_backend(), "rows": []}
    for tries in [int(t) for t in a.tries.split(",")]:
        kw = dict(sets, impl=a.impl, init_ik_tries=tries)
        if a.impl == "warp":
            kw["naconmax"] = 48 * a.worlds
        env = envs_mjx.make(a.skill, **kw)
        t0 = time.time()
        keys = jax.random.split(jax.random.PRNGKey(0), a.worlds)
        benv = wrap_for_training(
            env, env.episode_length, 1, env.randomization_fn(), num_worlds=a.worlds
        )  # MuJoCo Warp steps only batched worlds (VmapWrapper)
        reset, step = jax.jit(benv.reset), jax.jit(benv.step)
        s = reset(keys)
        err = np.asarray(s.info["ik_error"])
        act = jnp.zeros((a.worlds, env.action_size))
        jax.block_until_ready(step(s, act))  # compile
        # Steady state, in this process: one batched reset against one batched env step (an
        # episode is episode_length steps per reset).
        reset_s = _best_of(reset, (jax.random.split(jax.random.PRNGKey(1), a.worlds),), 3)
        step_s = _best_of(step, (s, act), 3)
        row = {
            "init_ik_tries": tries,
            "missed": int((err > a.tolerance).sum()),
            "missed_over_0.05": int((err > 0.05).sum()),
            "ik_error_quantiles_50_90_99_100": np.round(np.percentile(err, [50, 90, 99, 100]), 4).tolist(),
            "reset_ms": round(1e3 * reset_s, 2),
            "step_ms": round(1e3 * step_s, 2),
            "reset_over_episode_steps": round(reset_s / (step_s * env.episode_length), 4),
            "wall_s": round(time.time() - t0, 1),
        }
        out["rows"].append(row)
        print(json.dumps(row), flush=True)
        if a.json:
            write_json(a.json, out)  # partial results survive an interruption
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
