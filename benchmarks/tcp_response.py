"""How far does one policy step move the TCP, in MJX and in robosuite? (CPU)

A student distilled in MJX commands `[dx, dtheta]` in [-1, 1] times the skill's scales
(0.05 m); MJX's pick env turns it into an impedance-controller target and steps at 60 Hz,
the robosuite adapter (`LearnedLocalPolicy` -> `RobosuiteScene.move_tcp`, OSC_POSE at 20 Hz)
sends `motion_scale` x the same delta. This holds a constant command `u` along one axis
(up or sideways, away from the object and table) from each side's start and records the
TCP's displacement per policy step, so the share of a command each side executes per step
(and the `motion_scale` at which robosuite's step matches MJX's) is measured, not inferred.

    python benchmarks/tcp_response.py --commands 0.1 0.3 1.0 --steps 20 --json OUT
    (robosuite through its peer venv: `genjax peers install robosuite`)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

AXES = {"up": (0.0, 0.0, 1.0), "side": (0.0, 1.0, 0.0)}


def mjx_rows(commands, steps: int, worlds: int, impl: str) -> dict:
    """Per command and axis: the TCP displacement (m) in each of `steps` 60 Hz steps, the
    mean over `worlds` pick starts."""
    import jax
    import jax.numpy as jnp

    import envs_mjx

    env = envs_mjx.make("pick", impl=impl, grasp_check=False)
    scale = float(env.config.pos_action_scale)

    def tcp(s):  # the TCP position the env (and the student's proprio) uses
        return env._tcp(s.data)[0]

    def run(key, a):
        s = env.reset(key)

        def body(carry, _):
            s, p = carry
            s = env.policy_step(s, a)
            q = tcp(s)
            return (s, q), jnp.linalg.norm(q - p)

        return jax.lax.scan(body, (s, tcp(s)), (), steps)[1]

    batched = jax.jit(jax.vmap(run, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), worlds)
    out = {"hz": round(1.0 / float(env.config.ctrl_dt), 1), "pos_scale_m": scale, "rows": []}
    for u in commands:
        for name, d in AXES.items():
            a = jnp.concatenate([u * jnp.asarray(d), jnp.zeros(3)])
            per_step = np.asarray(batched(keys, a)).mean(0)
            out["rows"].append(_row(u, name, per_step, u * scale))
    return out


def robosuite_rows(commands, steps: int, task: str, scale: float, motion_scale: float) -> dict:
    """The same through the robosuite scene the learned skills run in: each 20 Hz step
    executes the student action u along the axis as the adapter does
    (`learned_skills.student_tcp_step` -> `RobosuiteScene.move_tcp`)."""
    from genjax.deploy.plan.learned_skills import OPEN, student_tcp_step
    from genjax.deploy.plan.robosuite_scene import RobosuiteScene

    scene = RobosuiteScene(task, seed=0)
    out = {"hz": 20.0, "task": task, "motion_scale": motion_scale,
           "action_gain": scene.cfg.action_gain, "rows": []}  # fmt: skip
    try:
        for u in commands:
            for name, d in AXES.items():
                scene.reset(0)
                action = np.concatenate([u * np.asarray(d), np.zeros(3)])
                dpos, _ = student_tcp_step(action, scale, 0.0, motion_scale, np.eye(3))
                per_step, p = [], np.asarray(scene.tcp(), float)
                for _ in range(steps):
                    scene.move_tcp(dpos, OPEN, None)  # rotation held (no turn commanded)
                    q = np.asarray(scene.tcp(), float)
                    per_step.append(float(np.linalg.norm(q - p)))
                    p = q
                out["rows"].append(_row(u, name, np.asarray(per_step), float(np.linalg.norm(dpos))))
    finally:
        scene.close()
    return out


def _row(u: float, axis: str, per_step: np.ndarray, commanded_m: float) -> dict:
    late = per_step[len(per_step) // 2 :]  # the second half: past the start transient
    return {
        "command": u,
        "axis": axis,
        "commanded_m": round(commanded_m, 5),
        "per_step_m": np.round(per_step, 5).tolist(),
        "steady_m_per_step": round(float(late.mean()), 5),
        "steady_share_of_command": round(float(late.mean()) / max(commanded_m, 1e-12), 4),
    }


def matching_scales(mjx: list[dict], robosuite: list[dict], motion_scale: float) -> dict:
    """Per command and axis ("U/AXIS"): the motion_scale at which robosuite's steady step
    equals MJX's, from rows measured at `motion_scale` (the response taken as linear in it)."""
    out = {}
    for m, r in zip(mjx, robosuite, strict=True):
        if (m["command"], m["axis"]) != (r["command"], r["axis"]):
            raise ValueError(f"rows: {m['command']}/{m['axis']} vs {r['command']}/{r['axis']}")
        ratio = m["steady_m_per_step"] / max(r["steady_m_per_step"], 1e-12)
        out[f"{m['command']}/{m['axis']}"] = round(motion_scale * ratio, 4)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--commands", type=float, nargs="+", default=[0.1, 0.3, 1.0],
                   help="constant |action| along the axis, in [-1, 1] units")  # fmt: skip
    p.add_argument("--steps", type=int, default=20, help="policy steps per command")
    p.add_argument("--worlds", type=int, default=8, help="MJX pick starts averaged")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--task", default="Lift", help="robosuite task (its start pose)")
    p.add_argument("--motion-scale", type=float, default=1.0)
    p.add_argument("--skip-robosuite", action="store_true")
    p.add_argument("--json", default="")
    a = p.parse_args()
    if min(a.commands) <= 0 or max(a.commands) > 1:
        p.error("--commands: each value must be in (0, 1]")
    t0 = time.time()
    res = {"steps": a.steps, "mjx": mjx_rows(a.commands, a.steps, a.worlds, a.impl)}
    if not a.skip_robosuite:
        scale = res["mjx"]["pos_scale_m"]
        res["robosuite"] = robosuite_rows(a.commands, a.steps, a.task, scale, a.motion_scale)
        res["matching_motion_scale"] = matching_scales(
            res["mjx"]["rows"], res["robosuite"]["rows"], a.motion_scale
        )
    res["wall_s"] = round(time.time() - t0, 1)
    brief = {k: v for k, v in res.items() if k not in ("mjx", "robosuite")}
    for side in ("mjx", "robosuite"):
        if side in res:
            brief[side] = [
                (r["command"], r["axis"], r["steady_m_per_step"]) for r in res[side]["rows"]
            ]
    print(json.dumps(brief))
    if a.json:
        from genjax.atomic import write_json

        write_json(a.json, res, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
