"""How precise must a RAPS-PPO policy's arguments be to lift the cube? A noisy oracle on the
`raps_lift` replica under the PPO preset (`experiments.raps._common.RAPS`).

    python benchmarks/raps_precision.py --worlds 64 --sigmas 0,0.05,0.1,0.2,0.4,1 --json OUT

The oracle reads the cube - TCP offset from the observation (default initial-state noise)
and plays goto (8 cm above the cube) -> top_z_grasp (down 8 cm, close) -> lift (10 cm), the
sequence of `tests/test_raps_scripted.py`; Gaussian noise of std `sigma` (normalised action
units, as the policy's Gaussian samples them) is added to every argument, the primitive
choice stays exact. Success per sigma over `--worlds` worlds, one batch per sigma. A Gaussian
policy whose `log_std` is a free parameter moves it by at most ~`learning_rate` per Adam step,
so the sigma that still succeeds bounds how many PPO updates exploration needs from
`init_log_std`; the JSON records that bound for the preset.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run(worlds: int, sigmas: list[float], seed: int) -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs_mjx
    from envs_mjx.raps import RapsConfig, RapsWrapper
    from experiments.raps._common import RAPS

    cfg = RapsConfig(**RAPS)
    env = envs_mjx.make("raps_lift")
    w = RapsWrapper(env, cfg)
    sl, scale = cfg.arg_slices(), cfg.pos_scale

    def action(name, args):
        a = jnp.zeros(cfg.action_size).at[cfg.primitives.index(name)].set(1.0)
        return a.at[sl[name]].set(args)

    def episode(key, sigma):
        k_reset, k_noise = jax.random.split(key)
        s = w.reset(k_reset)
        offset = s.obs[-3:]  # cube - TCP (world frame)
        goto = (offset + jnp.array([0.0, 0.0, 0.08])) / scale
        plan = [("goto_pose", goto), ("top_z_grasp", jnp.array([-0.08 / scale, 1.0])),
                ("lift", jnp.array([0.1 / scale]))]  # fmt: skip
        noise = jax.random.normal(k_noise, (len(plan), 3)) * sigma
        succ = jnp.zeros(())
        for i, (name, args) in enumerate(plan):
            s = w.step(s, action(name, args + noise[i, : args.shape[0]]))
            succ = jnp.maximum(succ, s.metrics["success"])
        return succ

    batch = jax.jit(jax.vmap(episode, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(seed), worlds)
    out = []
    for sigma in sigmas:
        t0 = time.perf_counter()
        succ = np.asarray(batch(keys, jnp.float32(sigma)))
        out.append({"sigma": sigma, "success": float(succ.mean()), "worlds": worlds,
                    "wall_s": round(time.perf_counter() - t0, 1)})  # fmt: skip
        print(out[-1], flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--sigmas", default="0,0.05,0.1,0.2,0.4,1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    from experiments.raps._common import ppo

    rows = run(a.worlds, [float(x) for x in a.sigmas.split(",")], a.seed)
    pre = ppo(4096, 200, 10, 1024)
    adam_steps = pre["num_epochs"] * pre["num_envs"] * pre["unroll_length"] // pre["minibatch_size"]
    doc = {
        "benchmark": "raps_precision",
        "rows": rows,
        "ppo_adam_steps_per_update": adam_steps,
        "ppo_learning_rate": pre["learning_rate"],
        # updates for log_std to fall from 0 to log(sigma) at the Adam step bound
        "updates_to_reach_sigma": {
            str(r["sigma"]): math.ceil(-math.log(r["sigma"]) / (pre["learning_rate"] * adam_steps))
            for r in rows
            if 0 < r["sigma"] < 1
        },
    }
    if a.json:
        from genjax.atomic import write_json

        write_json(a.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
