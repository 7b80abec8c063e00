"""Is grasp_handle solvable as built, and what does its reward pay? A scripted expert drives the TCP to the nearest kept
pre-grasp (the reward's own key-point metric picks it): to a point `--back` m behind it along
its approach axis for the first 50 steps, then onto it; the env's own terminal phase (close +
3 cm pull) and success test follow. Per-world door/drawer randomisation as in training.
`--policy zero|random` gives the returns of standing still and of PPO's initial N(0, 1) policy;
`--policy export:DIR` runs an exported PPO expert (`genjax train grasp_handle`) in the env it
was trained in (its `env_config`; `--impl` still picks the backend), and `--env-from DIR` runs
any policy in that env. The JSON splits success by the final key-point distance to the nearest
pre-grasp: failures far from every pre-grasp are the policy's, failures on one are the grasp's;
`per_world` lists each world's start facts (distance, bearing, handle height and reach, start
IK error, door/drawer opening as a fraction of its range, joint-limit margins), where the
policy's own steps took the gripper (closest key-point distance and its step, largest door or
drawer motion, the end TCP position, approach and finger axes in the handle frame, the end
position and finger-axis error to the nearest scored pre-grasp, the arm joint that came nearest
its limit) and `far_vs_near` their quartiles in the two groups.

The expert aims at the pre-grasps the reward scores (`reach_grasps`: those the arm reaches
from its start; `--set reach_grasps=false`: all). `--set FIELD=VALUE` overrides env fields (also
those of `--env-from`/`--policy export:`).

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
from envs_mjx.core.config import ConfigError, parse_assignments
from envs_mjx.core.wrappers import wrap_for_training
from envs_mjx.robots.panda.kinematics import mat_to_axis_angle
from envs_mjx.skills.grasp_handle import _nearest_grasp
from envs_mjx.skills.pick import _GRIPPER_KEYPOINTS as _POSE_KEYPOINTS  # incl. the approach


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
    p.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="env config override, e.g. reach_grasps=false or handle_family=u_pull",
    )
    p.add_argument(
        "--aim", default="pose", choices=("pose", "reward"),
        help="expert: nearest scored pre-grasp by the full pose (default) or by the reward's "
        "key-points (keypoint_dof)",
    )
    p.add_argument("--json", default="")
    a = p.parse_args()
    try:
        sets = parse_assignments(a.set)
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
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
        env = envs_mjx.make(
            skill, config=from_dict(type(envs_mjx.default_config(skill)), env_cfg), **sets
        )
    else:
        kw = {"impl": a.impl, "grasp_candidates": 256, "num_grasps": 64, "asset.kind": a.kind}
        kw["init_sampling"] = a.sampling
        kw.update(sets)
        if a.impl == "warp":
            kw["naconmax"] = naconmax
        env = envs_mjx.make("grasp_handle", **kw)
    cfg = env.config
    benv = wrap_for_training(
        env, env.episode_length, 1, env.randomization_fn(), num_worlds=a.worlds
    )

    aim_kp = env._reward_keypoints if a.aim == "reward" else _POSE_KEYPOINTS

    def expert(data, info, t):
        """Servo to the nearest pre-grasp by the full pose (pick's 4 key-points, which add the
        approach axis) among those the reward scores (`--aim reward`: by the reward's own
        key-points). ManipGen's 5-dof metric (blind to turns about the finger axis) picks grasps
        whose approach needs turning: aimed by it this expert succeeded in 69.5 % of 256 door +
        bar worlds, by 6-dof key-points 89.8 %, by the full pose 92.6 %
        (2026-12-23_grasp_handle_ppo_failures_cpu.json)."""
        pos, rot, _, _ = env._tcp(data)
        gp, gr = env._grasps_world(*env._handle_pose(data), env._handle_id(data))
        _, g_pos, g_rot = _nearest_grasp(pos, rot, gp, gr, info["grasp_reach"], aim_kp)
        goal = jnp.where(t < 50, g_pos - a.back * g_rot[:, 2], g_pos)
        a_pos = jnp.clip((goal - pos) / cfg.pos_action_scale, -1, 1)
        a_rot = jnp.clip(mat_to_axis_angle(g_rot @ rot.T) / cfg.rot_action_scale, -1, 1)
        return jnp.concatenate([a_pos, a_rot])

    @jax.jit
    def run(keys):
        def body(s, xs):
            t, k = xs
            if a.policy == "expert":
                act = jax.vmap(lambda d, i: expert(d, i, t))(s.data, s.info)
            elif policy_fn is not None:
                act = policy_fn(s.obs)
            elif a.policy == "zero":
                act = jnp.zeros((a.worlds, 6))
            else:
                act = jnp.clip(jax.random.normal(k, (a.worlds, 6)), -1.0, 1.0)
            s = benv.step(s, act)
            q_arm = s.data.qpos[:, env.kin.qpos_adr]
            return s, (s.metrics["success"], s.metrics["reward/grasp_keypoint"], s.reward, q_arm,
                       jax.vmap(env._joint)(s.data), jax.vmap(tcp_in_handle)(s.data),
                       jax.vmap(nearest_grasp_error)(s.data, s.info))

        steps = jnp.arange(cfg.episode_length)
        xs = (steps, jax.random.split(jax.random.PRNGKey(2), cfg.episode_length))
        s0 = benv.reset(keys)
        return start_features(s0), jax.lax.scan(body, s0, xs)[1]

    def tcp_in_handle(data):
        """The TCP's position (m), approach axis and finger axis in the handle frame."""
        pos, rot, _, _ = env._tcp(data)
        hp, hr = env._handle_pose(data)
        return jnp.concatenate([(pos - hp) @ hr, rot[:, 2] @ hr, rot[:, 1] @ hr])

    def nearest_grasp_error(data, info):
        """Position (m) and finger-axis angle (rad; the key-point metric's 5 dof) error to the
        reward's nearest scored pre-grasp."""
        pos, rot, _, _ = env._tcp(data)
        gp, gr = env._grasps_world(*env._handle_pose(data), env._handle_id(data))
        _, g_pos, g_rot = _nearest_grasp(pos, rot, gp, gr, info["grasp_reach"], env._reward_keypoints)
        ang = jnp.arccos(jnp.clip(rot[:, 1] @ g_rot[:, 1], -1.0, 1.0))
        return jnp.stack([jnp.linalg.norm(g_pos - pos), ang])

    def start_features(s0):
        """Per-world start facts: where the asset stands, where its handle is, how well the
        start IK met its target and how close the arm starts to a joint limit."""
        root = s0.data.mocap_pos[:, env.ids.mocap]
        hp = jax.vmap(lambda d: env._handle_pose(d)[0])(s0.data)
        return {
            "distance_m": jnp.linalg.norm(root[:, :2], axis=-1),
            "bearing_rad": jnp.arctan2(root[:, 1], root[:, 0]),
            "handle_height_m": hp[:, 2],
            "handle_reach_m": jnp.linalg.norm(hp - jnp.asarray(env.kin.base_pos), axis=-1),
            "start_ik_error": s0.info["ik_error"],
            "start_joint_ratio": (jax.vmap(env._joint)(s0.data) - env._joint_range()[0])
            / (env._joint_range()[1] - env._joint_range()[0]),
            "start_joint_margin_rad": joint_margin(s0.data.qpos[:, env.kin.qpos_adr]),
            "start_joint": jax.vmap(env._joint)(s0.data),
        }

    def joint_margin(q):
        lo, hi = jnp.asarray(env.kin.lower), jnp.asarray(env.kin.upper)
        return jnp.min(jnp.minimum(q - lo, hi - q), axis=-1)

    t0 = time.time()
    feats, (succ, dist, rew, q_arm, door, tcp_h, gerr) = jax.device_get(
        run(jax.random.split(jax.random.PRNGKey(1), a.worlds))
    )
    feats = {k: np.asarray(v) for k, v in feats.items()}
    feats["step1_keypoint_distance_m"] = np.asarray(dist[0])
    feats["end_joint_margin_rad"] = np.asarray(joint_margin(jnp.asarray(q_arm[-2])))
    feats["min_joint_margin_rad"] = np.asarray(
        jnp.min(jax.vmap(joint_margin)(jnp.asarray(q_arm[:-1])), axis=0)
    )
    final_succ, final_dist = np.asarray(succ)[-1], np.asarray(dist)[-2]
    # where the policy's own steps (not the terminal close + pull) took the gripper
    dist, door, tcp_h = np.asarray(dist), np.asarray(door), np.asarray(tcp_h)
    feats["min_keypoint_distance_m"] = dist[:-1].min(0)
    feats["steps_to_min_keypoint"] = dist[:-1].argmin(0).astype(float)
    feats["door_moved_max"] = np.abs(door[:-1] - feats["start_joint"]).max(0)
    for j, name in enumerate(("x", "y", "z")):
        feats[f"end_tcp_{name}_handle_m"] = tcp_h[-2, :, j]
        feats[f"end_approach_{name}_handle"] = tcp_h[-2, :, 3 + j]
        feats[f"end_finger_axis_{name}_handle"] = tcp_h[-2, :, 6 + j]
    lo, hi = np.asarray(env.kin.lower), np.asarray(env.kin.upper)
    per_joint = np.minimum(np.asarray(q_arm)[:-1] - lo, hi - np.asarray(q_arm)[:-1])  # [T, W, 7]
    feats["min_margin_joint"] = per_joint.min(0).argmin(-1).astype(float) + 1  # Panda joint 1-7
    feats["step1_finger_axis_z_handle"] = tcp_h[0, :, 8]
    feats["step1_nearest_grasp_finger_axis_err_rad"] = np.asarray(gerr)[0, :, 1]
    feats["end_nearest_grasp_pos_err_m"] = np.asarray(gerr)[-2, :, 0]
    feats["end_nearest_grasp_finger_axis_err_rad"] = np.asarray(gerr)[-2, :, 1]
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
        "overrides": sets,
        "aim": a.aim if a.policy == "expert" else None,
        "reach_grasps": env.config.reach_grasps,
        "worlds": a.worlds,
        "grasps_kept": len(env.grasps),
        # the kept candidate indices (this backend's grasp check, or the export's grasp_keep):
        # two backends' runs on the same starts compare their pre-grasp sets by these
        "grasp_keep": None if env.grasp_keep is None else [int(i) for i in env.grasp_keep],
        "success_rate": float(np.asarray(succ)[-1].mean()),
        "keypoint_distance_m": {
            "start": float(dist[0].mean()),
            "step_60": float(dist[60].mean()),
            "end": float(dist[-2].mean()),
        },
        "episode_return": float(np.asarray(rew).sum(0).mean()),
        "success_by_final_keypoint_distance": by_distance,
        "far_vs_near": far_vs_near(feats, final_dist),
        "per_world": {
            "final_keypoint_distance_m": np.round(final_dist, 4).tolist(),
            "success": final_succ.astype(int).tolist(),
            **{k: np.round(v, 4).tolist() for k, v in feats.items()},
        },
        "env_from": a.env_from or (a.policy.split(":", 1)[1] if policy_fn is not None else None),
        "wall_s": round(time.time() - t0, 1),
        "backend": jax.default_backend(),
    }
    print(json.dumps({k: v for k, v in res.items() if k != "per_world"}))
    if a.json:
        from genjax.atomic import write_json

        os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
        write_json(a.json, res)


def far_vs_near(feats: dict, final_dist: np.ndarray, far: float = 0.05) -> dict:
    """Each start feature's quartiles among worlds that end beyond `far` m of every pre-grasp
    and among the rest: which start facts separate the failed reaches."""
    m = final_dist >= far
    out = {"far_worlds": int(m.sum()), "near_worlds": int((~m).sum())}
    for k, v in feats.items():
        q = lambda x: np.round(np.percentile(x, [0, 25, 50, 75, 100]), 4).tolist() if len(x) else None
        out[k] = {"far": q(v[m]), "near": q(v[~m])}
    return out


if __name__ == "__main__":
    main()
