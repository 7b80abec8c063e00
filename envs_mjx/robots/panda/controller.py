"""Task-space impedance control of the Panda in JAX (IndustReal / Factory style).

Actions are delta poses `[dx (3), dtheta (3, axis-angle)]` in [-1, 1], scaled (ManipGen code:
0.05 m and 0.05 rad per control step) and applied to the *current* TCP pose to form the
target; each physics substep then applies

    tau = J^T (kp * e - kd * J qd) + N (kp_null (q_home - q) - kd_null qd) + bias

with e = [p* - p, log(R* R^T)], N = I - J^+ J (damped pseudo-inverse) and `bias` the
gravity/Coriolis torque from MuJoCo (`qfrc_bias`), clipped to the Franka torque limits.
Gains are in task space (no mass matrix), as in the ManipGen pick expert.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.robots.panda.kinematics import PandaKinematics, axis_angle_to_mat, orientation_error
from envs_mjx.robots.panda.model import TORQUE_LIMITS


@dataclasses.dataclass(frozen=True)
class ImpedanceGains:
    """Gains of the task-space impedance law (units: N/m, N·m/rad; N·s/m, N·m·s/rad)."""

    kp: tuple[float, ...] = (300.0, 300.0, 300.0, 50.0, 50.0, 50.0)
    kd: tuple[float, ...] = (34.0, 34.0, 34.0, 1.4, 1.4, 1.4)
    kp_null: float = 10.0
    kd_null: float = 6.3246  # 2 * sqrt(kp_null): critically damped posture task


def delta_pose_target(
    pos: jax.Array, rot: jax.Array, action: jax.Array, pos_scale: float, rot_scale: float
) -> tuple[jax.Array, jax.Array]:
    """Target TCP pose from the current one and a delta-pose action [6] in [-1, 1]."""
    a = jnp.clip(action, -1.0, 1.0)
    return pos + pos_scale * a[:3], axis_angle_to_mat(rot_scale * a[3:]) @ rot


def impedance_torque(
    kin: PandaKinematics,
    q: jax.Array,
    qd: jax.Array,
    bias: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    q_home: jax.Array,
    gains: ImpedanceGains = ImpedanceGains(),
    torque_limits: np.ndarray = TORQUE_LIMITS,
) -> jax.Array:
    """Joint torques [7] (N·m) driving the TCP to (target_pos [3], target_rot [3,3]).

    q, qd: arm joint positions/velocities [7]; bias: `qfrc_bias` of the arm dofs [7].
    """
    p, r, jac = kin.jacobian(q)
    err = jnp.concatenate([target_pos - p, orientation_error(target_rot, r)])
    vel = jac @ qd
    wrench = jnp.asarray(gains.kp) * err - jnp.asarray(gains.kd) * vel
    tau = jac.T @ wrench
    jpinv = jac.T @ jnp.linalg.inv(jac @ jac.T + 1e-4 * jnp.eye(6))
    null = jnp.eye(7) - jpinv @ jac
    tau_null = gains.kp_null * (q_home - q) - gains.kd_null * qd
    tau = tau + null @ tau_null + bias
    return jnp.clip(tau, -torque_limits, torque_limits)


def tcp_wrench_from_joint_torque(jac: jax.Array, tau: jax.Array) -> jax.Array:
    """Least-squares TCP wrench [6] explaining joint torques `tau` [7] (tau = J^T w)."""
    return jnp.linalg.solve(jac @ jac.T + 1e-6 * jnp.eye(6), jac @ tau)


def finger_close_command(step: jax.Array, ramp_steps: int, open_cmd: float) -> jax.Array:
    """Finger command (m) of a scripted close at step `step` (float32 [], 0-based): `open_cmd`
    ramped linearly to 0 over `ramp_steps` steps; `ramp_steps` 0 (or 1) is a step to 0."""
    ramp = max(int(ramp_steps), 1)
    return open_cmd * jnp.clip(1.0 - (step + 1.0) / ramp, 0.0, 1.0)
