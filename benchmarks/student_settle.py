"""Does a DAgger student settle at a grasp pose in MJX? (CPU diagnostic)

Runs an exported student (`genjax distill` export) in its teacher's pick env, wrapped as in
DAgger (`StudentObsWrapper`), for the full episode and records per policy step the student's
TCP speed and its displacement from the start (both from the student's own proprio: the TCP
pose relative to the first frame and its twist), the teacher's action on the same states,
and the env's success after the scripted close + lift. The robosuite deployment runs the
student a fixed number of steps (`--learned.pick_steps`) from PSL's reach pose and then closes:
this says how the student moves late in an MJX episode, where it trained.

    python benchmarks/student_settle.py --student DIR --teacher DIR [--worlds 16]
        [--impl jax] [--env FIELD=VALUE ...] [--json OUT]

`--env` overrides the teacher's env config, e.g. `--env object_family=capsule`: the student
on an object it was not trained on (the teacher's actions are then only a reference).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--student", required=True, help="student export directory")
    p.add_argument("--teacher", required=True, help="PPO export whose env the student runs in")
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a field of the teacher's env config (repeatable)")  # fmt: skip
    p.add_argument("--json", default=None)
    a = p.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs_mjx
    from envs_mjx.core.config import apply_overrides, from_dict, parse_assignments
    from envs_mjx.core.wrappers import EpisodeWrapper, VmapWrapper
    from envs_mjx.sensors import StudentObsWrapper
    from envs_mjx.sensors.student import student_image
    from genjax.imitation.dagger import DaggerConfig, load_student, load_teacher

    skill, env_dict, teacher = load_teacher(a.teacher)
    cfg = from_dict(type(envs_mjx.default_config(skill)), {**env_dict, "impl": a.impl})
    over = parse_assignments(a.env, "--env")
    cfg = apply_overrides(cfg, over)
    env = StudentObsWrapper(envs_mjx.make(skill, config=cfg), DaggerConfig().camera)
    horizon = int(env.episode_length)
    benv = VmapWrapper(EpisodeWrapper(env, horizon))
    policy = load_student(a.student, prefer="weights")

    def rollout(keys):
        state = benv.reset(keys)

        def body(s, _):
            stu = s.info["student"]
            act = policy(student_image(stu), stu["proprio"])
            ns = benv.step(s, act)
            out = {"proprio": stu["proprio"], "action": act, "teacher": teacher(s.obs),
                   "success": ns.metrics.get("success", jnp.zeros_like(ns.reward))}  # fmt: skip
            return ns, out

        _, out = jax.lax.scan(body, state, (), horizon)
        return out

    t0 = time.perf_counter()
    out = jax.device_get(jax.jit(rollout)(jax.random.split(jax.random.PRNGKey(a.seed), a.worlds)))
    wall = time.perf_counter() - t0
    prop = np.asarray(out["proprio"])  # [T, N, 15]: pos rel [3], rot rel cols [6], vel [6]
    disp = np.linalg.norm(prop[..., :3], axis=-1)  # m from the start pose
    speed = np.linalg.norm(prop[..., 9:12], axis=-1)  # m/s
    act = np.clip(np.asarray(out["action"]), -1, 1)
    lab = np.clip(np.asarray(out["teacher"]), -1, 1)
    step_cmd = cfg.pos_action_scale * np.linalg.norm(act[..., :3], axis=-1)  # m per step
    success = np.asarray(out["success"]).max(0)
    marks = [t for t in (0, 5, 10, 20, 40, 60, 80, 100, horizon - 1) if t < horizon]
    res = {
        "student": os.path.abspath(a.student), "teacher": os.path.abspath(a.teacher),
        "impl": a.impl, "env_overrides": over, "worlds": a.worlds, "horizon": horizon, "ctrl_dt": cfg.ctrl_dt,
        "wall_s_incl_compile": round(wall, 1),
        "success_after_scripted_close_lift": float(success.mean()),
        "per_step": {str(t): {
            "displacement_m_median": float(np.median(disp[t])),
            "speed_m_s_median": float(np.median(speed[t])),
            "commanded_step_m_median": float(np.median(step_cmd[t])),
            "student_teacher_action_mse": float(np.mean(np.sum((act[t] - lab[t]) ** 2, -1))),
        } for t in marks},  # fmt: skip
    }
    text = json.dumps(res, indent=1)
    print(text)
    if a.json:
        from genjax.atomic import write_json

        write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
