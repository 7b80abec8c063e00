"""Can place succeed as built, and which success test does it meet? (CPU, no learning.)

A privileged scripted expert (the slow test's: move the held object over the target, its
centre 4 mm above the picking height, no turn) runs the `place` env's episode from its
grasped start states, then the env's own scripted release and success test. Each final
state is also scored by the earlier test, which matched the held object's down axis only
against the reward's rest-pose faces (`rest_max_stable` diverse stable faces) instead of
every stable face and a round side's roll (`rest_poses.object_stable_faces`), so the two
tests are compared on the same episodes. Per episode: the final angle (deg) from the
object's down axis to the nearest accepted down axis and to the nearest reward-set face,
and the final xy distance to the target.

`--policy blind` moves the held object straight down over its own start xy instead (what a
wrist-camera student can do on a bare table: it sees the table, not the target), so with
`--target-xy-noise` -1 (the picking pose, off the start by up to 0.1 m in x and y) it bounds
what such a student can reach, and with 0 (ManipGen's target below the held object) it shows
the task is then solvable without seeing the target.

    python benchmarks/place_expert.py --object-family capsule --worlds 64 --json OUT
    python benchmarks/place_expert.py --impl jax --policy blind --target-xy-noise -1 0
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.robots.panda.kinematics import quat_to_mat
from genjax.atomic import write_json


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--object-family", default="capsule")
    p.add_argument("--impl", default="warp", choices=("warp", "jax"))
    p.add_argument("--worlds", type=int, default=64, help="episodes (one batch)")
    p.add_argument("--states", type=int, default=32, help="grasped start states built")
    p.add_argument("--steps", type=int, default=0, help="episode steps (0: the env's)")
    p.add_argument("--policy", default="privileged", choices=("privileged", "blind"),
                   help="over the target (privileged) or straight down over the start (blind)")  # fmt: skip
    p.add_argument("--target-xy-noise", type=float, nargs="*", default=None,
                   help="PlaceConfig.target_xy_noise values, one run each (default: the env's)")  # fmt: skip
    p.add_argument("--json", default="")
    a = p.parse_args()
    kw = {"impl": a.impl, "object_family": a.object_family, "num_start_states": a.states}
    if a.impl == "warp":
        kw["naconmax"] = 48 * max(a.worlds, 512)
    runs = [run(a, kw if r is None else {**kw, "target_xy_noise": r})
            for r in (a.target_xy_noise or [None])]  # fmt: skip
    res = runs[0] if len(runs) == 1 else {"policy": a.policy, "runs": runs}
    if a.json:
        write_json(a.json, res, indent=1)


def run(a, kw: dict) -> dict:
    t0 = time.time()
    env = envs_mjx.make("place", **kw)
    build_s = time.time() - t0
    cfg = env.config
    steps = a.steps or cfg.episode_length
    q = env._obj_qadr

    def act(s, start_xy):
        obj = s.data.qpos[q : q + 3]
        goal = s.info["target_pos"] + jnp.array([0.0, 0.0, 0.004])
        if a.policy == "blind":  # the target's height (the table is in view), the start's xy
            goal = goal.at[:2].set(start_xy)
        return jnp.concatenate([jnp.clip((goal - obj) / 0.05, -0.5, 0.5), jnp.zeros(3)])

    def nearest_deg(data, faces):
        down = quat_to_mat(data.qpos[q + 3 : q + 7]).T @ jnp.array([0.0, 0.0, -1.0])
        return jnp.degrees(jnp.min(jnp.arccos(jnp.clip(faces @ down, -1.0, 1.0))))

    def old_test(data, info):  # the earlier success test: the reward-set faces only
        down = quat_to_mat(data.qpos[q + 3 : q + 7]).T @ jnp.array([0.0, 0.0, -1.0])
        ang = jnp.arccos(jnp.clip(env._rest_down @ down, -1.0, 1.0))
        z = data.qpos[q + 2]
        at_rest = jnp.any(
            (ang < cfg.rest_angle_tol) & (jnp.abs(z - env._rest_z) < cfg.rest_height_tol)
        )
        d_xy = jnp.linalg.norm(data.qpos[q : q + 2] - info["target_pos"][:2])
        return at_rest & (d_xy < cfg.success_xy)

    def episode(k):
        s = env.reset(k)
        start_xy = s.data.qpos[q : q + 2]
        s, _ = jax.lax.scan(lambda s, _: (env.policy_step(s, act(s, start_xy)), None), s, (), steps)
        s = env.terminal_phase(s)
        return {
            "success": s.metrics["success"],
            "success_old_test": old_test(s.data, s.info).astype(jnp.float32),
            "place_xy_m": s.metrics["place_xy"],
            "deg_to_stable_face": nearest_deg(s.data, env._stable_down),
            "deg_to_reward_face": nearest_deg(s.data, env._rest_down),
            "target_from_start_m": jnp.linalg.norm(s.info["target_pos"][:2] - start_xy),
        }

    t1 = time.time()
    out = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), a.worlds))
    out = {k: np.asarray(v) for k, v in out.items()}
    res = {
        "object_family": a.object_family,
        "impl": a.impl,
        "policy": a.policy,
        "target_xy_noise": float(cfg.target_xy_noise),
        "episodes": a.worlds,
        "episode_steps": steps,
        "start_states": a.states,
        "success_down_axes": int(len(env.stable_faces[0][1])),  # stable faces + roll arcs
        "reward_faces": int(len(np.unique(env.rest_poses[0].stable_id))),
        "success": float(out["success"].mean()),
        "success_old_test": float(out["success_old_test"].mean()),
        "place_xy_within_success_xy": float(np.mean(out["place_xy_m"] < cfg.success_xy)),
        "target_within_success_xy_of_start": float(
            np.mean(out["target_from_start_m"] < cfg.success_xy)
        ),
        "per_episode": {k: np.round(v, 3).tolist() for k, v in out.items()},
        "build_s": round(build_s, 1),
        "rollout_s": round(time.time() - t1, 1),
    }
    print(json.dumps({k: v for k, v in res.items() if k != "per_episode"}), flush=True)
    return res


if __name__ == "__main__":
    main()
