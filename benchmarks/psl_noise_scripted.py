"""How much pose noise can a local policy absorb in the MJX PSL tasks? (CPU, no learning.)

The thesis' pose-noise ablation (RS-Can: PSL 1.0 / 1.0 / 1.0 / .75 / 0 at sigma 0 / 0.01 /
0.025 / 0.1 / 0.5) corrupts the Sequencing Module's pose estimate; the local policy must then
make up the error inside the stage's 25 steps from what it observes. Here the privileged
scripted local policy (`expert_action`: true object state, straight to the grasp point, lift,
lower onto the place point, release) runs whole episodes of `psl_pick_place` (or
`psl_nut_peg`) with `pose_noise` sigma on the pre-pose and the uniform `approach_noise` off:
how a fixed, straight-line local policy degrades with sigma inside the 25-step stage budget
(stages met, timed out). A baseline, not a ceiling: PSL-PPO (`psl_noise_gpu.sh`, GPU) is the
measurement the thesis' table compares with.

    python benchmarks/psl_noise_scripted.py --worlds 64 --sigmas 0 0.01 0.025 0.1 0.5 --json OUT
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from genjax.atomic import write_json


def run(task: str, sigma: float, worlds: int, seed: int, impl: str) -> dict:
    """One batch of `worlds` episodes under `pose_noise` sigma: success and stage counts."""
    t0 = time.time()
    env = envs_mjx.make(task, approach_noise=0.0, pose_noise=sigma, impl=impl)
    kw = {"retract_above": 0.025, "gain": 5.0} if task == "psl_nut_peg" else {}

    def step(carry, _):
        s, done, succ, met, timed = carry
        s = jax.vmap(env.step)(s, jax.vmap(lambda x: env.expert_action(x, **kw))(s))
        alive = 1.0 - done
        succ = succ + alive * s.metrics["success"]
        met = met + alive * s.metrics["stage_complete"]
        timed = timed + alive * s.metrics["stage_timeout"]
        return (s, jnp.maximum(done, s.done), succ, met, timed), None

    @jax.jit
    def episodes(keys):
        s = jax.vmap(env.reset)(keys)
        z = jnp.zeros(worlds)
        (_, done, succ, met, timed), _ = jax.lax.scan(
            step, (s, z, z, z, z), None, length=env.episode_length
        )
        return done, succ, met, timed

    keys = jax.random.split(jax.random.PRNGKey(seed), worlds)
    done, succ, met, timed = (np.asarray(x) for x in episodes(keys))
    return {
        "sigma": sigma,
        "episodes": worlds,
        "success_rate": float(succ.mean()),
        "avg_stages_completed": float(met.mean()),
        "avg_stage_timeouts": float(timed.mean()),
        "ended": float(done.mean()),
        "seconds": round(time.time() - t0, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="psl_pick_place", choices=("psl_pick_place", "psl_nut_peg"))
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.01, 0.025, 0.1, 0.5])
    p.add_argument("--worlds", type=int, default=64, help="episodes per sigma (one batch)")
    p.add_argument("--seed", type=int, default=0, help="episode keys (the same for every sigma)")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--json", default="")
    a = p.parse_args()
    runs = []
    for sigma in a.sigmas:
        runs.append(run(a.task, sigma, a.worlds, a.seed, a.impl))
        print(runs[-1], flush=True)
    if a.json:
        write_json(a.json, {"task": a.task, "policy": "expert_action (privileged, scripted)",
                            "approach_noise": 0.0, "runs": runs}, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
