"""robosuite 1.5 peer (runs in the robosuite venv): Panda with robosuite's default OSC_POSE
composite controller at 20 Hz, sparse task success (`_check_success`). Observation: the
flat `robot0_proprio-state` + `object-state`. RAPS low level: OSC delta actions (0.05 m and
0.5 rad per unit) towards the primitive's target; gripper -1 open / +1 closed (robosuite)."""

from __future__ import annotations

import numpy as np
from server import orientation_error

TASKS = (
    "Lift",
    "Door",
    "PickPlaceCan",
    "PickPlaceBread",
    "PickPlaceMilk",
    "PickPlaceCereal",
    "NutAssemblyRound",
    "NutAssemblySquare",
)
POS_SCALE, ROT_SCALE = 0.05, 0.5  # OSC_POSE output_max per unit action


class Peer:
    def __init__(self, task: str, seed: int, render):
        import robosuite

        if task not in TASKS:
            raise ValueError(f"task: robosuite task {task!r} not in {TASKS}")
        self.task, self.size = task, tuple(render) if render else None
        kw = dict(
            robots="Panda",
            has_renderer=False,
            has_offscreen_renderer=bool(render),
            use_camera_obs=False,
            reward_shaping=False,
            control_freq=20,
            horizon=100000,
            ignore_done=True,
            hard_reset=False,
        )
        try:
            self.env = robosuite.make(task, seed=seed, **kw)
        except TypeError:  # older signature without seed
            self.env = robosuite.make(task, **kw)
        self.robot = self.env.robots[0]
        site = self.robot.eef_site_id
        self.site = site["right"] if isinstance(site, dict) else site
        self.obs = self._flat(self.env.reset())

    def describe(self) -> dict:
        return {
            "obs_size": int(self.obs.size),
            "action_size": int(self.env.action_dim),
            "max_episode_steps": 500,
            "dt": 1.0 / 20,
        }

    @staticmethod
    def _flat(o: dict) -> np.ndarray:
        return np.concatenate([o["robot0_proprio-state"], o.get("object-state", np.zeros(0))])

    def reset(self, seed: int) -> np.ndarray:
        np.random.seed(seed)  # robosuite's placement samplers draw from the global generator
        self.obs = self._flat(self.env.reset())
        return self.obs

    def step(self, action: np.ndarray):
        o, r, done, _ = self.env.step(np.clip(action, -1.0, 1.0))
        self.obs = self._flat(o)
        return self.obs, float(r), bool(self.env._check_success()), False

    def ee_pose(self):
        d = self.env.sim.data
        return np.array(d.site_xpos[self.site]), np.array(d.site_xmat[self.site]).reshape(3, 3)

    def low_level(self, target_pos, target_rot, grip):
        pos, rot = self.ee_pose()
        a = np.zeros(self.env.action_dim)
        a[:3] = np.clip((target_pos - pos) / POS_SCALE, -1, 1)
        a[3:6] = np.clip(orientation_error(target_rot, rot) / ROT_SCALE, -1, 1)
        a[-1] = -grip
        return self.step(a)

    def render(self) -> np.ndarray:
        h, w = self.size or (128, 128)
        return self.env.sim.render(camera_name="frontview", width=w, height=h)[::-1]
