"""JAX forward kinematics, geometric Jacobian and damped-least-squares IK of the Panda arm.

Built once on the host from a compiled `mujoco.MjModel` (static numpy constants), so the
same code serves both model sources. Everything below runs under jit/vmap.
Conventions: positions in metres (world frame = robot base frame), rotations as 3x3
matrices, quaternions (w, x, y, z) as in MuJoCo, angles in radians.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.robots.panda.model import ARM_JOINTS


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Unit quaternion (w, x, y, z) [..., 4] -> rotation matrix [..., 3, 3]."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(m: jax.Array) -> jax.Array:
    """Rotation matrix [3, 3] -> unit quaternion (w, x, y, z), w >= 0 (branch-free)."""
    t = jnp.trace(m)
    cands = jnp.stack(
        [
            jnp.array([1 + t, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]),
            jnp.array([m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]]),
            jnp.array([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]]),
            jnp.array([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1 - m[0, 0] - m[1, 1] + m[2, 2]]),
        ]
    )
    diag = jnp.array([t, m[0, 0], m[1, 1], m[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def axis_angle_to_mat(v: jax.Array) -> jax.Array:
    """Rotation vector (axis * angle, rad) [3] -> rotation matrix (Rodrigues, safe at 0)."""
    theta2 = jnp.sum(v * v)
    theta = jnp.sqrt(theta2 + 1e-12)
    k = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    small = theta2 < 1e-10
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / (theta2 + 1e-12))
    return jnp.eye(3) + a * k + b * (k @ k)


def mat_to_axis_angle(r: jax.Array) -> jax.Array:
    """Rotation matrix -> rotation vector (axis * angle), angle in [0, pi]; via quaternion
    so it stays accurate near pi."""
    q = mat_to_quat(r)
    s = jnp.linalg.norm(q[1:])
    angle = 2.0 * jnp.arctan2(s, q[0])
    scale = jnp.where(s < 1e-9, 2.0, angle / jnp.maximum(s, 1e-12))
    return q[1:] * scale


def orientation_error(r_target: jax.Array, r: jax.Array) -> jax.Array:
    """World-frame rotation vector that rotates `r` onto `r_target` [3]."""
    return mat_to_axis_angle(r_target @ r.T)


def _axis_rot(axis: jax.Array, angle: jax.Array) -> jax.Array:
    return axis_angle_to_mat(axis * angle)


@dataclasses.dataclass(frozen=True)
class PandaKinematics:
    """Serial-chain kinematics from the model: link1 .. hand, TCP = site `gripper`.

    All arrays are static numpy constants resolved once from the model.
    """

    body_pos: np.ndarray  # [n, 3] body offset in parent
    body_quat: np.ndarray  # [n, 4]
    joint_axis: np.ndarray  # [n, 3] (zero for fixed bodies)
    joint_pos: np.ndarray  # [n, 3] hinge anchor in body frame
    joint_index: np.ndarray  # [n] index into q (-1 for fixed bodies)
    tcp_pos: np.ndarray  # [3] TCP in the last body's frame
    tcp_quat: np.ndarray  # [4]
    lower: np.ndarray  # [7] joint limits (rad)
    upper: np.ndarray  # [7]
    qpos_adr: np.ndarray  # [7] qpos addresses of the arm joints
    dof_adr: np.ndarray  # [7] dof addresses of the arm joints
    base_pos: np.ndarray  # [3] world pose of link0
    base_quat: np.ndarray  # [4]

    @classmethod
    def from_model(cls, m: mujoco.MjModel, tcp_site: str = "gripper") -> PandaKinematics:
        site = m.site(tcp_site)
        last = int(site.bodyid[0])
        chain = []
        b = last
        link0 = m.body("link0").id
        while b != link0:
            chain.append(b)
            b = int(m.body_parentid[b])
        chain = chain[::-1]
        jids = [m.joint(n).id for n in ARM_JOINTS]
        pos, quat, axis, jpos, jidx = [], [], [], [], []
        for b in chain:
            pos.append(m.body_pos[b])
            quat.append(m.body_quat[b])
            js = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b]
            if js:
                j = js[0]
                axis.append(m.jnt_axis[j])
                jpos.append(m.jnt_pos[j])
                jidx.append(jids.index(j))
            else:
                axis.append(np.zeros(3))
                jpos.append(np.zeros(3))
                jidx.append(-1)
        # link0's world pose (robot base; identity in our scenes).
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        return cls(
            body_pos=np.array(pos), body_quat=np.array(quat), joint_axis=np.array(axis),
            joint_pos=np.array(jpos), joint_index=np.array(jidx),
            tcp_pos=np.array(site.pos), tcp_quat=np.array(site.quat),
            lower=m.jnt_range[jids, 0].copy(), upper=m.jnt_range[jids, 1].copy(),
            qpos_adr=m.jnt_qposadr[jids].copy(), dof_adr=m.jnt_dofadr[jids].copy(),
            base_pos=d.xpos[link0].copy(), base_quat=d.xquat[link0].copy(),
        )

    def frames(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """World frames along the chain for arm joints `q` [7].

        Returns (body positions [n,3], body rotations [n,3,3], joint anchors [n,3],
        joint axes in world [n,3]); entries of fixed bodies have zero axes.
        """
        p = jnp.asarray(self.base_pos, jnp.float32)
        r = quat_to_mat(jnp.asarray(self.base_quat, jnp.float32))
        ps, rs, anchors, axes = [], [], [], []
        for i in range(len(self.body_pos)):
            p = p + r @ jnp.asarray(self.body_pos[i], jnp.float32)
            r = r @ quat_to_mat(jnp.asarray(self.body_quat[i], jnp.float32))
            if self.joint_index[i] >= 0:
                ax = jnp.asarray(self.joint_axis[i], jnp.float32)
                jp_ = jnp.asarray(self.joint_pos[i], jnp.float32)
                anchor = p + r @ jp_
                rj = _axis_rot(ax, q[self.joint_index[i]])
                axes.append(r @ ax)
                r = r @ rj
                p = anchor - r @ jp_
                anchors.append(anchor)
            else:
                anchors.append(p)
                axes.append(jnp.zeros(3))
            ps.append(p)
            rs.append(r)
        return jnp.stack(ps), jnp.stack(rs), jnp.stack(anchors), jnp.stack(axes)

    def fk(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """TCP pose for arm joints `q` [7]: (position [3] m, rotation [3,3])."""
        ps, rs, _, _ = self.frames(q)
        r = rs[-1] @ quat_to_mat(jnp.asarray(self.tcp_quat, jnp.float32))
        p = ps[-1] + rs[-1] @ jnp.asarray(self.tcp_pos, jnp.float32)
        return p, r

    def jacobian(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(TCP position [3], rotation [3,3], geometric Jacobian [6, 7]: rows v then omega)."""
        ps, rs, anchors, axes = self.frames(q)
        p = ps[-1] + rs[-1] @ jnp.asarray(self.tcp_pos, jnp.float32)
        r = rs[-1] @ quat_to_mat(jnp.asarray(self.tcp_quat, jnp.float32))
        cols = [None] * 7
        for i in range(len(self.body_pos)):
            j = int(self.joint_index[i])
            if j >= 0:
                w = axes[i]
                cols[j] = jnp.concatenate([jnp.cross(w, p - anchors[i]), w])
        return p, r, jnp.stack(cols, axis=1)

    def clip(self, q: jax.Array) -> jax.Array:
        return jnp.clip(q, self.lower, self.upper)

    def ik(
        self,
        q0: jax.Array,
        target_pos: jax.Array,
        target_rot: jax.Array,
        iters: int = 60,
        damping: float = 0.05,
        step: float = 1.0,
    ) -> tuple[jax.Array, jax.Array]:
        """Damped-least-squares IK from seed `q0` [7] to a TCP pose.

        dq = J^T (J J^T + damping^2 I)^-1 e per iteration, clipped to joint limits.
        Returns (q [7], final error norm: position m + orientation rad).
        """

        def body(_, q):
            p, r, jac = self.jacobian(q)
            e = jnp.concatenate([target_pos - p, orientation_error(target_rot, r)])
            jjt = jac @ jac.T + (damping**2) * jnp.eye(6)
            dq = jac.T @ jnp.linalg.solve(jjt, e)
            return self.clip(q + step * dq)

        q = jax.lax.fori_loop(0, iters, body, q0)
        p, r = self.fk(q)
        err = jnp.linalg.norm(target_pos - p) + jnp.linalg.norm(orientation_error(target_rot, r))
        return q, err
