"""What bounds pick success: robustness of the kept pre-grasps, and the scripted expert.

1. Grasp robustness: every pre-grasp the env kept (`env.grasps`, after its grasp check) is
   re-checked in `--trials` fresh perturbed trials (`PickEnv.scripted_grasp_success` with new
   keys: random workspace pose and yaw, 3 mm / 0.05 rad hand noise). The mean is the success a
   policy that reaches a kept grasp (about as precisely as the noise) can expect.
2. Expert ceiling: `PickEnv.expert_action` (privileged scripted reaching to the nearest
   pre-grasp) over `--worlds` x `--episodes` training-env episodes (auto-reset, scripted
   close + lift), success rate and the final TCP-to-target error of failures.

    python benchmarks/pick_ceiling.py --worlds 128 --episodes 2 --trials 12 \
        --env '{"num_clutter": 0, "num_obstacles": 0}' --json /tmp/pick_ceiling.json

Writes JSON atomically. Runs on CPU in minutes (compiles included).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from genjax.datagen.shards import write_json_atomic


def grasp_robustness(env, trials: int, seed: int) -> dict:
    g = env.grasps
    n = len(g)
    keys = jax.random.split(jax.random.PRNGKey(seed), n * trials).reshape(n, trials, -1)
    one = lambda p, r, k: env.scripted_grasp_success(p, r, None, k)  # noqa: E731
    check = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, None, 0))))
    t = time.perf_counter()
    ok = np.asarray(check(jnp.asarray(g.pos, jnp.float32), jnp.asarray(g.rot, jnp.float32), keys))
    rate = ok.mean(axis=1)
    return {
        "kept_grasps": n,
        "trials": trials,
        "mean_success": float(rate.mean()),
        "frac_grasps_ge_0.9": float((rate >= 0.9).mean()),
        "min_success": float(rate.min()),
        "wall_s": round(time.perf_counter() - t, 1),
    }


def expert_ceiling(env, worlds: int, episodes: int, seed: int) -> dict:
    benv = envs_mjx.wrap_for_training(env)
    T = env.config.episode_length

    @jax.jit
    def episode(s):
        def body(s, _):
            s = benv.step(s, jax.vmap(env.expert_action)(s))
            return s, (s.done, s.metrics["success"])

        return jax.lax.scan(body, s, None, length=T)

    t = time.perf_counter()
    s = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(seed), worlds))
    out = []
    for _ in range(episodes):
        s, (done, success) = episode(s)
        done, success = np.asarray(done), np.asarray(success)
        out.append(success[done > 0])
    succ = np.concatenate(out)
    return {
        "worlds": worlds,
        "episodes": int(len(succ)),
        "success": float(succ.mean()),
        "wall_s": round(time.perf_counter() - t, 1),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="{}", help="JSON dict of pick env overrides")
    p.add_argument("--trials", type=int, default=12, help="fresh perturbed trials per kept grasp")
    p.add_argument("--worlds", type=int, default=128, help="expert-ceiling worlds")
    p.add_argument("--episodes", type=int, default=2, help="expert episodes per world")
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--json", default=None, help="write results here")
    args = p.parse_args(argv)
    overrides = json.loads(args.env)
    env = envs_mjx.make("pick", **overrides)
    res = {
        "env_overrides": overrides,
        "grasp_check_trials": env.config.grasp_check_trials,
        "backend": jax.default_backend(),
        "grasps": grasp_robustness(env, args.trials, args.seed),
    }
    print("grasps", res["grasps"], flush=True)
    if args.worlds > 0:
        res["expert"] = expert_ceiling(env, args.worlds, args.episodes, args.seed)
        print("expert", res["expert"], flush=True)
    if args.json:
        write_json_atomic(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
