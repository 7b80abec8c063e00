"""Small MJX tasks for RAPS at scale: a block-lift and a hinged-door replica of robosuite's
Lift and Door (thesis ch.2: sparse success, small initial-state randomisation).

Both speak the RAPS low-level protocol of `envs_mjx.raps`: action float32 [7] =
`[dpos (3), drot (3, axis-angle), gripper]` in [-1, 1], scaled by `pos_action_scale` /
`rot_action_scale` into the Panda's task-space impedance controller (`envs_mjx.robots.panda.
controller`), gripper +1 open / -1 closed; `ee_pose(state)` gives the TCP pose. Scene: the
shared table-top (`envs_mjx.skills._tabletop`). Lift: a 4 cm cube near (0.5, 0); success =
cube 4 cm above its rest height. Door: a cuboid panel on a vertical hinge (carried by a mocap
base so its pose is per-world traced state) with a horizontal bar handle on stand-offs; it
opens towards the robot; success = hinge angle > 0.3 rad. Reward = success (sparse) plus,
with `dense_reward`, robosuite-style reaching/grasping/progress terms, times `reward_scale`.
Observation (world frame): TCP pos (3), TCP quat (4), finger joints (2), then per task —
lift: cube pos (3), cube quat (4), cube - TCP (3); door: handle pos (3), handle - TCP (3),
hinge angle and velocity (2).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.core.backend import DataMaker, follow_mocap, mocap_parents, put_model
from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.core.env import Env, State
from envs_mjx.registry import register
from envs_mjx.robots.panda.controller import ImpedanceGains, delta_pose_target, impedance_torque
from envs_mjx.robots.panda.kinematics import PandaKinematics, mat_to_quat
from envs_mjx.robots.panda.model import FINGER_MAX, MENAGERIE_HOME
from envs_mjx.skills import _tabletop as tt

#: TCP pointing straight down, fingers closing along world x (menagerie home orientation).
TCP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], np.float32)


@dataclasses.dataclass(frozen=True)
class PandaTaskConfig:
    """Panda table-top task base (shared by the RAPS and PSL tasks; units: m, rad, s)."""

    impl: str = field(
        "jax", doc="physics backend: MJX 'jax' or MuJoCo Warp 'warp'", choices=("jax", "warp")
    )
    robot_source: str = field(
        "auto",
        doc="Franka model source: auto|menagerie|gymnasium_robotics",
        choices=("auto", "menagerie", "gymnasium_robotics"),
    )
    ctrl_dt: float = field(0.04, doc="low-level control period (s)", low=1e-4)
    n_substeps: int = field(4, doc="physics substeps per control step", low=1)
    solver_iterations: int = field(4, doc="MuJoCo constraint-solver iterations", low=1)
    ls_iterations: int = field(6, doc="MuJoCo line-search iterations", low=1)
    pos_action_scale: float = field(0.05, doc="metres per unit action per step", low=1e-4)
    rot_action_scale: float = field(0.2, doc="radians per unit action per step", low=1e-4)
    kp: tuple[float, ...] = field(
        (300.0, 300.0, 300.0, 50.0, 50.0, 50.0), doc="task-space stiffness [6]"
    )
    kd: tuple[float, ...] = field((34.0, 34.0, 34.0, 1.4, 1.4, 1.4), doc="task-space damping [6]")
    tcp_start: tuple[float, ...] = field(
        (0.45, 0.0, 0.25), doc="TCP position of the home posture episodes start at or near (m)"
    )
    naconmax: int = field(
        0, doc="warp only: contact buffer over all worlds (0 = 48 per world x 8192)", low=0
    )
    njmax: int = field(0, doc="warp only: constraint rows per world (0 = 256)", low=0)

    def __post_init__(self):
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 6:
                raise ConfigError(f"{name}: expected 6 values, got {getattr(self, name)!r}")
        if len(self.tcp_start) != 3:
            raise ConfigError(f"tcp_start: expected 3 values, got {self.tcp_start!r}")


@dataclasses.dataclass(frozen=True)
class RapsTaskConfig(PandaTaskConfig):
    """Shared configuration of the RAPS replica tasks (units: m, rad, s)."""

    tcp_noise: float = field(0.02, doc="uniform +- noise of the initial TCP position (m)", low=0.0)
    object_noise: float = field(
        0.03, doc="uniform +- xy noise of the cube / door base (m)", low=0.0
    )
    dense_reward: bool = field(True, doc="add robosuite-style shaping terms to the sparse success")
    reward_scale: float = field(0.05, doc="scale of the per-low-level-step reward", low=0.0)


class PandaTableTask(Env):
    """Panda + table + task objects; subclasses add `_add_objects`, `_place`, `_task_obs`,
    `_terms`."""

    def __init__(self, config: RapsTaskConfig):
        self.config = cfg = validate(config)
        self.mj_model, self.scene = tt.build_tabletop(
            self._add_objects,
            num_clutter=0,
            clutter_radius=0.02,
            clutter_half_length=0.04,
            num_obstacles=0,
            obstacle_half_size=(0.2, 0.01, 0.15),
            timestep=cfg.ctrl_dt / cfg.n_substeps,
            solver_iterations=cfg.solver_iterations,
            ls_iterations=cfg.ls_iterations,
            robot_source=cfg.robot_source,
        )
        m = self.mj_model
        self.kin = PandaKinematics.from_model(m)
        self.gains = ImpedanceGains(kp=tuple(cfg.kp), kd=tuple(cfg.kd))
        self._finger_qadr = np.array(
            [m.jnt_qposadr[m.joint(n).id] for n in ("finger_joint1", "finger_joint2")]
        )
        self.q_home = jnp.asarray(ik_home(self.kin, np.asarray(cfg.tcp_start)), jnp.float32)
        self.mjx_model = put_model(m, cfg.impl)
        self._mocap_parents = mocap_parents(m)  # the door's base (follow_mocap)
        self._make_data = DataMaker(m, cfg.impl, cfg.naconmax, cfg.njmax)
        self._resolve(m)

    # RAPS low-level protocol ------------------------------------------------
    @property
    def pos_action_scale(self) -> float:
        return self.config.pos_action_scale

    @property
    def rot_action_scale(self) -> float:
        return self.config.rot_action_scale

    def ee_pose(self, state: State) -> tuple[jax.Array, jax.Array]:
        """TCP position [3] (m) and rotation [3, 3], world frame."""
        return self.kin.fk(state.data.qpos[self.kin.qpos_adr])

    @property
    def action_size(self) -> int:
        return 7

    # Hooks -----------------------------------------------------------------
    def _add_objects(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def _resolve(self, m: mujoco.MjModel) -> None:
        """Static ids of task objects (numpy)."""

    def _place(self, key, data):
        raise NotImplementedError

    def _task_obs(self, data, tcp_pos) -> jax.Array:
        raise NotImplementedError

    def _terms(self, data, tcp_pos) -> dict[str, jax.Array]:
        raise NotImplementedError

    # Env -------------------------------------------------------------------
    def apply_action(self, data, action: jax.Array):
        """One low-level step of the protocol: action [7] in [-1, 1] = [dpos, drot, gripper]
        -> impedance targets -> `n_substeps` of physics. Returns the new data."""
        cfg = self.config
        p, r = self.kin.fk(data.qpos[self.kin.qpos_adr])
        a = jnp.clip(action, -1.0, 1.0)
        tp, tr = delta_pose_target(p, r, a[:6], cfg.pos_action_scale, cfg.rot_action_scale)
        return self._physics(data, tp, tr, FINGER_MAX * 0.5 * (a[6] + 1.0))

    def _physics(self, data, target_pos, target_rot, finger_target):
        kin = self.kin

        def sub(d, _):
            tau = impedance_torque(
                kin,
                d.qpos[kin.qpos_adr],
                d.qvel[kin.dof_adr],
                d.qfrc_bias[kin.dof_adr],
                target_pos,
                target_rot,
                self.q_home,
                self.gains,
            )
            d = mjx.step(
                follow_mocap(self.mjx_model, d, *self._mocap_parents),
                d.replace(ctrl=jnp.concatenate([tau, jnp.reshape(finger_target, (1,))])),
            )
            return d, None

        data, _ = jax.lax.scan(sub, data, (), self.config.n_substeps)
        return data

    def _obs(self, data) -> jax.Array:
        p, r = self.kin.fk(data.qpos[self.kin.qpos_adr])
        head = [p, mat_to_quat(r), data.qpos[self._finger_qadr]]
        return jnp.concatenate(head + [self._task_obs(data, p)]).astype(jnp.float32)

    def _reward(self, terms):
        dense = terms["reach"] + terms["grasp"] + terms["progress"]
        r = jnp.where(self.config.dense_reward, dense, 0.0) + terms["success"]
        return self.config.reward_scale * r

    def reset(self, key: jax.Array) -> State:
        cfg = self.config
        k_tcp, k_obj, k_rng = jax.random.split(key, 3)
        tcp = jnp.asarray(cfg.tcp_start) + jax.random.uniform(
            k_tcp, (3,), minval=-cfg.tcp_noise, maxval=cfg.tcp_noise
        )
        q_arm, _ = self.kin.ik(self.q_home, tcp, jnp.asarray(TCP_DOWN), iters=30)
        data = self._make_data()
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32).at[self.kin.qpos_adr].set(q_arm)
        qpos = qpos.at[self._finger_qadr].set(FINGER_MAX)
        data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel))
        data = self._place(k_obj, data)
        data = mjx.forward(follow_mocap(self.mjx_model, data, *self._mocap_parents), data)
        p, _ = self.kin.fk(data.qpos[self.kin.qpos_adr])
        terms = self._terms(data, p)
        metrics = {
            **{f"reward/{k}": v for k, v in terms.items() if k != "success"},
            "success": jnp.zeros(()),
        }
        info = {"rng": k_rng, "t": jnp.zeros((), jnp.int32)}
        return State(
            data=data,
            obs=self._obs(data),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics=metrics,
            info=info,
        )

    def policy_step(self, state: State, action: jax.Array) -> State:
        data = self.apply_action(state.data, action)
        p, _ = self.kin.fk(data.qpos[self.kin.qpos_adr])
        terms = self._terms(data, p)
        reward = self._reward(terms)
        obs = self._obs(data)
        diverged = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(obs)))
        metrics = {
            **{
                f"reward/{k}": jnp.where(diverged, 0.0, v)
                for k, v in terms.items()
                if k != "success"
            },
            "success": jnp.where(diverged, 0.0, terms["success"]),
        }
        info = {**state.info, "t": state.info["t"] + 1}
        return state.replace(
            data=data,
            obs=jnp.where(jnp.isfinite(obs), obs, 0.0),
            reward=jnp.where(diverged, 0.0, reward),
            done=diverged.astype(jnp.float32),
            metrics=metrics,
            info=info,
        )


class RapsLiftEnv(PandaTableTask):
    """Lift a 4 cm cube 4 cm off the table (robosuite Lift replica)."""

    HALF = 0.02

    def _add_objects(self, spec):
        b = spec.worldbody.add_body(name="cube", pos=[0.5, 0.0, self.HALF + 0.001])
        b.add_freejoint(name="cube_joint")
        g = b.add_geom(
            name="cube_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[self.HALF] * 3,
            density=500.0,
            rgba=[0.8, 0.1, 0.1, 1.0],
            friction=[1.0, 0.005, 0.0001],
            condim=3,
        )
        tt.set_collision(g, tt.OBJECT)

    def _resolve(self, m):
        self._cube_qadr = int(m.jnt_qposadr[m.joint("cube_joint").id])

    def _place(self, key, data):
        n = self.config.object_noise
        k1, k2 = jax.random.split(key)
        xy = jnp.array([0.5, 0.0]) + jax.random.uniform(k1, (2,), minval=-n, maxval=n)
        yaw = jax.random.uniform(k2, (), minval=-0.3, maxval=0.3)
        a = self._cube_qadr
        qpos = data.qpos.at[a : a + 3].set(jnp.array([xy[0], xy[1], self.HALF + 0.001]))
        qpos = qpos.at[a + 3 : a + 7].set(jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)]))
        return data.replace(qpos=qpos)

    def _cube(self, data):
        a = self._cube_qadr
        return data.qpos[a : a + 3], data.qpos[a + 3 : a + 7]

    def _task_obs(self, data, tcp_pos):
        pos, quat = self._cube(data)
        return jnp.concatenate([pos, quat, pos - tcp_pos])

    def _terms(self, data, tcp_pos):
        pos, _ = self._cube(data)
        d = jnp.linalg.norm(pos - tcp_pos)
        gap = jnp.sum(data.qpos[self._finger_qadr])
        # finger joints sum to 0.021-0.032 m on the 4 cm cube (pads), ~0 when closed empty
        held = (d < 0.03) & (gap > 0.5 * self.HALF) & (gap < 1.8 * self.HALF)
        lifted = pos[2] - (self.HALF + 0.001)
        return {
            "reach": 1.0 - jnp.tanh(10.0 * d),
            "grasp": 0.25 * held.astype(jnp.float32),
            "progress": jnp.clip(lifted / 0.04, 0.0, 1.0) * held,
            "success": (lifted > 0.04).astype(jnp.float32),
        }


class RapsDoorEnv(PandaTableTask):
    """Pull a hinged door open by its bar handle (robosuite Door replica, no latch)."""

    PANEL = (0.01, 0.15, 0.12)  # half sizes (x thickness, y width, z height)
    HANDLE_Y = 0.24  # handle bar distance from the hinge along the panel (m)
    STANDOFF = 0.07  # handle bar distance from the panel face (m)
    BAR_HALF = 0.05  # handle bar half length (m)
    HANDLE_Z = 0.23  # bar height (m): the hand (7 cm half length in x) clears the panel top
    BASE = (0.68, -0.12)  # nominal hinge xy

    def _add_objects(self, spec):
        px, py, pz = self.PANEL
        base = spec.worldbody.add_body(name="door_base", mocap=True, pos=[*self.BASE, 0.0])
        door = base.add_body(name="door", pos=[0.0, 0.0, 0.0])
        door.add_joint(
            name="door_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[0.0, 1.6],
            damping=0.5,
            armature=0.01,
        )
        geoms = [
            door.add_geom(
                name="door_panel",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[px, py, pz],
                pos=[0.0, py, pz + 0.01],
                density=300.0,
                rgba=[0.6, 0.4, 0.2, 1.0],
            ),
            # Horizontal bar (capsule axis along the panel, local y) at the stand-off tips.
            door.add_geom(
                name="door_handle",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                size=[0.012, self.BAR_HALF, 0.0],
                pos=[-self.STANDOFF - px, self.HANDLE_Y, self.HANDLE_Z],
                quat=[np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0],
                density=300.0,
                rgba=[0.8, 0.8, 0.8, 1.0],
            ),
        ]
        for dy in (-self.BAR_HALF + 0.008, self.BAR_HALF - 0.008):
            geoms.append(
                door.add_geom(
                    name=f"door_standoff{'l' if dy < 0 else 'r'}",
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[self.STANDOFF / 2, 0.008, 0.008],
                    pos=[-self.STANDOFF / 2 - px, self.HANDLE_Y + dy, self.HANDLE_Z],
                    density=300.0,
                    rgba=[0.8, 0.8, 0.8, 1.0],
                )
            )
        for g in geoms:
            g.contype, g.conaffinity = tt.OBJECT, 0  # touched by the gripper only

    def _resolve(self, m):
        self._hinge_qadr = int(m.jnt_qposadr[m.joint("door_hinge").id])
        self._hinge_dof = int(m.jnt_dofadr[m.joint("door_hinge").id])
        self._base_mocap = int(m.body_mocapid[m.body("door_base").id])

    def _place(self, key, data):
        n = self.config.object_noise
        xy = jnp.asarray(self.BASE) + jax.random.uniform(key, (2,), minval=-n, maxval=n)
        mpos = data.mocap_pos.at[self._base_mocap].set(jnp.array([xy[0], xy[1], 0.0]))
        return data.replace(mocap_pos=mpos)

    def _handle(self, data):
        """Handle grasp point (bar centre), world frame."""
        base = data.mocap_pos[self._base_mocap]
        th = data.qpos[self._hinge_qadr]
        local = jnp.array([-self.STANDOFF - self.PANEL[0], self.HANDLE_Y])
        c, s = jnp.cos(th), jnp.sin(th)
        xy = base[:2] + jnp.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
        return jnp.array([xy[0], xy[1], self.HANDLE_Z])

    def _task_obs(self, data, tcp_pos):
        h = self._handle(data)
        return jnp.concatenate(
            [
                h,
                h - tcp_pos,
                data.qpos[self._hinge_qadr : self._hinge_qadr + 1],
                data.qvel[self._hinge_dof : self._hinge_dof + 1],
            ]
        )

    def _terms(self, data, tcp_pos):
        d = jnp.linalg.norm(self._handle(data) - tcp_pos)
        angle = data.qpos[self._hinge_qadr]
        gap = jnp.sum(data.qpos[self._finger_qadr])
        held = (d < 0.03) & (gap < 0.03)
        return {
            "reach": 0.25 * (1.0 - jnp.tanh(10.0 * d)),
            "grasp": 0.25 * held.astype(jnp.float32),
            "progress": jnp.clip(angle / 0.3, 0.0, 1.0),
            "success": (angle > 0.3).astype(jnp.float32),
        }


def ik_home(kin: PandaKinematics, tcp: np.ndarray) -> np.ndarray:
    """Posture whose TCP is at `tcp` pointing down (the null-space posture target)."""
    q, _ = jax.jit(kin.ik, static_argnames=("iters",))(
        jnp.asarray(kin.clip(MENAGERIE_HOME), jnp.float32),
        jnp.asarray(tcp, jnp.float32),
        jnp.asarray(TCP_DOWN),
        iters=100,
    )
    return np.asarray(q)


register("raps_lift", RapsLiftEnv, RapsTaskConfig)
register("raps_door", RapsDoorEnv, RapsTaskConfig)
__all__ = ["PandaTaskConfig", "RapsDoorEnv", "RapsLiftEnv", "RapsTaskConfig"]
