"""Is grasp_handle solvable as built, and what does its reward pay? A scripted expert drives the TCP to the nearest kept
pre-grasp (the reward's own key-point metric picks it): to a point `--back` m behind it along
its approach axis for the first 50 steps, then onto it; the env's own terminal phase (close +
3 cm pull) and success test follow. Per-world door/drawer randomisation as in training.
`--policy zero|random` gives the returns of standing still and of PPO's initial N(0, 1) policy;
`--policy export:DIR` runs an exported PPO expert (`genjax train grasp_handle`) in the env it
was trained in (its `env_config`; `--impl` still picks the backend), and `--env-from DIR` runs
any policy in that env. The JSON splits success by the final key-point distance to the nearest
pre-grasp: failures far from every pre-grasp are the policy's, failures on one are the grasp's.

Usage: python benchmarks/grasp_handle_expert.py [--impl warp|jax] [--worlds N] [--json OUT]
(CPU: warp compiles this env in ~30 s, jax in minutes.)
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
from envs_mjx.core.wrappers import wrap_for_training
from envs_mjx.robots.panda.kinematics import mat_to_axis_angle
from envs_mjx.skills.pick import _GRIPPER_KEYPOINTS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--impl", default="warp", choices=("warp", "jax"))
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--back", type=float, default=0.05, help="stand-off behind the pre-grasp (m)")
    p.add_argument("--kind", default="door", choices=("door", "drawer"))
    p.add_argument(
        "--policy",
        default="expert",
        help="expert; zero actions; random = N(0, 1) actions clipped to [-1, 1] (PPO's initial "
        "policy); export:DIR = an exported PPO policy",
    )
    p.add_argument("--env-from", default="", help="an export dir whose env_config to use")
    p.add_argument("--sampling", default="ball", choices=("ball", "shell"), help="init_sampling")
    p.add_argument("--json", default="")
    a = p.parse_args()
    from genjax.imitation.dagger import load_teacher  # an export's policy + its env config

    policy_fn, env_cfg = None, None
    if a.policy.startswith("export:"):
        skill, env_cfg, policy_fn = load_teacher(a.policy.split(":", 1)[1])
    elif a.policy not in ("expert", "zero", "random"):
        raise SystemExit(
            f"error: --policy: expected expert|zero|random|export:DIR, got {a.policy!r}"
        )
    if a.env_from:
        skill, env_cfg, _ = load_teacher(a.env_from)
    naconmax = 48 * max(a.worlds, 256 * 6)  # warp: the grasp check batches 6 trials per candidate
    if env_cfg is not None:  # the env the expert was trained in, as DAgger rebuilds a teacher's
        from envs_mjx.core.config import from_dict

        if skill != "grasp_handle":
            raise SystemExit(f"error: --policy/--env-from: a {skill!r} export, not grasp_handle")

        env_cfg = dict(env_cfg, impl=a.impl, **({"naconmax": naconmax} if a.impl == "warp" else {}))
        env = envs_mjx.make(skill, config=from_dict(type(envs_mjx.default_config(skill)), env_cfg))
    else:
        kw = {"impl": a.impl, "grasp_candidates": 256, "num_grasps": 64, "asset.kind": a.kind}
        kw["init_sampling"] = a.sampling
        if a.impl == "warp":
            kw["naconmax"] = naconmax
        env = envs_mjx.make("grasp_handle", **kw)
    cfg = env.config
    benv = wrap_for_training(
        env, env.episode_length, 1, env.randomization_fn(), num_worlds=a.worlds
    )
    kp = jnp.asarray(_GRIPPER_KEYPOINTS)

    def expert(data, t):
        pos, rot, _, _ = env._tcp(data)
        gp, gr = env._grasps_world(*env._handle_pose(data))
        ee = pos + kp @ rot.T
        gk = gp[:, None, :] + jnp.einsum("gij,kj->gki", gr, kp)
        i = jnp.argmin(jnp.mean(jnp.linalg.norm(gk - ee[None], axis=-1), axis=-1))
        goal = jnp.where(t < 50, gp[i] - a.back * gr[i][:, 2], gp[i])
        a_pos = jnp.clip((goal - pos) / cfg.pos_action_scale, -1, 1)
        a_rot = jnp.clip(mat_to_axis_angle(gr[i] @ rot.T) / cfg.rot_action_scale, -1, 1)
        return jnp.concatenate([a_pos, a_rot])

    @jax.jit
    def run(keys):
        def body(s, xs):
            t, k = xs
            if a.policy == "expert":
                act = jax.vmap(lambda d: expert(d, t))(s.data)
            elif policy_fn is not None:
                act = policy_fn(s.obs)
            elif a.policy == "zero":
                act = jnp.zeros((a.worlds, 6))
            else:
                act = jnp.clip(jax.random.normal(k, (a.worlds, 6)), -1.0, 1.0)
            s = benv.step(s, act)
            return s, (s.metrics["success"], s.metrics["reward/grasp_keypoint"], s.reward)

        steps = jnp.arange(cfg.episode_length)
        xs = (steps, jax.random.split(jax.random.PRNGKey(2), cfg.episode_length))
        return jax.lax.scan(body, benv.reset(keys), xs)[1]

    t0 = time.time()
    succ, dist, rew = jax.device_get(run(jax.random.split(jax.random.PRNGKey(1), a.worlds)))
    final_succ, final_dist = np.asarray(succ)[-1], np.asarray(dist)[-2]
    bins = [(0.0, 0.01), (0.01, 0.02), (0.02, 0.05), (0.05, np.inf)]
    by_distance = {}
    for lo, hi in bins:
        m = (final_dist >= lo) & (final_dist < hi)
        by_distance[f"{lo:.2f}-{hi:.2f} m"] = {
            "worlds": int(m.sum()),
            "success_rate": float(final_succ[m].mean()) if m.any() else None,
        }
    res = {
        "env": "grasp_handle",
        "impl": a.impl,
        "policy": a.policy,
        "kind": env.config.asset.kind,
        "init_sampling": a.sampling,
        "worlds": a.worlds,
        "grasps_kept": len(env.grasps),
        "success_rate": float(np.asarray(succ)[-1].mean()),
        "keypoint_distance_m": {
            "start": float(dist[0].mean()),
            "step_60": float(dist[60].mean()),
            "end": float(dist[-2].mean()),
        },
        "episode_return": float(np.asarray(rew).sum(0).mean()),
        "success_by_final_keypoint_distance": by_distance,
        "env_from": a.env_from or (a.policy.split(":", 1)[1] if policy_fn is not None else None),
        "wall_s": round(time.time() - t0, 1),
        "backend": jax.default_backend(),
    }
    print(json.dumps(res))
    if a.json:
        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
