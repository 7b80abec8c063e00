"""ManipGen `pick`: grasp a free rigid object from a local start pose among clutter.

Thesis ch.6 + appendix, ManipGen code facts (THESIS_NOTES.md):
  * start: TCP in a half-sphere of radius 0.08 m (+0.05 tolerance) above the object, gripper
    pointing at it, fingers open; object xy ~ U(0.3,0.7) x U(-0.2,0.2), yaw ~ U(-pi, pi);
    5 clutter capsules within 0.40 m, 2 wall obstacles (0.40 x 0.30 m) each present w.p. 0.7.
  * action: delta pose [dx, dtheta] * (0.05 m, 0.05 rad) into the task-space impedance
    controller, dt 1/60 s with 2 physics substeps, gripper held open, 120 steps; then the
    scripted phase closes the gripper (40 steps) and lifts 0.3 m (60 steps).
  * reward: ms(-1, grasp-keypoint distance) * exp(-3 d_xy(object moved)) * exp(-20 finger
    offset) - 5 * dir_change - 0.01 * (max(F, 1) - 1), + 20 on success; success = object
    lifted > 5 cm after the scripted lift with the gripper not fully closed.
Observation (float32 [obs_dim], world = robot-base frame), in order: TCP pos (3), TCP quat
(4), TCP linear+angular velocity (6), object pos (3), object quat (4), 16 object key-points
(48), initial object xy (2), finger joint positions (2), clutter xy relative to the object
(2 per clutter), obstacle centre xyz + yaw (cos, sin) relative to the object (5 per obstacle,
zero when absent), raw reward terms (5), last-step flag (1); then, when on, the reward's
nearest pre-grasp in the TCP frame (`obs_grasp_target`: position 3, closing and approach axes
6) and the arm's joints scaled to [-1, 1] over their limits (`obs_arm_joints`: 7), both on by
default.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.assets._grasps import grasp_check_line, kept_grasps
from envs_mjx.core.backend import WARP_GRAPH_MODES, DataMaker, put_model
from envs_mjx.core.cache import cache_root, model_fingerprint, save_npy
from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.core.env import Env, State, tree_where
from envs_mjx.registry import register
from envs_mjx.robots.panda.controller import (
    ImpedanceGains,
    delta_pose_target,
    finger_close_command,
    impedance_torque,
    tcp_wrench_from_joint_torque,
)
from envs_mjx.robots.panda.kinematics import (
    PandaKinematics,
    axis_angle_to_mat,
    mat_to_quat,
    orientation_error,
    quat_to_mat,
)
from envs_mjx.robots.panda.model import FINGER_MAX, MENAGERIE_HOME, PAD_FRICTION
from envs_mjx.skills import _tabletop as tt

REWARD_TERMS = ("grasp_keypoint", "object_moved", "finger_offset", "dir_change", "contact_force")

# Gripper key-points in the TCP frame (m): centre, both fingertips, and the palm.
_GRIPPER_KEYPOINTS = np.array(
    [[0.0, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, -0.04, 0.0], [0.0, 0.0, -0.05]], np.float32
)


def init_ik_tries_field(default: int):
    """Config field: start poses drawn per reset until the arm reaches one (`first_reached`)."""
    return field(
        default,
        doc="start poses drawn per reset (each with its half-turn twin); the first the arm "
        "reaches (IK error < init_ik_tolerance) is used, else the nearest; 0 = one draw, used "
        "whether reached or not (the sampler unconditioned)",
        low=0,
    )


def init_ik_tolerance_field():
    return field(0.01, doc="IK error (m + rad) below which a start pose counts as reached", low=0.0)


#: IK iterations that screen a candidate start (compose then solves the chosen one with the
#: full 60). grasp_handle door, 256 worlds, 16 tries on CPU: reset 567 ms with 20 vs 1353 ms
#: with 60, 0 misses either way (benchmarks/start_reach.py, 2026-12-23).
_SCREEN_IK_ITERS = 20


def first_reached(errs: jax.Array, tolerance: float) -> jax.Array:
    """Index of the first candidate start whose IK error is below `tolerance`, else of the
    lowest error (int32 [])."""
    ok = errs < tolerance
    return jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmin(errs))


@dataclasses.dataclass(frozen=True)
class PickConfig:
    """Configuration of the pick skill (units: m, rad, s)."""

    impl: str = field("jax", doc="physics backend: MJX 'jax' (CPU/GPU) or MuJoCo Warp 'warp' (GPU)",
                      choices=("jax", "warp"))
    robot_source: str = field("auto", doc="Franka model source: auto|menagerie|gymnasium_robotics",
                              choices=("auto", "menagerie", "gymnasium_robotics"))
    object_family: str = field("box", doc="procedural family of the target object (see envs_mjx.assets)")
    object_seed: int = field(6, doc="seed of the procedural target object (6: a 3.7 x 7 x 3.6 cm block)", low=0)
    object_size: float = field(0.07, doc="longest side of the target object (m)", low=0.06, high=0.30)
    object_mesh: str = field("", doc="optional folder of user .obj/.stl meshes; its first mesh becomes the target")
    num_objects: int = field(0, doc="multi-object batch: >0 gives every world its own object of this many "
                             "procedural ones (per-world geometry slots, envs_mjx.assets.multi); 0 = one object", low=0)
    object_set_seed: int = field(0, doc="seed of the procedural object set (num_objects > 0)", low=0)
    object_size_range: tuple[float, ...] = field((0.06, 0.12), doc="longest-side range of the object set (m)",
                                                 low=0.02, high=0.30)
    object_slots: int = field(1, doc="convex collision hulls per object in the multi-object batch", low=1, high=8)
    object_hull_vertices: int = field(32, doc="vertex cap of each multi-object collision hull", low=8, high=128)
    num_grasps: int = field(64, doc="pre-grasp poses kept for the grasp-keypoint reward", low=1)
    grasp_candidates: int = field(256, doc="antipodal grasp candidates sampled on the host", low=1)
    grasp_check: bool = field(True, doc="keep only candidates whose scripted close+lift succeeds in simulation")
    grasp_keep: tuple[int, ...] = field(
        (), doc="candidate indices to keep instead of running the check (one object/handle): a trained run's set "
        "(`genjax train` records it; exports carry it), so a rebuild on another backend sees "
        "the trained pre-grasps")
    # Measured (CPU, default box): the 154 pre-grasps passing 2 trials (one grasp rotation,
    # whose IK misses at some object yaws) lifted the object in 79% of 12 fresh perturbed
    # trials, 44% of them in >= 90%; 6 trials with the half-turn twin (see
    # scripted_grasp_success) keep 118 at 92.6% held-out, 75% of them in >= 90%.
    grasp_check_trials: int = field(6, doc="perturbed close+lift trials per candidate (random object pose in the workspace, noisy hand pose); a candidate must pass all", low=1)
    grasp_check_pos_noise: float = field(0.003, doc="std of the hand-position perturbation of the grasp check (m)", low=0.0)
    grasp_check_rot_noise: float = field(0.05, doc="std of the hand-rotation perturbation of the grasp check (rad)", low=0.0)
    episode_length: int = field(120, doc="policy steps per episode before the scripted close+lift", low=1)
    ctrl_dt: float = field(1.0 / 60.0, doc="control period (s)", low=1e-4)
    n_substeps: int = field(2, doc="physics substeps per control step", low=1)
    solver_iterations: int = field(5, doc="MuJoCo constraint-solver iterations", low=1)
    ls_iterations: int = field(8, doc="MuJoCo line-search iterations", low=1)
    max_contact_points: int = field(32, doc="MJX: keep only this many most-penetrating contacts per condim group (-1 = all)", low=-1)
    max_geom_pairs: int = field(8, doc="MJX: test only this many nearest geom pairs per collision-function group (-1 = all)", low=-1)
    pos_action_scale: float = field(0.05, doc="metres per unit action (translation)", low=0.0)
    rot_action_scale: float = field(0.05, doc="radians per unit action (rotation)", low=0.0)
    kp: tuple[float, ...] = field((300.0, 300.0, 300.0, 50.0, 50.0, 50.0), doc="task-space stiffness [6]", low=0.0)
    kd: tuple[float, ...] = field((34.0, 34.0, 34.0, 1.4, 1.4, 1.4), doc="task-space damping [6]", low=0.0)
    object_x: tuple[float, ...] = field((0.3, 0.7), doc="object x range (m)")
    object_y: tuple[float, ...] = field((-0.2, 0.2), doc="object y range (m)")
    init_radius: float = field(0.08, doc="start half-sphere radius around the object (m)", low=0.0)
    init_tolerance: float = field(0.05, doc="extra radial tolerance of the start pose (m)", low=0.0)
    init_min_elevation: float = field(0.6, doc="lowest start elevation above the horizon (rad)", low=0.0, high=1.5708)
    init_ik_tries: int = init_ik_tries_field(4)
    init_ik_tolerance: float = init_ik_tolerance_field()
    num_clutter: int = field(5, doc="clutter capsules per world", low=0)
    clutter_max_dist: float = field(0.40, doc="clutter lies within this distance of the object (m)", low=0.0)
    clutter_radius: float = field(0.02, doc="clutter capsule radius (m)", low=0.005)
    clutter_half_length: float = field(0.04, doc="clutter capsule half-length (m)", low=0.0)
    num_obstacles: int = field(2, doc="wall obstacles per world", low=0)
    obstacle_prob: float = field(0.7, doc="probability each obstacle is present", low=0.0, high=1.0)
    obstacle_dist: tuple[float, ...] = field((0.12, 0.25), doc="obstacle distance from the object (m)")
    close_steps: int = field(40, doc="scripted gripper-closing steps after the episode", low=0)
    # Measured: a 10-step ramp lifts 99.1% of exact pre-grasps in MJX vs 91.2% for the step
    # command (which squeezes 7 cm grasps out), and admits 55 instead of 37 of the 96 wide
    # grasp candidates; but full-preset PPO (H200, 4096 worlds) then reached 5% training
    # success at 34.7M env steps vs 65% at 34M with the step command, so 0 stays the default.
    close_ramp_steps: int = field(0, doc="the scripted close ramps the finger command from open to 0 over this many steps "
                                  "(0 = step command, the default PPO was measured with)", low=0)
    lift_steps: int = field(60, doc="scripted lifting steps after closing", low=1)
    lift_height: float = field(0.3, doc="scripted lift height (m)", low=0.0)
    success_height: float = field(0.05, doc="lift (m) that counts as success", low=0.0)
    reward_scales: tuple[float, ...] = field((1.0, 1.0, 1.0, 5.0, 0.01),
                                             doc="scales of (grasp*object*finger product, -, -, dir_change, contact_force)")
    success_bonus: float = field(20.0, doc="reward added on success", low=0.0)
    obs_grasp_target: bool = field(
        True, doc="append the reward's nearest pre-grasp to the observation: its position (m), closing and "
        "approach axes in the TCP frame (a privileged teacher input, as grasp_handle's; with obs_arm_joints "
        "PPO cylinder 97.6 / 97.5 % held-out over two seeds vs 0 % plain, H100 2026-12-24)")
    obs_arm_joints: bool = field(True, doc="append the arm's 7 joint positions, scaled to [-1, 1] over their limits")
    domain_randomization: bool = field(False, doc="per-world object friction U(0.6,1.2), object mass x U(0.8,1.2), finger-pad friction PAD_FRICTION x U(0.8,1.2)")
    naconmax: int = field(0, doc="warp only: contact buffer over all worlds (0 = 48 per world x 8192)", low=0)
    njmax: int = field(0, doc="warp only: constraint rows per world (0 = auto)", low=0)
    warp_graph_mode: str = field("auto", doc="warp only: CUDA-graph capture of MuJoCo Warp calls: auto (MJX default: "
                                 "warp on GPU)|warp|warp_staged|none (envs_mjx.core.backend)", choices=WARP_GRAPH_MODES)

    def __post_init__(self):
        for name in ("object_x", "object_y", "obstacle_dist", "object_size_range"):
            v = getattr(self, name)
            if len(v) != 2 or v[0] > v[1]:
                raise ConfigError(f"{name}: expected (low, high) with low <= high, got {v!r}")
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 6:
                raise ConfigError(f"{name}: expected 6 values, got {getattr(self, name)!r}")
        if len(self.reward_scales) != 5:
            raise ConfigError(f"reward_scales: expected 5 values, got {self.reward_scales!r}")
        if self.grasp_keep and self.num_objects:
            raise ConfigError("grasp_keep: one object only (num_objects > 0 checks its own)")


def multi_scale(temp: float, d: jax.Array) -> jax.Array:
    """ManipGen's multi-scale kernel: mean over k=0..3 of exp(temp * d * 10^k)."""
    return jnp.mean(jnp.exp(temp * d * jnp.array([1.0, 10.0, 100.0, 1000.0])))


def _nearest_pick_grasp(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w):
    """(mean key-point distance (m), world pos [3], rot [3, 3]) of the pre-grasp pose nearest
    the gripper by the reward's key-points."""
    kp = jnp.asarray(_GRIPPER_KEYPOINTS)
    ee = tcp_pos + kp @ tcp_rot.T  # [4, 3]
    gk = grasp_pos_w[:, None, :] + jnp.einsum("gij,kj->gki", grasp_rot_w, kp)  # [G, 4, 3]
    d = jnp.mean(jnp.linalg.norm(gk - ee[None], axis=-1), axis=-1)
    i = jnp.argmin(d)
    return d[i], grasp_pos_w[i], grasp_rot_w[i]


def _reward_grasp_keypoint(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w) -> jax.Array:
    """Mean key-point distance (m) from the gripper to the nearest pre-grasp pose."""
    return _nearest_pick_grasp(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w)[0]


def grasp_target_obs(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w) -> jax.Array:
    """[9]: a pre-grasp pose in the TCP frame: its position (m), then its closing (y) and
    approach (z) axes (the `obs_grasp_target` input of pick and grasp_handle)."""
    return jnp.concatenate([tcp_rot.T @ (grasp_pos_w - tcp_pos), (tcp_rot.T @ grasp_rot_w)[:, 1:].T.ravel()])


def arm_joints_obs(q, lower, upper) -> jax.Array:
    """[7]: arm joint positions scaled to [-1, 1] over their limits (`obs_arm_joints`)."""
    lo, hi = jnp.asarray(lower), jnp.asarray(upper)
    return 2.0 * (q - lo) / (hi - lo) - 1.0


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def _look_at(direction: jax.Array, roll: jax.Array) -> jax.Array:
    """Rotation whose z axis is `direction` (unit [3]) with a roll about it."""
    z = direction / jnp.linalg.norm(direction)
    ref = jnp.where(jnp.abs(z[2]) > 0.95, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]))
    x = jnp.cross(ref, z)
    x = x / jnp.linalg.norm(x)
    y = jnp.cross(z, x)
    c, s = jnp.cos(roll), jnp.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return jnp.stack([x, y, z], axis=1)


class PickEnv(Env):
    """The ManipGen pick skill on one world (see module docstring)."""

    has_terminal_phase = True

    def __init__(self, config: PickConfig = PickConfig(), asset: Any = None, grasps: Any = None):
        self.config = cfg = validate(config)
        from envs_mjx.assets import objects

        self.objects = None  # multi-object batch: an envs_mjx.assets.multi.ObjectSet
        if cfg.num_objects:
            from envs_mjx.assets import multi

            self.objects = multi.make_object_set(cfg.num_objects, cfg.object_set_seed, cfg.object_size_range,
                                                 cfg.object_slots, cfg.object_hull_vertices)
            asset = self.objects.assets[0]
        if asset is None:
            asset = _default_asset(cfg)
        self.asset = asset
        if grasps is None and self.objects is not None:
            grasps = multi.sample_set_grasps(self.objects, cfg.grasp_candidates, cfg.object_set_seed)
        if grasps is None:
            grasps = objects.sample_antipodal_grasps(asset, cfg.grasp_candidates,
                                                     np.random.default_rng(cfg.object_seed))
        if len(grasps) == 0:
            raise ValueError(f"object_family: no antipodal grasp found on {getattr(asset, 'name', asset)!r}")

        def add_target(spec):
            if self.objects is not None:
                multi.add_object_slots(spec, self.objects, "object", pos=(0.5, 0.0, asset.rest_height + 0.002),
                                       contype=tt.OBJECT, conaffinity=tt.CONAFFINITY[tt.OBJECT])
                return
            objects.add_object(spec, asset, "object", pos=(0.5, 0.0, asset.rest_height + 0.002),
                               quat=(1.0, 0.0, 0.0, 0.0), contype=tt.OBJECT,
                               conaffinity=tt.CONAFFINITY[tt.OBJECT])

        self.mj_model, self.scene = tt.build_tabletop(
            add_target,
            num_clutter=cfg.num_clutter, clutter_radius=cfg.clutter_radius,
            clutter_half_length=cfg.clutter_half_length, num_obstacles=cfg.num_obstacles,
            obstacle_half_size=(0.20, 0.01, 0.15), timestep=cfg.ctrl_dt / cfg.n_substeps,
            solver_iterations=cfg.solver_iterations, ls_iterations=cfg.ls_iterations,
            robot_source=cfg.robot_source, max_contact_points=cfg.max_contact_points,
            max_geom_pairs=cfg.max_geom_pairs,
        )
        m = self.mj_model
        self.kin = PandaKinematics.from_model(m)
        self.gains = ImpedanceGains(kp=tuple(cfg.kp), kd=tuple(cfg.kd))
        # Static indices (numpy, resolved once).
        self._obj_qadr = int(m.jnt_qposadr[m.joint("object_joint").id])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ("finger_joint1", "finger_joint2")])
        self._clutter_qadr = np.array([m.jnt_qposadr[m.joint(f"clutter{i}_joint").id]
                                       for i in range(cfg.num_clutter)], dtype=np.int64)
        self._obstacle_mocap = np.array([m.body_mocapid[m.body(f"obstacle{i}").id]
                                         for i in range(cfg.num_obstacles)], dtype=np.int64)
        self._keypoints = jnp.asarray(np.asarray(asset.keypoints, np.float32))
        self._obj_radius = float(np.max(np.linalg.norm(np.asarray(asset.keypoints)[:, :2], axis=-1)))
        self._rest_height = float(asset.rest_height)
        self._top_height = float(np.max(np.asarray(asset.mesh.vertices)[:, 2])) if hasattr(asset, "mesh") else self._rest_height
        self.q_home = jnp.asarray(_home_q(self.kin), jnp.float32)
        self._finger_open = FINGER_MAX
        self.mjx_model = put_model(m, cfg.impl, cfg.warp_graph_mode)
        self._make_data = DataMaker(m, cfg.impl, cfg.naconmax, cfg.njmax)
        if self.objects is not None:
            self._init_multi(multi, grasps)
            return
        # candidate indices kept (`grasp_keep`; None: no check ran)
        grasps, self.grasp_keep = kept_grasps(
            type(self).__name__, repr(getattr(asset, "name", asset)), grasps, cfg.grasp_keep,
            self._cached_grasp_check if cfg.grasp_check else None)
        if self.grasp_keep is not None:
            if len(grasps) == 0:
                raise ValueError(f"object_family: no pre-grasp of {getattr(asset, 'name', asset)!r} "
                                 "survived the scripted grasp check (try another object_seed)")
        self.grasps = grasps
        g_pos, g_rot = _pad_grasps(np.asarray(grasps.pos), np.asarray(grasps.rot), cfg.num_grasps)
        self._grasp_pos = jnp.asarray(g_pos, jnp.float32)
        self._grasp_rot = jnp.asarray(g_rot, jnp.float32)

    def _init_multi(self, multi, grasps):
        """Per-object tables (leading dim num_objects) replacing the single-object constants;
        the world's object id lives in `data.userdata[0]` (see envs_mjx.assets.multi)."""
        cfg, objs = self.config, self.objects
        if cfg.impl != "jax":
            raise ConfigError("num_objects: the multi-object batch needs impl='jax'")
        self._layout = multi.SlotLayout.from_model(self.mj_model, "object", objs.slots)
        self._table = objs.table()
        self._keypoints = self._table.keypoints
        self._rest_height = self._table.rest_height
        self._top_height = self._table.top_height
        self._obj_radius = self._table.radius
        if cfg.grasp_check:
            oid = np.concatenate([np.full(len(g), i) for i, g in enumerate(grasps)]).astype(np.int32)
            pos = np.concatenate([g.pos for g in grasps])
            rot = np.concatenate([g.rot for g in grasps])
            ok = self._cached_grasp_check(pos, rot, oid)
            grasps = [g.take(ok[oid == i]) for i, g in enumerate(grasps)]
            print(grasp_check_line(type(self).__name__, f"{len(grasps)} objects", ok, grasps), flush=True)
        self.grasps = grasps
        padded = [_pad_grasps(np.asarray(g.pos), np.asarray(g.rot), cfg.num_grasps) if len(g) else
                  (np.zeros((cfg.num_grasps, 3)), np.tile(np.eye(3), (cfg.num_grasps, 1, 1))) for g in grasps]
        # Objects left without a pre-grasp keep a far-away dummy (reward term ~0, never chosen).
        self._grasp_pos = jnp.asarray(np.stack([p if len(g) else p + 10.0 for (p, _), g in zip(padded, grasps, strict=True)]),
                                      jnp.float32)
        self._grasp_rot = jnp.asarray(np.stack([r for _, r in padded]), jnp.float32)
        self.has_grasps = np.array([len(g) > 0 for g in grasps])

    def _object_id(self, data):
        """int32 [] object id of this world (multi-object batch) or None."""
        return None if self.objects is None else data.userdata[0].astype(jnp.int32)

    def _world_model(self, data):
        """The mjx.Model of this world: the object's geometry swapped in (multi-object)."""
        oid = self._object_id(data)
        return self.mjx_model if oid is None else self._table.apply(self.mjx_model, oid, self._layout)

    @staticmethod
    def _row(x, oid):
        return x if oid is None else x[oid]

    def randomization_fn(self):
        """Per-world `(mjx_model, keys) -> (batched model, in_axes)` for `VmapWrapper` /
        `genjax.rl.ppo.train(randomization_fn=...)`; None unless `domain_randomization`."""
        if not self.config.domain_randomization:
            return None
        from envs_mjx.core.randomize import make_randomization_fn

        m = self.mj_model
        obj_geoms = [m.geom(i).name for i in range(m.ngeom)
                     if m.geom_bodyid[i] == m.body("object").id and m.geom_contype[i]]
        pads = [n for n in (m.geom(i).name for i in range(m.ngeom)) if "_pad" in n]
        obj_fn = make_randomization_fn(m, friction_geoms=obj_geoms, friction_range=(0.6, 1.2),
                                       mass_bodies=["object"], mass_scale_range=(0.8, 1.2))
        pad_fn = make_randomization_fn(m, friction_geoms=pads,
                                       friction_range=(0.8 * PAD_FRICTION, 1.2 * PAD_FRICTION))

        def fn(model, keys):
            k1, k2 = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
            batched, axes = obj_fn(model, k1)
            pad_f = pad_fn(model, k2)[0].geom_friction
            ids = np.array([m.geom(n).id for n in pads])
            friction = batched.geom_friction.at[:, ids, 0].set(pad_f[:, ids, 0])
            return batched.tree_replace({"geom_friction": friction}), axes

        return fn

    # ---------------------------------------------------------------- sizes
    @property
    def action_size(self) -> int:
        return 6

    @property
    def episode_length(self) -> int:
        return self.config.episode_length

    # ---------------------------------------------------------------- helpers
    def _object_pose(self, qpos):
        a = self._obj_qadr
        return qpos[a:a + 3], qpos[a + 3:a + 7]

    def _tcp(self, data):
        q = data.qpos[self.kin.qpos_adr]
        qd = data.qvel[self.kin.dof_adr]
        p, r, jac = self.kin.jacobian(q)
        return p, r, jac, jac @ qd

    def _physics(self, data, target_pos, target_rot, finger_target):
        """One control step: n_substeps of impedance torque + mjx.step."""
        kin, cfg = self.kin, self.config

        def sub(d, _):
            q = d.qpos[kin.qpos_adr]
            qd = d.qvel[kin.dof_adr]
            tau = impedance_torque(kin, q, qd, d.qfrc_bias[kin.dof_adr], target_pos, target_rot,
                                   self.q_home, self.gains)
            ctrl = jnp.concatenate([tau, jnp.array([finger_target])])
            d = mjx.step(self._world_model(d), d.replace(ctrl=ctrl))
            return d, None

        data, _ = jax.lax.scan(sub, data, (), cfg.n_substeps)
        return data

    # ---------------------------------------------------------------- reset
    def reset(self, key: jax.Array) -> State:
        cfg = self.config
        keys = jax.random.split(key, 12)
        ox = jax.random.uniform(keys[1], (), minval=cfg.object_x[0], maxval=cfg.object_x[1])
        oy = jax.random.uniform(keys[2], (), minval=cfg.object_y[0], maxval=cfg.object_y[1])
        yaw = jax.random.uniform(keys[3], (), minval=-jnp.pi, maxval=jnp.pi)
        oid = None
        if self.objects is not None:
            oid = jax.random.choice(keys[10], len(self.objects), p=jnp.asarray(self.has_grasps / self.has_grasps.sum()))
        obj_pos = jnp.array([ox, oy, self._row(self._rest_height, oid) + 0.001])
        obj_quat = _yaw_quat(yaw)

        # Start TCP pose: half-sphere above the object's top, pointing at its centre, that the
        # arm reaches (`_reachable_start`).
        top = obj_pos + jnp.array([0.0, 0.0, self._row(self._top_height, oid)])
        tcp_pos, tcp_rot = self._reachable_start(keys[4:8], obj_pos, top)

        # Clutter: lying capsules around the object, outside its footprint.
        n_c = cfg.num_clutter
        ck = jax.random.split(keys[8], 3)
        r_min = self._row(self._obj_radius, oid) + cfg.clutter_half_length + cfg.clutter_radius + 0.02
        cr = jax.random.uniform(ck[0], (n_c,), minval=r_min,
                                maxval=jnp.maximum(cfg.clutter_max_dist, r_min + 1e-3))
        ca = jax.random.uniform(ck[1], (n_c,), minval=-jnp.pi, maxval=jnp.pi)
        cyaw = jax.random.uniform(ck[2], (n_c,), minval=-jnp.pi, maxval=jnp.pi)
        clutter_xy = obj_pos[:2] + cr[:, None] * jnp.stack([jnp.cos(ca), jnp.sin(ca)], -1)

        # Wall obstacles on different sides of the object, facing it, each present w.p. p.
        n_o = cfg.num_obstacles
        ok = jax.random.split(keys[9], 4)
        present = jax.random.bernoulli(ok[0], cfg.obstacle_prob, (n_o,))
        od = jax.random.uniform(ok[1], (n_o,), minval=cfg.obstacle_dist[0], maxval=cfg.obstacle_dist[1])
        base = jax.random.uniform(ok[2], (), minval=-jnp.pi, maxval=jnp.pi)
        oa = base + jnp.arange(n_o) * (2 * jnp.pi / max(n_o, 1)) + jax.random.uniform(
            ok[3], (n_o,), minval=-0.5, maxval=0.5)
        obstacle_xy = obj_pos[:2] + (od + self._row(self._obj_radius, oid))[:, None] * jnp.stack([jnp.cos(oa), jnp.sin(oa)], -1)
        return self.compose(keys[0], obj_pos, obj_quat, tcp_pos, tcp_rot, clutter_xy, cyaw,
                            obstacle_xy, oa + jnp.pi / 2, present, object_id=oid)

    def _reachable_start(self, keys, obj_pos, top):
        """Start TCP (pos [3], rot [3, 3]) in the half-sphere shell above `top`, aimed at
        `obj_pos`, that the arm reaches: `init_ik_tries` draws, each with its half-turn twin
        about the approach axis (roll + pi: the same gripper, so the roll stays uniform); the
        first whose IK error is below `init_ik_tolerance` (draw order, the drawn roll before its
        twin), else the one with the lowest error; 0 tries: the first draw as drawn. With one
        draw and no twin, 170 of 1024 box starts missed their pose (IK error > 0.01; 133 >
        0.05, the arm stopped at a joint limit; `benchmarks/start_reach.py`, 2026-12-23)."""
        cfg = self.config
        n = max(cfg.init_ik_tries, 1)
        az = jax.random.uniform(keys[0], (n,), minval=-jnp.pi, maxval=jnp.pi)
        el = jax.random.uniform(keys[1], (n,), minval=cfg.init_min_elevation, maxval=jnp.pi / 2)
        rad = cfg.init_radius + jax.random.uniform(keys[2], (n,), maxval=cfg.init_tolerance)
        offset = rad[:, None] * jnp.stack(
            [jnp.cos(el) * jnp.cos(az), jnp.cos(el) * jnp.sin(az), jnp.sin(el)], axis=-1
        )
        pos = jnp.repeat(top + offset, 2, axis=0)  # [2n], twins adjacent
        roll = jax.random.uniform(keys[3], (n,), minval=-jnp.pi, maxval=jnp.pi)
        roll = jnp.stack([roll, roll + jnp.pi], axis=1).reshape(-1)
        rot = jax.vmap(lambda p, r: _look_at(obj_pos - p, r))(pos, roll)
        if cfg.init_ik_tries == 0:  # the sampler alone, reached or not
            return pos[0], rot[0]
        errs = jax.vmap(lambda p, r: self.kin.ik(self.q_home, p, r, iters=_SCREEN_IK_ITERS)[1])(pos, rot)
        i = first_reached(errs, cfg.init_ik_tolerance)
        return pos[i], rot[i]

    def compose(self, rng, obj_pos, obj_quat, tcp_pos, tcp_rot, clutter_xy, clutter_yaw,
                obstacle_xy, obstacle_yaw, obstacle_present, object_id=None, observe=True) -> State:
        """Initial `State` from explicit poses (world frame, m / rad); `reset` samples them.

        clutter_xy [num_clutter, 2], clutter_yaw [num_clutter]; obstacle_xy [num_obstacles, 2],
        obstacle_yaw [num_obstacles], obstacle_present bool [num_obstacles] (absent ones are
        parked far away). The arm configuration comes from IK to (tcp_pos, tcp_rot).
        object_id: int32 [] object of the multi-object batch (required there, else unused).
        observe=False (static): an empty `obs`, for the scripted grasp check, which reads none
        and runs at construction, before the kept pre-grasps `obs_grasp_target` needs exist.
        """
        cfg = self.config
        q_arm, ik_err = self.kin.ik(self.q_home, tcp_pos, tcp_rot)
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        qpos = qpos.at[self.kin.qpos_adr].set(q_arm)
        qpos = qpos.at[self._finger_qadr].set(self._finger_open)
        qpos = qpos.at[self._obj_qadr:self._obj_qadr + 3].set(obj_pos)
        qpos = qpos.at[self._obj_qadr + 3:self._obj_qadr + 7].set(obj_quat)
        for i in range(cfg.num_clutter):
            a = int(self._clutter_qadr[i])
            qpos = qpos.at[a:a + 3].set(jnp.array([clutter_xy[i, 0], clutter_xy[i, 1], cfg.clutter_radius + 0.001]))
            qpos = qpos.at[a + 3:a + 7].set(_yaw_quat(clutter_yaw[i]))
        data = self._make_data()
        data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), ctrl=jnp.zeros_like(data.ctrl))
        if self.objects is not None:
            data = data.replace(userdata=data.userdata.at[0].set(jnp.asarray(object_id, data.userdata.dtype)))
        n_o = cfg.num_obstacles
        obstacle = jnp.zeros((max(n_o, 1), 5))
        if n_o:
            park = jnp.stack([jnp.full((n_o,), tt.PARK_X), -1.0 - 0.6 * jnp.arange(n_o)], -1)
            oxy = jnp.where(obstacle_present[:, None], obstacle_xy, park)
            opos = jnp.concatenate([oxy, jnp.full((n_o, 1), 0.15)], -1)
            mpos = data.mocap_pos.at[self._obstacle_mocap].set(opos)
            mquat = data.mocap_quat.at[self._obstacle_mocap].set(jax.vmap(_yaw_quat)(obstacle_yaw))
            data = data.replace(mocap_pos=mpos, mocap_quat=mquat)
            rel = jnp.concatenate([opos - obj_pos, jnp.cos(obstacle_yaw)[:, None],
                                   jnp.sin(obstacle_yaw)[:, None]], -1)
            obstacle = jnp.where(obstacle_present[:, None], rel, 0.0)
        data = mjx.forward(self._world_model(data), data)

        tcp = self._tcp(data)
        r = tcp[1]
        info = {
            "rng": rng,
            "t": jnp.zeros((), jnp.int32),
            "obj_init_pos": obj_pos,
            "prev_tcp_z": r[:, 2],
            "obstacles": obstacle,
            "terminal_pending": jnp.zeros((), bool),
            "truncation": jnp.zeros(()),
            "ik_error": ik_err,
        }
        terms = {k: jnp.zeros(()) for k in REWARD_TERMS}
        metrics = {**{f"reward/{k}": v for k, v in terms.items()}, "success": jnp.zeros(()),
                   "lift": jnp.zeros(()), "diverged": jnp.zeros(())}
        obs = self._obs(data, info, terms, jnp.zeros(()), tcp) if observe else jnp.zeros((0,), jnp.float32)
        return State(data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info=info)

    def _cached_grasp_check(self, pos: np.ndarray, rot: np.ndarray, oids: np.ndarray | None = None) -> np.ndarray:
        """`scripted_grasp_success` over candidates, memoised on disk (the check compiles a
        batched close+lift; its answer depends only on the model, object and grasps).
        `oids` int32 [N]: each candidate's object in the multi-object batch."""
        import hashlib
        import os

        cfg = self.config
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(pos, np.float32).tobytes())
        h.update(np.ascontiguousarray(rot, np.float32).tobytes())
        h.update(np.ascontiguousarray(self._keypoints).tobytes())
        if oids is not None:
            h.update(np.ascontiguousarray(oids, np.int32).tobytes())
            h.update(repr((self.objects.names, [np.round(c["vert"], 6).tobytes() for c in self.objects.convex])).encode())
        for part in getattr(self.asset, "parts", ()):
            h.update(repr((part.type, np.round(np.asarray(part.size), 6).tolist(),
                           None if part.vertices is None else np.asarray(part.vertices).round(6).tolist())).encode())
        h.update(model_fingerprint(self.mj_model))  # robot source, limits, friction, solver
        h.update(repr((self.scene.source.name, cfg.ctrl_dt, cfg.n_substeps, cfg.close_steps, cfg.lift_steps,
                       cfg.lift_height, cfg.success_height, cfg.kp, cfg.kd, cfg.solver_iterations,
                       cfg.ls_iterations, cfg.max_contact_points, cfg.max_geom_pairs, cfg.impl,
                       cfg.grasp_check_trials, cfg.grasp_check_pos_noise, cfg.grasp_check_rot_noise,
                       cfg.object_x, cfg.object_y, PAD_FRICTION, cfg.close_ramp_steps, mujoco.__version__, 3)).encode())
        path = os.path.join(cache_root(), "grasp_checks", h.hexdigest()[:32] + ".npy")
        if os.path.exists(path):
            ok = np.load(path, allow_pickle=False)
            if ok.shape == (len(pos),):
                return ok
        trials = cfg.grasp_check_trials
        keys = jax.random.split(jax.random.PRNGKey(cfg.object_seed), len(pos) * trials)
        keys = np.asarray(keys).reshape(len(pos), trials, *keys.shape[1:])
        oid_arg = np.zeros(len(pos), np.int32) if oids is None else np.asarray(oids, np.int32)

        def one(p, r, o, k):
            return self.scripted_grasp_success(p, r, None if oids is None else o, k)

        check = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, None, None, 0))))
        ok = np.ones(len(pos), bool)
        chunk = 256  # bounded memory: chunk x trials worlds per call
        saved = self._make_data.kwargs
        if cfg.impl == "warp":  # Warp's one contact buffer serves the whole chunk of worlds
            self._make_data.kwargs = dict(saved, naconmax=48 * chunk * trials)
        try:
            for s in range(0, len(pos), chunk):
                sl = slice(s, s + chunk)
                r = check(jnp.asarray(pos[sl], jnp.float32), jnp.asarray(rot[sl], jnp.float32),
                          jnp.asarray(oid_arg[sl]), jnp.asarray(keys[sl]))
                ok[sl] = np.asarray(r).all(axis=1)
        finally:
            self._make_data.kwargs = saved
        save_npy(path, ok)
        return ok

    def scripted_grasp_success(self, grasp_pos: jax.Array, grasp_rot: jax.Array,
                               object_id: jax.Array | None = None,
                               key: jax.Array | None = None) -> jax.Array:
        """Does the scripted close+lift from this pre-grasp TCP pose (object frame, [3] and
        [3,3]) lift the object? No clutter or obstacles. With `key=None` the object is at
        (0.5, 0), yaw 0, and the hand exactly at the grasp; with a key the object gets a random
        pose in the workspace (`object_x/y`, any yaw) and the hand a perturbation of
        `grasp_check_pos/rot_noise`, so only grasps robust to a policy's imprecision survive.
        Unbatched; `vmap` it over candidates (and keys). object_id: int32 [] (multi-object
        batch). Returns bool []."""
        cfg = self.config
        if key is None:
            xy, yaw = jnp.array([0.5, 0.0]), jnp.zeros(())
            dpos, drot = jnp.zeros(3), jnp.eye(3)
        else:
            k = jax.random.split(key, 4)
            lo = jnp.array([cfg.object_x[0], cfg.object_y[0]])
            hi = jnp.array([cfg.object_x[1], cfg.object_y[1]])
            xy = jax.random.uniform(k[0], (2,), minval=lo, maxval=hi)
            yaw = jax.random.uniform(k[1], (), minval=-jnp.pi, maxval=jnp.pi)
            dpos = cfg.grasp_check_pos_noise * jax.random.normal(k[2], (3,))
            drot = axis_angle_to_mat(cfg.grasp_check_rot_noise * jax.random.normal(k[3], (3,)))
        obj_pos = jnp.concatenate([xy, jnp.array([self._row(self._rest_height, object_id) + 0.001])])
        obj_quat = _yaw_quat(yaw)
        rot = quat_to_mat(obj_quat)
        n_c, n_o = cfg.num_clutter, cfg.num_obstacles
        far = jnp.stack([jnp.full((n_c,), tt.PARK_X), 1.0 + 0.2 * jnp.arange(n_c)], -1)

        def at(g_rot):
            return self.compose(jax.random.PRNGKey(0), obj_pos, obj_quat,
                                obj_pos + rot @ grasp_pos + dpos, drot @ rot @ g_rot,
                                far, jnp.zeros((n_c,)), jnp.zeros((n_o, 2)), jnp.zeros((n_o,)),
                                jnp.zeros((n_o,), bool), object_id=object_id, observe=False)

        # The gripper (and the key-point reward) is symmetric under a half turn about the
        # approach axis: the grasp is reached if either twin is, so an object yaw that puts
        # one twin's wrist past its joint limit is not counted against the grasp.
        state = at(grasp_rot)
        twin = at(grasp_rot * jnp.array([-1.0, -1.0, 1.0]))
        use_twin = twin.info["ik_error"] < state.info["ik_error"]
        state = tree_where(use_twin, twin, state)
        reached = state.info["ik_error"] < 0.01
        out = PickEnv.terminal_phase(self, state)  # the pick close+lift, also in subclasses
        return (out.metrics["success"] > 0) & reached

    # ---------------------------------------------------------------- step
    def _grasps_world(self, obj_pos, obj_quat, oid=None):
        """Pre-grasp TCP poses in the world [G, 3], [G, 3, 3]; oid: the world's object id
        (required in the multi-object batch)."""
        if self.objects is not None and oid is None:
            raise ValueError("num_objects: pass the world's object id (self._object_id(data))")
        rot = quat_to_mat(obj_quat)
        gp = obj_pos + self._row(self._grasp_pos, oid) @ rot.T
        gr = jnp.einsum("ij,gjk->gik", rot, self._row(self._grasp_rot, oid))
        return gp, gr

    def _reward_terms(self, data, info, jac, tcp_pos, tcp_rot):
        """(reward terms, (world pos [3], rot [3, 3]) of the nearest pre-grasp: the
        `obs_grasp_target` input, handed to `_obs` so the search runs once a step)."""
        obj_pos, obj_quat = self._object_pose(data.qpos)
        gp, gr = self._grasps_world(obj_pos, obj_quat, self._object_id(data))
        d_grasp, tp, trot = _nearest_pick_grasp(tcp_pos, tcp_rot, gp, gr)
        moved = jnp.linalg.norm(obj_pos[:2] - info["obj_init_pos"][:2])
        finger = jnp.sum(jnp.abs(data.qpos[self._finger_qadr] - self._finger_open))
        cosang = jnp.clip(jnp.dot(tcp_rot[:, 2], info["prev_tcp_z"]), -1.0, 1.0)
        dir_change = jnp.arccos(cosang - 1e-7 * jnp.sign(cosang))
        wrench = tcp_wrench_from_joint_torque(jac, data.qfrc_constraint[self.kin.dof_adr])
        force = jnp.linalg.norm(wrench[:3])
        return ({"grasp_keypoint": d_grasp, "object_moved": moved, "finger_offset": finger,
                 "dir_change": dir_change, "contact_force": force}, (tp, trot))

    def _reward(self, terms):
        s = self.config.reward_scales
        dense = (s[0] * multi_scale(-1.0, terms["grasp_keypoint"])
                 * jnp.exp(-3.0 * terms["object_moved"]) * jnp.exp(-20.0 * terms["finger_offset"]))
        return (dense - s[3] * terms["dir_change"]
                - s[4] * (jnp.maximum(terms["contact_force"], 1.0) - 1.0))

    def _obs(self, data, info, terms, last, tcp=None, nearest=None):
        """`tcp`: this data's `_tcp` result when the caller already has it (saves an FK);
        `nearest`: the nearest pre-grasp `_reward_terms` found for it (saves the search)."""
        p, r, _, vel = self._tcp(data) if tcp is None else tcp
        obj_pos, obj_quat = self._object_pose(data.qpos)
        kp_w = obj_pos + self._row(self._keypoints, self._object_id(data)) @ quat_to_mat(obj_quat).T
        parts = [p, mat_to_quat(r), vel, obj_pos, obj_quat, kp_w.reshape(-1),
                 info["obj_init_pos"][:2], data.qpos[self._finger_qadr]]
        if self.config.num_clutter:
            cl = jnp.stack([data.qpos[int(a):int(a) + 2] for a in self._clutter_qadr]) - obj_pos[:2]
            parts.append(cl.reshape(-1))
        if self.config.num_obstacles:
            parts.append(info["obstacles"].reshape(-1))
        parts += [jnp.stack([terms[k] for k in REWARD_TERMS]), jnp.reshape(last, (1,))]
        if self.config.obs_grasp_target:
            if nearest is None:
                gp, gr = self._grasps_world(obj_pos, obj_quat, self._object_id(data))
                nearest = _nearest_pick_grasp(p, r, gp, gr)[1:]
            tp, trot = nearest
            parts.append(grasp_target_obs(p, r, tp, trot))
        if self.config.obs_arm_joints:
            parts.append(arm_joints_obs(data.qpos[self.kin.qpos_adr], self.kin.lower, self.kin.upper))
        return jnp.concatenate([jnp.ravel(x) for x in parts]).astype(jnp.float32)

    def policy_step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        data = state.data
        p, r, _, _ = self._tcp(data)
        tp, tr = delta_pose_target(p, r, action, cfg.pos_action_scale, cfg.rot_action_scale)
        data = self._physics(data, tp, tr, self._finger_open)
        tcp = self._tcp(data)
        p, r, jac, _ = tcp
        terms, nearest = self._reward_terms(data, state.info, jac, p, r)
        reward = self._reward(terms)
        t = state.info["t"] + 1
        last = t >= cfg.episode_length
        info = {**state.info, "t": t, "prev_tcp_z": r[:, 2], "terminal_pending": last}
        metrics = {**{f"reward/{k}": v for k, v in terms.items()},
                   "success": jnp.zeros(()), "lift": jnp.zeros(())}
        obs = self._obs(data, info, terms, last.astype(jnp.float32), tcp, nearest)
        # A diverged world (rare deep-penetration blow-ups) ends now and is reset; its numbers
        # are zeroed so they cannot poison batch statistics.
        diverged = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
                     & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward))
        obs = jnp.where(jnp.isfinite(obs), obs, 0.0)
        reward = jnp.where(diverged, 0.0, reward)
        metrics = {k: jnp.where(diverged | ~jnp.isfinite(v), 0.0, v) for k, v in metrics.items()}
        metrics["diverged"] = diverged.astype(jnp.float32)
        info = {**info, "terminal_pending": last & ~diverged}
        done = (last | diverged).astype(jnp.float32)
        return state.replace(data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    def expert_action(self, state: State, standoff: float = 0.04) -> jax.Array:
        """A scripted reaching policy (unbatched): delta-pose action [6] toward the pre-grasp
        nearest in gripper key-point distance, first to a stand-off `standoff` m back along
        its approach axis, then in. It uses privileged state; it is the sanity baseline for
        the reward and the grasp set, and a scripted teacher for imitation tests."""
        cfg = self.config
        p, r, _, _ = self._tcp(state.data)
        obj_pos, obj_quat = self._object_pose(state.data.qpos)
        gp, gr = self._grasps_world(obj_pos, obj_quat, self._object_id(state.data))
        kp = jnp.asarray(_GRIPPER_KEYPOINTS)
        ee = p + kp @ r.T
        gk = gp[:, None, :] + jnp.einsum("gij,kj->gki", gr, kp)
        i = jnp.argmin(jnp.mean(jnp.linalg.norm(gk - ee[None], axis=-1), axis=-1))
        g_pos, g_rot = gp[i], gr[i]
        # The parallel gripper is symmetric under a half turn about its approach axis (so are
        # the key-points): aim at whichever of the two equivalent rotations is nearer, else a
        # target up to pi away in yaw stalls the wrist at its joint limit.
        g_flip = g_rot * jnp.array([-1.0, -1.0, 1.0])
        flip = jnp.linalg.norm(orientation_error(g_flip, r)) < jnp.linalg.norm(orientation_error(g_rot, r))
        g_rot = jnp.where(flip, g_flip, g_rot)
        approach = g_rot[:, 2]
        rel = p - g_pos
        along = jnp.dot(rel, approach)
        lateral = jnp.linalg.norm(rel - along * approach)
        rot_err = orientation_error(g_rot, r)
        aligned = (lateral < 0.01) & (jnp.linalg.norm(rot_err) < 0.1)
        target = jnp.where(aligned, g_pos, g_pos - standoff * approach)
        dp = jnp.clip((target - p) / cfg.pos_action_scale, -1.0, 1.0)
        dr = jnp.clip(rot_err / cfg.rot_action_scale, -1.0, 1.0)
        return jnp.concatenate([dp, dr])

    def terminal_phase(self, state: State) -> State:
        """Scripted close (hold pose) then lift; adds the success bonus."""
        cfg = self.config
        data = state.data
        p0, r0, _, _ = self._tcp(data)

        n_close = cfg.close_steps

        def scripted(d, i):
            # Close while holding the pose, then lift linearly; one scan = one mjx.step trace.
            frac = jnp.clip((i - n_close + 1.0) / cfg.lift_steps, 0.0, 1.0)
            tp = p0 + jnp.array([0.0, 0.0, cfg.lift_height]) * frac
            finger = finger_close_command(i, cfg.close_ramp_steps, self._finger_open)
            return self._physics(d, tp, r0, finger), None

        steps = jnp.arange(n_close + cfg.lift_steps, dtype=jnp.float32)
        data, _ = jax.lax.scan(scripted, data, steps)
        obj_pos, _ = self._object_pose(data.qpos)
        lift_h = obj_pos[2] - state.info["obj_init_pos"][2]
        gap = jnp.sum(data.qpos[self._finger_qadr])
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        success = (lift_h > cfg.success_height) & (gap > 0.002) & finite
        success = success.astype(jnp.float32)
        reward = state.reward + cfg.success_bonus * success
        metrics = {**state.metrics, "success": success, "lift": jnp.where(finite, lift_h, 0.0),
                   "diverged": jnp.maximum(state.metrics["diverged"], 1.0 - finite.astype(jnp.float32))}
        info = {**state.info, "terminal_pending": jnp.zeros((), bool)}
        return state.replace(data=data, reward=reward, metrics=metrics, info=info)


def _pad_grasps(pos: np.ndarray, rot: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    if len(pos) == 0:
        raise ValueError("grasps: no valid pre-grasp pose for the target object")
    idx = np.arange(n) % len(pos) if len(pos) < n else np.linspace(0, len(pos) - 1, n).astype(int)
    return pos[idx], rot[idx]




def _home_q(kin: PandaKinematics) -> np.ndarray:
    """Joint posture whose TCP matches menagerie's home (0.554, 0, 0.525), pointing down."""
    target_p = jnp.array([0.5545, 0.0, 0.5245])
    target_r = jnp.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    q, _ = jax.jit(kin.ik, static_argnames=("iters",))(
        jnp.asarray(kin.clip(MENAGERIE_HOME), jnp.float32), target_p, target_r, iters=100)
    return np.asarray(q)


def _default_asset(cfg: PickConfig):
    from envs_mjx.assets import objects

    if cfg.object_mesh:
        return objects.load_mesh_folder(cfg.object_mesh)[0]
    ocfg = objects.ObjectConfig(size_range=(cfg.object_size, cfg.object_size))
    return objects.make_object(cfg.object_family, cfg.object_seed, cfg=ocfg)


register("pick", PickEnv, PickConfig)
