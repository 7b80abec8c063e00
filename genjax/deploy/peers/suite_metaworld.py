"""Meta-World 3 peer (runs in the metaworld venv): `Meta-World/MT1` `<task>-v3` through
gymnasium, Sawyer with mocap position control (1 cm per unit action, fixed orientation),
success = `info['success']`. RAPS low level: position deltas towards the target TCP
(orientation targets are ignored, as in the thesis' Metaworld suite); gripper +1 closes."""

from __future__ import annotations

import numpy as np

TASKS = (
    "assembly",
    "disassemble",
    "drawer-close",
    "hand-insert",
    "soccer",
    "sweep-into",
    "peg-unplug-side",
    "hammer",
    "bin-picking",
)


class Peer:
    def __init__(self, task: str, seed: int, render):
        import gymnasium as gym
        import metaworld  # noqa: F401  (registers Meta-World/*)

        name = task.removesuffix("-v3")
        if name not in TASKS:
            raise ValueError(f"task: metaworld task {task!r} not in {TASKS}")
        kw = {"render_mode": "rgb_array", "height": render[0], "width": render[1]} if render else {}
        self.env = gym.make("Meta-World/MT1", env_name=f"{name}-v3", seed=seed, **kw)
        self.u = self.env.unwrapped
        self.obs, _ = self.env.reset(seed=seed)

    def describe(self) -> dict:
        return {
            "obs_size": int(np.size(self.obs)),
            "action_size": 4,
            "max_episode_steps": int(self.u.max_path_length),
            "dt": float(self.u.dt),
        }

    def reset(self, seed: int) -> np.ndarray:
        self.obs, _ = self.env.reset(seed=seed)
        return self.obs

    def step(self, action: np.ndarray):
        self.obs, r, term, trunc, info = self.env.step(
            np.clip(action, -1.0, 1.0).astype(np.float32)
        )
        return self.obs, float(r), bool(info.get("success", 0.0) > 0), bool(term or trunc)

    def ee_pose(self):
        return np.array(self.u.tcp_center), np.eye(3)

    def low_level(self, target_pos, target_rot, grip):
        pos, _ = self.ee_pose()
        a = np.zeros(4)
        a[:3] = np.clip((target_pos - pos) / self.u.action_scale, -1, 1)
        a[3] = -grip
        return self.step(a)

    def render(self) -> np.ndarray:
        return self.env.render()
