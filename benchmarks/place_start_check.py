"""Can place succeed from its start states? (CPU check, no learning.)

Builds the `place` env for one object (its grasped start states come from scripted picks),
resets a batch and reports, per start state, the angle between the held object's down axis
and the nearest of the success test's down axes (stable faces and a round side's roll,
`rest_poses.object_stable_faces`; it needs < `rest_angle_tol`, 0.2 rad, once the
object is set down without turning it over), with the object's rest-pose set. A grasp that
swings the object in the hand (a cylinder lying on its side, pinched off its centre, hangs
end-down) needs a rest pose of that orientation, or success is out of reach.

    python benchmarks/place_start_check.py --object-family cylinder --json OUT
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.robots.panda.kinematics import quat_to_mat


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--object-family", default="cylinder")
    p.add_argument("--impl", default="warp", choices=("warp", "jax"))
    p.add_argument("--states", type=int, default=16, help="start states (and worlds) checked")
    p.add_argument("--rest-max-stable", type=int, default=0, help="0: the env's default")
    p.add_argument("--json", default="")
    a = p.parse_args()
    kw = {"impl": a.impl, "object_family": a.object_family, "num_start_states": a.states}
    if a.impl == "warp":
        kw["naconmax"] = 48 * 512
    if a.rest_max_stable:
        kw["rest_max_stable"] = a.rest_max_stable
    t0 = time.time()
    env = envs_mjx.make("place", **kw)
    rp = env.rest_poses[0]
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), a.states))
    _, quat = jax.vmap(env._object_pose)(s.data.qpos)
    down = jax.vmap(lambda q: quat_to_mat(q).T @ jnp.array([0.0, 0.0, -1.0]))(quat)
    rest_down = np.asarray(env._stable_down).reshape(-1, 3)  # the success test's down axes
    ang = np.degrees(np.arccos(np.clip(np.asarray(down) @ rest_down.T, -1, 1))).min(1)
    tol = np.degrees(env.config.rest_angle_tol)
    res = {
        "object_family": a.object_family,
        "impl": a.impl,
        "rest_max_stable": env.config.rest_max_stable,
        "rest_poses": len(rp),
        "success_down_axes": len(rest_down),
        "rest_heights_m": sorted({round(float(h), 4) for h in rp.height}),
        "start_angle_to_nearest_rest_deg": np.round(ang, 1).tolist(),
        "within_tolerance": float(np.mean(ang < tol)),
        "tolerance_deg": round(float(tol), 2),
        "wall_s": round(time.time() - t0, 1),
    }
    print(json.dumps(res))
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
