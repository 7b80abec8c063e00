"""gymnasium-robotics FrankaKitchen-v1 peer (runs in the kitchen venv): one task per env
(`tasks_to_complete=[task]`), success = the task is in `episode_task_completions`. The suite's
actions are normalised joint velocities (9: arm + fingers); the RAPS low level is a
resolved-rate end-effector controller on the `end_effector` site (damped least squares on the
arm Jacobian, position gain 8 /s, orientation gain 4 /s) - the kitchen's ee control of the
thesis used a mocap weld, which this model does not have. Gripper +1 opens."""

from __future__ import annotations

import numpy as np

TASKS = (
    "microwave",
    "kettle",
    "slide cabinet",
    "hinge cabinet",
    "light switch",
    "top burner",
    "bottom burner",
)


class Peer:
    def __init__(self, task: str, seed: int, render):
        import gymnasium as gym
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        name = task.replace("_", " ").replace("-", " ")
        if name not in TASKS:
            raise ValueError(f"task: kitchen task {task!r} not in {TASKS}")
        self.task = name
        kw = {"render_mode": "rgb_array", "height": render[0], "width": render[1]} if render else {}
        self.env = gym.make(
            "FrankaKitchen-v1", tasks_to_complete=[name], max_episode_steps=100000, **kw
        )
        self.u = self.env.unwrapped
        self.robot = self.u.robot_env
        self.m, self.d = self.robot.model, self.robot.data
        import mujoco

        self._mj = mujoco
        self.site = self.m.site("end_effector").id
        self.obs = self.reset(seed)

    def describe(self) -> dict:
        return {
            "obs_size": int(self.obs.size),
            "action_size": 9,
            "max_episode_steps": 280,
            "dt": float(self.robot.dt),
        }

    def reset(self, seed: int) -> np.ndarray:
        o, _ = self.env.reset(seed=seed)
        self.obs = np.asarray(o["observation"])
        return self.obs

    def step(self, action: np.ndarray):
        o, r, term, trunc, info = self.env.step(np.clip(action, -1.0, 1.0))
        self.obs = np.asarray(o["observation"])
        return self.obs, float(r), self.task in info.get("episode_task_completions", []), bool(term)

    def ee_pose(self):
        return np.array(self.d.site_xpos[self.site]), np.array(self.d.site_xmat[self.site]).reshape(
            3, 3
        )

    def low_level(self, target_pos, target_rot, grip):
        from server import orientation_error

        pos, rot = self.ee_pose()
        jp, jr = np.zeros((3, self.m.nv)), np.zeros((3, self.m.nv))
        self._mj.mj_jacSite(self.m, self.d, jp, jr, self.site)
        jac = np.vstack([jp, jr])[:, :7]
        twist = np.concatenate([8.0 * (target_pos - pos), 4.0 * orientation_error(target_rot, rot)])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), twist)
        vel = np.concatenate([dq, [grip * 1.0, grip * 1.0]])
        action = (vel - self.robot.act_mid) / self.robot.act_rng
        return self.step(action)

    def render(self) -> np.ndarray:
        return self.env.render()
