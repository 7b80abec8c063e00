"""The visuomotor student's observation as an env wrapper (ManipGen distillation).

`StudentObsWrapper` wraps an unbatched skill env (below `EpisodeWrapper`/`VmapWrapper`) and
renders the wrist camera (`envs_mjx.sensors.camera`) inside `reset`/`policy_step`, so the whole
rollout stays one jitted program. It leaves `state.obs` (the privileged teacher observation)
untouched and adds `info['student']`:

  * `depth`  float32 [H, W]  wrist depth in [0, 1] with ONE FRAME OF LATENCY: the image the
    student sees at step t was rendered after step t-1 (at reset: the reset frame);
  * `depth0` float32 [H, W]  depth of the episode's first frame;
  * `seg0`   float32 [H, W]  target-object mask of the first frame;
  * `proprio` float32 [15]   TCP pose relative to the first frame (position [3] m and the
    first two columns of the relative rotation [6], both in the first TCP frame), and the
    TCP linear + angular velocity [6] (m/s, rad/s) in that same frame.

The newest render waits in `info['sensor_next_depth']` until the next step shows it.
`student_image(info)` stacks the three images as channels [H, W, 3] for the network.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_mjx.core.env import Env, State, Wrapper
from envs_mjx.sensors.camera import CameraConfig, make_ray_scene, render

PROPRIO_SIZE = 15


def _kinematics(env: Env):
    inner = env.unwrapped
    kin = getattr(inner, "kin", None)
    if kin is None:
        from envs_mjx.robots.panda.kinematics import PandaKinematics

        kin = PandaKinematics.from_model(inner.mj_model)
    return kin


class StudentObsWrapper(Wrapper):
    """Adds the student's camera + proprioceptive observation to `info['student']`."""

    def __init__(self, env: Env, camera: CameraConfig | None = None):
        super().__init__(env)
        camera = CameraConfig() if camera is None else camera
        self.scene = make_ray_scene(env.unwrapped.mj_model, camera)
        self.kin = _kinematics(env)

    @property
    def image_shape(self) -> tuple[int, int, int]:
        h, w = self.scene.shape
        return h, w, 3

    @property
    def proprio_size(self) -> int:
        return PROPRIO_SIZE

    def _tcp(self, data):
        q = data.qpos[self.kin.qpos_adr]
        qd = data.qvel[self.kin.dof_adr]
        p, r, jac = self.kin.jacobian(q)
        return p, r, jac @ qd

    def _proprio(self, data, p0, r0):
        p, r, vel = self._tcp(data)
        rel_p = r0.T @ (p - p0)
        rel_r = r0.T @ r
        vel = jnp.concatenate([r0.T @ vel[:3], r0.T @ vel[3:]])
        return jnp.concatenate([rel_p, rel_r[:, 0], rel_r[:, 1], vel]).astype(jnp.float32)

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        depth, seg = render(self.scene, state.data)
        p0, r0, _ = self._tcp(state.data)
        student = {
            "depth": depth,
            "depth0": depth,
            "seg0": seg,
            "proprio": self._proprio(state.data, p0, r0),
        }
        info = {
            **state.info,
            "student": student,
            "sensor_next_depth": depth,
            "sensor_tcp0": jnp.concatenate([p0, r0.reshape(-1)]),
        }
        return state.replace(info=info)

    def policy_step(self, state: State, action: jax.Array) -> State:
        ns = self.env.policy_step(state, action)
        depth, _ = render(self.scene, ns.data)
        tcp0 = state.info["sensor_tcp0"]
        p0, r0 = tcp0[:3], tcp0[3:].reshape(3, 3)
        prev = state.info["student"]
        student = {
            "depth": state.info["sensor_next_depth"],  # one frame of latency
            "depth0": prev["depth0"],
            "seg0": prev["seg0"],
            "proprio": self._proprio(ns.data, p0, r0),
        }
        info = {**ns.info, "student": student, "sensor_next_depth": depth}
        return ns.replace(info=info)


def student_image(student: dict) -> jax.Array:
    """Stacks `depth, depth0, seg0` ([..., H, W] each) into float32 [..., H, W, 3]."""
    return jnp.stack([student["depth"], student["depth0"], student["seg0"]], -1)
