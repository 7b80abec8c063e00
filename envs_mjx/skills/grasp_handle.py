"""ManipGen `grasp_handle`: grasp the handle of a door or drawer from a local start pose.

Also home of `ArticulatedSkillEnv`, the scene and physics shared with `open`/`close`
(`envs_mjx.skills.articulate`). Thesis ch.6 + appendix and ManipGen code facts
(THESIS_NOTES.md, `franka_grasp_handle.py`):
  * scene: Panda at the origin, a cuboid door (vertical hinge) or drawer (slide) with a
    procedural handle (`envs_mjx.assets.articulated`) at distance U(0.65, 0.75) and bearing
    U(-pi/2, pi/2) facing the robot, joint at U(0, 0.9) of its range; per-world size,
    hinge side, damping and friction via `randomization_fn` (thesis table).
  * start: ManipGen's sampler - TCP uniform in the vertical half-ball of radius 0.08 m in
    front of a random handle point (+2 cm out of the face), pointing at it, +-15 deg rotation
    noise, fingers open (`init_sampling='shell'`: on the 0.08-0.13 m half-sphere shell
    around the grip centre instead).
  * action: delta pose * (0.05 m, 0.05 rad) into the task-space impedance controller, 1/60 s,
    2 substeps, 120 steps with the gripper open; then the scripted phase closes the gripper
    (40 steps) and pulls 3 cm along the handle's outward axis (40 steps).
  * reward: ms(-1, key-point distance to the nearest pre-grasp) * exp(0.5 min(-g_x - 0.8, 0))
    - 40 |dz_ee| - 100 |dq| / range (per step), +15 on success; g = gripper approach axis in
    the handle frame; success = finger opening > 5 mm after the pull (the handle is held).
Observation (float32 [73], world = robot-base frame): TCP pos (3), quat (4), linear+angular
velocity (6), handle pos (3), quat (4), joint position (1), 16 handle key-points (48), raw
terms |dq|/range, key-point distance, |dz_ee| (3), last-step flag (1) - ManipGen's layout.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.assets._grasps import grasp_check_line, kept_grasps
from envs_mjx.assets._parallel import seeded_thread_map
from envs_mjx.assets.articulated import (
    ArticulatedConfig,
    HandleLayout,
    add_articulated,
    add_articulated_set,
    articulated_ids,
    make_handle,
    make_handle_set,
    make_randomization_fn,
    sample_handle_grasps,
    sample_placement,
)
from envs_mjx.core.backend import (
    WARP_GRAPH_MODES,
    DataMaker,
    follow_mocap,
    mocap_parents,
    put_model,
)
from envs_mjx.core.cache import cache_root, model_fingerprint, save_npy
from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.core.env import Env, State
from envs_mjx.registry import register
from envs_mjx.robots.panda.controller import (
    ImpedanceGains,
    delta_pose_target,
    finger_close_command,
    impedance_torque,
)
from envs_mjx.robots.panda.kinematics import PandaKinematics, mat_to_quat
from envs_mjx.robots.panda.model import FINGER_MAX
from envs_mjx.skills import _tabletop as tt
from envs_mjx.skills.pick import (
    _SCREEN_IK_ITERS,
    _home_q,
    _look_at,
    _pad_grasps,
    arm_joints_obs,
    first_reached,
    grasp_target_obs,
    init_ik_tolerance_field,
    init_ik_tries_field,
    multi_scale,
)

REWARD_TERMS = ("grasp_keypoint", "gripper_direction", "ee_height_change", "joint_change")

#: ManipGen's 5-dof gripper key-points (TCP frame, m): the centre and +-0.5 along the closing
#: axis, so rotation about that axis is free (`gripper_keypoint_dof: 5`, scale 0.5).
_GRIPPER_KEYPOINTS = np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, -0.5, 0.0]], np.float32)
#: 6-dof: the same plus 0.5 along the approach axis, so a turn about the closing axis (a
#: different approach) counts too (`keypoint_dof: 6`). Both sets map onto themselves under the
#: gripper's half turn about its approach axis (the twin scoring relies on it).
_GRIPPER_KEYPOINTS_6DOF = np.concatenate([_GRIPPER_KEYPOINTS, [[0.0, 0.0, 0.5]]]).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class ArticulatedSkillConfig:
    """Fields shared by grasp_handle, open and close (units: m, rad, s)."""

    impl: str = field(
        "jax",
        doc="physics backend: MJX 'jax' (CPU/GPU) or MuJoCo Warp 'warp' (GPU)",
        choices=("jax", "warp"),
    )
    robot_source: str = field(
        "auto",
        doc="Franka model source: auto|menagerie|gymnasium_robotics",
        choices=("auto", "menagerie", "gymnasium_robotics"),
    )
    asset: ArticulatedConfig = field(
        doc="door/drawer randomisation (thesis table)", default_factory=ArticulatedConfig
    )
    handle_family: str = field(
        "bar", doc="procedural handle family: bar|u_pull|d_pull|t_bar|knob|edge"
    )
    handle_seed: int = field(0, doc="seed of the procedural handle", low=0)
    num_handles: int = field(
        0,
        doc="multi-handle batch: >0 gives every world its own handle, drawn per reset from this "
        "many procedural ones (typed per-world geometry slots, "
        "envs_mjx.assets.articulated.handle_set); 0 = the one handle_family/handle_seed handle",
        low=0,
    )
    handle_set_seed: int = field(0, doc="seed of the handle set (num_handles > 0)", low=0)
    handle_families: tuple[str, ...] = field(
        (), doc="families of the handle set, used in turn (num_handles > 0; empty = all)"
    )
    handle_orientation: str = field(
        "auto",
        doc="handle long axis: auto (doors vertical, drawers horizontal)|vertical|horizontal",
        choices=("auto", "vertical", "horizontal"),
    )
    num_grasps: int = field(64, doc="pre-grasp poses kept for the key-point reward", low=1)
    grasp_candidates: int = field(
        128, doc="antipodal handle grasp candidates sampled on the host", low=1
    )
    grasp_check: bool = field(
        True, doc="keep only candidates whose scripted close+pull holds the handle"
    )
    grasp_keep: tuple[int, ...] = field(
        (),
        doc="candidate indices to keep instead of running the check (one object/handle): a trained run's set "
        "(`genjax train` records it; exports carry it), so a rebuild on another backend sees "
        "the trained pre-grasps (the check on a CPU kept 1137 of 2500 where a GPU kept 1143, "
        "and num_grasps spreads over the kept list: many of the 128 then differ)",
    )
    episode_length: int = field(120, doc="policy steps per episode", low=1)
    ctrl_dt: float = field(1.0 / 60.0, doc="control period (s)", low=1e-4)
    n_substeps: int = field(2, doc="physics substeps per control step", low=1)
    solver_iterations: int = field(5, doc="MuJoCo constraint-solver iterations", low=1)
    ls_iterations: int = field(8, doc="MuJoCo line-search iterations", low=1)
    max_contact_points: int = field(
        32, doc="MJX: most-penetrating contacts kept per condim group (-1 = all)", low=-1
    )
    max_geom_pairs: int = field(
        8, doc="MJX: nearest geom pairs tested per collision-function group (-1 = all)", low=-1
    )
    pos_action_scale: float = field(0.05, doc="metres per unit action (translation)", low=0.0)
    rot_action_scale: float = field(0.05, doc="radians per unit action (rotation)", low=0.0)
    kp: tuple[float, ...] = field(
        (300.0, 300.0, 300.0, 50.0, 50.0, 50.0), doc="task-space stiffness [6]", low=0.0
    )
    kd: tuple[float, ...] = field(
        (34.0, 34.0, 34.0, 1.4, 1.4, 1.4), doc="task-space damping [6]", low=0.0
    )
    close_steps: int = field(40, doc="scripted gripper-closing steps", low=0)
    close_ramp_steps: int = field(
        10,
        doc="the scripted close ramps the finger command from open to 0 over this many steps "
        "(0 = step command; a step slams the pads into wide objects and squeezes them out)",
        low=0,
    )
    grasp_success_gap: float = field(
        0.005, doc="finger opening (sum of both, m) that means the handle is held", low=0.0
    )
    direction_temp: float = field(0.5, doc="temperature of the gripper-direction factor", low=0.0)
    direction_threshold: float = field(0.8, doc="-g_x above this earns the full direction factor")
    randomize_asset: bool = field(
        True, doc="per-world door/drawer size, hinge side, damping, friction (randomization_fn)"
    )
    naconmax: int = field(
        0, doc="warp only: contact buffer over all worlds (0 = 48 per world x 8192)", low=0
    )
    njmax: int = field(0, doc="warp only: constraint rows per world (0 = auto)", low=0)
    warp_graph_mode: str = field(
        "auto",
        doc="warp only: CUDA-graph capture of MuJoCo Warp calls: auto (MJX default: warp on GPU)"
        "|warp|warp_staged|none (envs_mjx.core.backend)",
        choices=WARP_GRAPH_MODES,
    )

    def __post_init__(self):
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 6:
                raise ConfigError(f"{name}: expected 6 values, got {getattr(self, name)!r}")
        from envs_mjx.assets.articulated import HANDLE_FAMILIES

        if self.handle_family not in HANDLE_FAMILIES:
            raise ConfigError(
                f"handle_family: must be one of {list(HANDLE_FAMILIES)}, got {self.handle_family!r}"
            )
        bad = [f for f in self.handle_families if f not in HANDLE_FAMILIES]
        if bad:
            raise ConfigError(
                f"handle_families: unknown {bad}, choose from {list(HANDLE_FAMILIES)}"
            )
        if self.grasp_keep and self.num_handles:
            raise ConfigError("grasp_keep: one handle only (num_handles > 0 checks its own)")


@dataclasses.dataclass(frozen=True)
class GraspHandleConfig(ArticulatedSkillConfig):
    """The grasp_handle skill."""

    init_sampling: str = field(
        "ball",
        doc="start TCP position: 'ball' (ManipGen's sampler: uniform in the half-ball of "
        "init_radius around a random handle key-point, init_face_offset out of the face, aimed "
        "at that point, init_rot_noise) or 'shell' (on the half-sphere of radius init_radius + "
        "U(0, init_tolerance) around the grip centre, aimed at it)",
        choices=("ball", "shell"),
    )
    init_radius: float = field(0.08, doc="start half-sphere radius around the handle (m)", low=0.0)
    init_tolerance: float = field(
        0.05, doc="'shell': extra radial tolerance of the start pose (m)", low=0.0
    )
    init_face_offset: float = field(
        0.02, doc="'ball': start offset out of the face (handle +x, m)", low=0.0
    )
    init_rot_noise: float = field(
        0.2618,
        doc="'ball': start rotation noise, angle ~ U(-this, this) about a random axis (rad)",
        low=0.0,
    )
    init_min_elevation: float = field(
        0.6, doc="lowest start elevation above the face plane (rad)", low=0.0, high=1.5708
    )
    init_joint_ratio: float = field(
        0.9, doc="initial joint position ~ U(0, this) x range", low=0.0, high=1.0
    )
    init_ik_tries: int = init_ik_tries_field(16)
    init_ik_tolerance: float = init_ik_tolerance_field()
    reach_grasps: bool = field(
        True,
        doc="the key-point reward scores only the pre-grasps (and half-turn twins) the arm "
        "reaches from its start (IK error < init_ik_tolerance at the handle's start pose); "
        "all where none is",
    )
    keypoint_dof: int = field(
        5,
        doc="gripper key-points of the reward's pre-grasp distance: 5 (ManipGen's: the centre "
        "and +-0.5 m along the closing axis, a turn about that axis free) or 6 (plus 0.5 m "
        "along the approach axis)",
        choices=(5, 6),
    )
    obs_grasp_target: bool = field(
        True,
        doc="append the reward's nearest scored pre-grasp to the observation: its position (m), "
        "closing and approach axes in the TCP frame (a privileged teacher input; with "
        "obs_arm_joints PPO door + bar 92.5 vs 67.4 % held-out, 2026-12-24)",
    )
    obs_arm_joints: bool = field(
        True, doc="append the arm's 7 joint positions, scaled to [-1, 1] over their limits"
    )
    pull_steps: int = field(40, doc="scripted pulling steps after closing", low=1)
    pull_distance: float = field(
        0.03, doc="scripted pull along the handle's outward axis (m)", low=0.0
    )
    grasp_temp: float = field(-1.0, doc="temperature of the multi-scale key-point kernel", high=0.0)
    reward_scales: tuple[float, ...] = field(
        (1.0, 40.0, 100.0),
        doc="scales of (key-point*direction product, ee height change, joint change)",
    )
    success_bonus: float = field(15.0, doc="reward added on success", low=0.0)

    def __post_init__(self):
        super().__post_init__()
        if len(self.reward_scales) != 3:
            raise ConfigError(f"reward_scales: expected 3 values, got {self.reward_scales!r}")


def _reward_grasp_keypoint(
    tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w, reach=None, keypoints=_GRIPPER_KEYPOINTS
) -> jax.Array:
    """Mean key-point distance (m; 5-dof by default) from the gripper to the nearest pre-grasp.

    The parallel gripper is symmetric under a half turn about its approach axis, which swaps
    its +-0.5 key-points: both the gripper and its twin are scored (as if the pre-grasp set held
    every grasp's twin, as an antipodal sampler drawing both finger orders would), so a
    pre-grasp whose drawn finger order needs the wrist past its joint limit has its reachable
    twin. reach: optional bool [G, 2], which pre-grasps (column 0) and twins (column 1) count
    (grasp_handle's `reach_grasps`); all of them where none does. keypoints: the gripper's
    (TCP frame, [K, 3]; `_GRIPPER_KEYPOINTS_6DOF` for grasp_handle's `keypoint_dof` 6)."""
    return _nearest_grasp(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w, reach, keypoints)[0]


def _nearest_grasp(
    tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w, reach=None, keypoints=_GRIPPER_KEYPOINTS
):
    """(distance (m), position [3], rotation [3, 3]) of the pre-grasp nearest the gripper by
    `_reward_grasp_keypoint`'s metric. Where the gripper's half-turn twin is the nearer, the
    pose returned is the grasp's own twin (its x and y axes negated: the gripper's key-point
    set maps onto itself under the half turn, so the distance is the same)."""
    kp = jnp.asarray(keypoints)
    ee = tcp_pos + kp @ tcp_rot.T
    ee_twin = tcp_pos + kp @ (tcp_rot * jnp.array([-1.0, -1.0, 1.0])).T
    gk = grasp_pos_w[:, None, :] + jnp.einsum("gij,kj->gki", grasp_rot_w, kp)
    d = jnp.mean(jnp.linalg.norm(gk - ee[None], axis=-1), axis=-1)
    d_twin = jnp.mean(jnp.linalg.norm(gk - ee_twin[None], axis=-1), axis=-1)
    d2 = jnp.stack([d, d_twin], axis=-1)  # [G, 2]
    if reach is not None:
        d2 = jnp.where(reach | ~jnp.any(reach), d2, jnp.inf)
    i = jnp.argmin(d2)
    g, twin = i // 2, i % 2
    rot = grasp_rot_w[g] * jnp.where(twin == 1, jnp.array([-1.0, -1.0, 1.0]), 1.0)
    return jnp.min(d2), grasp_pos_w[g], rot


def _direction_factor(neg_gx, temp, threshold) -> jax.Array:
    """exp(temp * min(-g_x - threshold, 0)): 1 once the gripper points into the face."""
    return jnp.exp(temp * jnp.minimum(neg_gx - threshold, 0.0))


def _axis_angle_mat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotation matrix of `angle` (rad) about the unit `axis` [3] (Rodrigues)."""
    k = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


def start_offset(cfg, grip_centre, keypoints, key):
    """Start TCP offset from the grip centre, aim point (both handle frame, m; +x out of the
    face) and world rotation noise [3, 3] of the grasp_handle start distribution.

    'ball' is ManipGen's sampler (`FrankaGraspHandlePoseSampler`, rotation mode 2): a random
    point p of the handle, TCP at p + u * r + init_face_offset * x with u on the half-sphere
    facing out (elevation >= init_min_elevation) and r = init_radius * U^(1/3) (uniform in the
    half-ball), aimed at p, then rotated by U(-init_rot_noise, init_rot_noise) about a random
    axis. 'shell': the grip centre + u * (init_radius + U(0, init_tolerance)), aimed at it."""
    k_el, k_az, k_rad, k_kp, k_axis, k_angle = jax.random.split(key, 6)
    el = jax.random.uniform(k_el, (), minval=cfg.init_min_elevation, maxval=jnp.pi / 2)
    az = jax.random.uniform(k_az, (), minval=-jnp.pi, maxval=jnp.pi)
    u = jnp.stack([jnp.sin(el), jnp.cos(el) * jnp.cos(az), jnp.cos(el) * jnp.sin(az)])
    if cfg.init_sampling == "shell":
        rad = cfg.init_radius + jax.random.uniform(k_rad, (), maxval=cfg.init_tolerance)
        return u * rad, grip_centre, None
    rad = cfg.init_radius * jax.random.uniform(k_rad, ()) ** (1.0 / 3.0)
    point = keypoints[jax.random.randint(k_kp, (), 0, keypoints.shape[0])]
    pos = point + u * rad + jnp.array([cfg.init_face_offset, 0.0, 0.0])
    axis = jax.random.normal(k_axis, (3,))
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-9)
    angle = jax.random.uniform(k_angle, (), minval=-cfg.init_rot_noise, maxval=cfg.init_rot_noise)
    return pos - grip_centre, point, _axis_angle_mat(axis, angle)


def _chunked(fn, args, chunk: int = 1024):
    """`fn(*args)` (a jitted vmap) over chunks of the leading axis as numpy, the last chunk
    padded to the chunk size so one program serves all."""
    n = len(args[0])
    chunk = min(chunk, n)
    outs = []
    for s in range(0, n, chunk):
        idx = np.minimum(np.arange(s, s + chunk), n - 1)
        r = fn(*(jnp.asarray(a[idx]) for a in args))
        m = min(chunk, n - s)
        outs.append(jax.tree.map(lambda x, m=m: np.asarray(x)[:m], r))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)


def _hash_file(tag: str, parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(
            np.ascontiguousarray(p).tobytes() if isinstance(p, np.ndarray) else repr(p).encode()
        )
    return os.path.join(cache_root(), tag, h.hexdigest()[:32])


def _sample_set_grasps(handle_set, n: int, seed: int):
    """Antipodal pre-grasps (up to `n`) of every handle of the set: list of `Grasps`."""
    return seeded_thread_map(lambda h, rng: sample_handle_grasps(h, n, rng), handle_set.assets, seed)


def _part_signature(handle) -> list:
    return [
        (
            p.type,
            np.round(p.size, 6).tolist(),
            np.round(p.pos, 6).tolist(),
            np.round(p.quat, 6).tolist(),
        )
        for p in handle.parts
    ]


class ArticulatedSkillEnv(Env):
    """Scene, physics and handle geometry shared by the articulated skills (one world).

    With `num_handles > 0` the handle body holds typed geometry slots and every world's
    handle id lives in `data.userdata[0]` (`_handle_id`); `_world_model` swaps that
    handle's rows into the model for every kinematics/physics call, and the per-handle
    tables (`_keypoints` [N, 16, 3], `_grip_centre` [N, 3], `_grasp_pos` [N, G, 3],
    `_grasp_rot` [N, G, 3, 3]) are indexed with it (`_row`). See
    `envs_mjx.assets.articulated.handle_set` for the mechanism and its memory per handle.
    """

    def __init__(self, config: ArticulatedSkillConfig, handle=None, grasps=None):
        self.config = cfg = validate(config)
        acfg = cfg.asset
        vertical = (
            (acfg.kind == "door")
            if cfg.handle_orientation == "auto"
            else cfg.handle_orientation == "vertical"
        )
        self.handle_set = None  # multi-handle batch: an articulated.HandleSet
        if cfg.num_handles:
            self.handle_set = make_handle_set(
                cfg.num_handles, cfg.handle_set_seed, vertical, cfg.handle_families
            )
            handle = self.handle_set.assets[0]
            if grasps is None:
                grasps = _sample_set_grasps(
                    self.handle_set, cfg.grasp_candidates, cfg.handle_set_seed
                )
        self.handle = handle or make_handle(cfg.handle_family, cfg.handle_seed, vertical=vertical)
        if grasps is None:
            grasps = sample_handle_grasps(
                self.handle, cfg.grasp_candidates, np.random.default_rng(cfg.handle_seed)
            )
        if self.handle_set is None and len(grasps) == 0:
            raise ValueError(f"handle_family: no antipodal grasp found on {self.handle.name!r}")

        def add_target(spec):
            if self.handle_set is None:
                add_articulated(spec, self.handle, acfg, contype=tt.OBJECT, conaffinity=0)
            else:
                add_articulated_set(spec, self.handle_set, acfg, contype=tt.OBJECT, conaffinity=0)

        self.mj_model, self.scene = tt.build_tabletop(
            add_target,
            num_clutter=0,
            clutter_radius=0.02,
            clutter_half_length=0.04,
            num_obstacles=0,
            obstacle_half_size=(0.2, 0.01, 0.15),
            timestep=cfg.ctrl_dt / cfg.n_substeps,
            solver_iterations=cfg.solver_iterations,
            ls_iterations=cfg.ls_iterations,
            robot_source=cfg.robot_source,
            max_contact_points=cfg.max_contact_points,
            max_geom_pairs=cfg.max_geom_pairs,
        )
        m = self.mj_model
        self.ids = articulated_ids(m)
        self._mocap_parents = mocap_parents(m)  # the asset's root (follow_mocap)
        self.kin = PandaKinematics.from_model(m)
        self.gains = ImpedanceGains(kp=tuple(cfg.kp), kd=tuple(cfg.kd))
        self._finger_qadr = np.array(
            [m.jnt_qposadr[m.joint(n).id] for n in ("finger_joint1", "finger_joint2")]
        )
        self._keypoints = jnp.asarray(np.asarray(self.handle.keypoints, np.float32))
        self._grip_centre = jnp.asarray(self.handle.grip_centre, jnp.float32)
        self.q_home = jnp.asarray(_home_q(self.kin), jnp.float32)
        self.mjx_model = put_model(m, cfg.impl, cfg.warp_graph_mode)
        self._make_data = DataMaker(m, cfg.impl, cfg.naconmax, cfg.njmax)
        if self.handle_set is not None:
            self._init_multi(grasps)
            return
        # candidate indices kept (`grasp_keep`; None: no check ran)
        grasps, self.grasp_keep = kept_grasps(
            type(self).__name__, repr(self.handle.name), grasps, cfg.grasp_keep,
            self._cached_grasp_check if cfg.grasp_check else None,
        )  # fmt: skip
        if self.grasp_keep is not None:
            if len(grasps) == 0:
                raise ValueError(
                    f"handle_family: no pre-grasp of {self.handle.name!r} survived the "
                    "scripted grasp check (try another handle_seed)"
                )
        self.grasps = grasps
        g_pos, g_rot = _pad_grasps(np.asarray(grasps.pos), np.asarray(grasps.rot), cfg.num_grasps)
        self._grasp_pos = jnp.asarray(g_pos, jnp.float32)
        self._grasp_rot = jnp.asarray(g_rot, jnp.float32)

    def _init_multi(self, grasps) -> None:
        """Per-handle tables (leading dim num_handles) replacing the single-handle constants."""
        cfg, hs = self.config, self.handle_set
        self._hlayout = HandleLayout.from_model(self.mj_model, hs.slots)
        self._htable = hs.table()
        self._keypoints = self._htable.keypoints
        self._grip_centre = self._htable.grip_centre
        if cfg.grasp_check:
            hid = np.concatenate([np.full(len(g), i) for i, g in enumerate(grasps)]).astype(
                np.int32
            )
            pos = np.concatenate([np.asarray(g.pos).reshape(-1, 3) for g in grasps])
            rot = np.concatenate([np.asarray(g.rot).reshape(-1, 3, 3) for g in grasps])
            ok = self._cached_grasp_check(pos, rot, hid)
            grasps = [g.take(ok[hid == i]) for i, g in enumerate(grasps)]
            print(grasp_check_line(type(self).__name__, f"{len(grasps)} handles", ok, grasps), flush=True)
        self.grasps = grasps
        self.has_grasps = np.array([len(g) > 0 for g in grasps])
        if not self.has_grasps.any():
            raise ValueError("num_handles: no handle of the set kept a pre-grasp")
        g_n = cfg.num_grasps
        pos, rot = [], []
        for g in grasps:
            if len(g):
                p, r = _pad_grasps(np.asarray(g.pos), np.asarray(g.rot), g_n)
            else:  # never drawn by reset (has_grasps); a far-away dummy
                p, r = np.full((g_n, 3), 10.0), np.tile(np.eye(3), (g_n, 1, 1))
            pos.append(p)
            rot.append(r)
        self._grasp_pos = jnp.asarray(np.stack(pos), jnp.float32)
        self._grasp_rot = jnp.asarray(np.stack(rot), jnp.float32)

    def handle_probs(self, usable: np.ndarray | None = None) -> np.ndarray:
        """float [num_handles]: reset's handle distribution, uniform over usable handles."""
        u = self.has_grasps if usable is None else usable
        return u / u.sum()

    # ---------------------------------------------------------------- public bits
    def randomization_fn(self):
        """Per-world `(mjx_model, keys) -> (batched model, in_axes)` (door/drawer size,
        hinge side, damping, friction, range); None when `randomize_asset` is off."""
        if not self.config.randomize_asset:
            return None
        return make_randomization_fn(self.mj_model, self.config.asset)

    @property
    def action_size(self) -> int:
        return 6

    @property
    def episode_length(self) -> int:
        return self.config.episode_length

    # ---------------------------------------------------------------- helpers
    def _handle_id(self, data):
        """int32 [] handle id of this world (multi-handle batch) or None."""
        return None if self.handle_set is None else data.userdata[0].astype(jnp.int32)

    def _world_model(self, data):
        """This world's mjx.Model: its handle's slot rows swapped in (multi-handle), the asset
        root at `data`'s mocap pose (`follow_mocap`: MJX-jax would leave the panel behind)."""
        hid = self._handle_id(data)
        m = (
            self.mjx_model
            if hid is None
            else self._htable.apply(self.mjx_model, hid, self._hlayout)
        )
        return follow_mocap(m, data, *self._mocap_parents)

    @staticmethod
    def _row(x, hid):
        return x if hid is None else x[hid]

    def _tcp(self, data):
        q = data.qpos[self.kin.qpos_adr]
        qd = data.qvel[self.kin.dof_adr]
        p, r, jac = self.kin.jacobian(q)
        return p, r, jac, jac @ qd

    def _physics(self, data, target_pos, target_rot, finger_target):
        """One control step: n_substeps of impedance torque + mjx.step."""
        kin = self.kin

        def sub(d, _):
            q, qd = d.qpos[kin.qpos_adr], d.qvel[kin.dof_adr]
            tau = impedance_torque(
                kin,
                q,
                qd,
                d.qfrc_bias[kin.dof_adr],
                target_pos,
                target_rot,
                self.q_home,
                self.gains,
            )
            ctrl = jnp.concatenate([tau, jnp.reshape(finger_target, (1,))])
            return mjx.step(self._world_model(d), d.replace(ctrl=ctrl)), None

        data, _ = jax.lax.scan(sub, data, (), self.config.n_substeps)
        return data

    def _joint(self, data) -> jax.Array:
        return data.qpos[self.ids.qadr]

    def _joint_range(self) -> jax.Array:
        """[2] of this world's model (traced under a randomised VmapWrapper)."""
        return self.mjx_model.jnt_range[self.ids.joint]

    def _handle_pose(self, data):
        b = self.ids.handle_body
        return data.xpos[b], data.xmat[b].reshape(3, 3)

    def _grasps_world(self, h_pos, h_rot, hid=None):
        """Pre-grasp TCP poses in the world [G, 3], [G, 3, 3]; hid: the world's handle id
        (required in the multi-handle batch)."""
        if self.handle_set is not None and hid is None:
            raise ValueError("num_handles: pass the world's handle id (self._handle_id(data))")
        gp, gr = self._row(self._grasp_pos, hid), self._row(self._grasp_rot, hid)
        return h_pos + gp @ h_rot.T, jnp.einsum("ij,gjk->gik", h_rot, gr)

    def _finger_gap(self, data) -> jax.Array:
        return jnp.sum(data.qpos[self._finger_qadr])

    def _placed(self, root_pos, root_quat, q0, handle_id=None):
        """Data with the asset placed (mocap root pose, joint q0) after kinematics, and the
        handle's world pose: what start poses are expressed against. handle_id: int32 []
        (required in the multi-handle batch, stored in `userdata[0]`)."""
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32).at[self.ids.qadr].set(q0)
        qpos = qpos.at[self.kin.qpos_adr].set(self.q_home)
        data = self._make_data()
        data = data.replace(
            qpos=qpos,
            qvel=jnp.zeros_like(data.qvel),
            ctrl=jnp.zeros_like(data.ctrl),
            mocap_pos=data.mocap_pos.at[self.ids.mocap].set(root_pos),
            mocap_quat=data.mocap_quat.at[self.ids.mocap].set(root_quat),
        )
        if self.handle_set is not None:
            if handle_id is None:
                raise ValueError("num_handles: pass the world's handle id")
            hid = jnp.asarray(handle_id, data.userdata.dtype)
            data = data.replace(userdata=data.userdata.at[0].set(hid))
        data = mjx.kinematics(self._world_model(data), data)
        return data, self._handle_pose(data)

    def _arm_at(self, data, tcp_pos, tcp_rot, fingers, q_seed=None, ik_iters: int = 60):
        """`data` with the arm at IK(tcp pose), fingers at `fingers` [2], after forward."""
        seed = self.q_home if q_seed is None else q_seed
        q_arm, ik_err = self.kin.ik(seed, tcp_pos, tcp_rot, iters=ik_iters)
        qpos = data.qpos.at[self.kin.qpos_adr].set(q_arm).at[self._finger_qadr].set(fingers)
        data = mjx.forward(self._world_model(data), data.replace(qpos=qpos))
        return data, ik_err

    def sample_start_placement(self, key):
        """(root pos, root quat) of one episode for this world's panel height."""
        half_h = self.mjx_model.geom_size[self.ids.panel_geom, 2]
        pos, quat, *_ = sample_placement(key, self.config.asset, half_h)
        return pos, quat

    # ---------------------------------------------------------------- grasp data
    def _cached_grasp_check(
        self, pos: np.ndarray, rot: np.ndarray, hid: np.ndarray | None = None
    ) -> np.ndarray:
        """`scripted_grasp_success` over candidates (handle frame; hid int32 [n]: their
        handles in the multi-handle batch), memoised on disk."""
        cfg = self.config
        if hid is None:
            handles = [self.handle.name, self.handle.family, _part_signature(self.handle)]
        else:
            hs = self.handle_set
            handles = [np.asarray(hid, np.int32), hs.slot_types]
            handles += [(h.name, h.family, _part_signature(h)) for h in hs.assets]
        path = (
            _hash_file(
                "handle_grasp_checks",
                [
                    np.frombuffer(model_fingerprint(self.mj_model), np.uint8),
                    np.asarray(pos, np.float32),
                    np.asarray(rot, np.float32),
                    *handles,
                    self.scene.source.name,
                    cfg.asset,
                    cfg.ctrl_dt,
                    cfg.n_substeps,
                    cfg.close_steps,
                    cfg.close_ramp_steps,
                    getattr(cfg, "pull_steps", 40),
                    getattr(cfg, "pull_distance", 0.03),
                    cfg.grasp_success_gap,
                    cfg.kp,
                    cfg.kd,
                    cfg.solver_iterations,
                    cfg.ls_iterations,
                    cfg.max_contact_points,
                    cfg.max_geom_pairs,
                    cfg.impl,
                    mujoco.__version__,
                    3,  # 2: ramped close; 3: the asset follows its mocap root on MJX-jax
                ],
            )
            + ".npy"
        )
        if os.path.exists(path):
            ok = np.load(path, allow_pickle=False)
            if ok.shape == (len(pos),):
                return ok
        if hid is None:
            check = jax.jit(jax.vmap(self.scripted_grasp_success))
            ok = np.asarray(
                check(jnp.asarray(pos, jnp.float32), jnp.asarray(rot, jnp.float32))
            ).astype(bool)
        else:
            check = jax.jit(jax.vmap(self.scripted_grasp_success))
            ok = _chunked(check, (pos, rot, hid)).astype(bool)
        save_npy(path, ok)
        return ok

    def _close_finger(self, i) -> jax.Array:
        """Finger command (m) at scripted-close step i (float32 []): FINGER_MAX ramped
        linearly to 0 over close_ramp_steps (pick's terminal_phase does the same)."""
        return finger_close_command(i, self.config.close_ramp_steps, FINGER_MAX)

    def _scripted_close_pull(self, data, pull_steps: int, pull_distance: float, h_rot0):
        """Close the gripper (ramped) holding the TCP pose, then pull along the handle's +x."""
        p0, r0, _, _ = self._tcp(data)
        n_close = self.config.close_steps
        out = h_rot0[:, 0]

        def scripted(d, i):
            frac = jnp.clip((i - n_close + 1.0) / pull_steps, 0.0, 1.0)
            target = p0 + out * pull_distance * frac
            return self._physics(d, target, r0, self._close_finger(i)), None

        steps = jnp.arange(n_close + pull_steps, dtype=jnp.float32)
        data, _ = jax.lax.scan(scripted, data, steps)
        return data

    def scripted_grasp_success(
        self, grasp_pos: jax.Array, grasp_rot: jax.Array, handle_id: jax.Array | None = None
    ) -> jax.Array:
        """Does closing at this pre-grasp (handle frame, [3] and [3,3]) and pulling 3 cm hold
        the handle? Nominal asset straight ahead at 0.70 m, handle 0.40 m high, closed.
        Unbatched; `vmap` it over candidates. handle_id: int32 [] (multi-handle batch).
        Returns bool []."""
        root_pos = jnp.array([0.70, 0.0, 0.40])
        root_quat = jnp.array([0.0, 0.0, 0.0, 1.0])
        data, (hp, hr) = self._placed(root_pos, root_quat, 0.0, handle_id)
        data, ik_err = self._arm_at(
            data, hp + hr @ grasp_pos, hr @ grasp_rot, jnp.full((2,), FINGER_MAX)
        )
        data = self._scripted_close_pull(
            data,
            getattr(self.config, "pull_steps", 40),
            getattr(self.config, "pull_distance", 0.03),
            hr,
        )
        finite = jnp.all(jnp.isfinite(data.qpos))
        return (self._finger_gap(data) > self.config.grasp_success_gap) & (ik_err < 0.01) & finite

    def _obs_common(self, data, tcp):
        p, r, _, vel = tcp
        hp, hr = self._handle_pose(data)
        kp = hp + self._row(self._keypoints, self._handle_id(data)) @ hr.T
        return [
            p,
            mat_to_quat(r),
            vel,
            hp,
            mat_to_quat(hr),
            jnp.reshape(self._joint(data), (1,)),
            kp.reshape(-1),
        ]

    @staticmethod
    def _guard(data, obs, reward, metrics):
        """Diverged worlds: zero their numbers, flag them (see pick)."""
        diverged = ~(
            jnp.all(jnp.isfinite(data.qpos))
            & jnp.all(jnp.isfinite(data.qvel))
            & jnp.all(jnp.isfinite(obs))
            & jnp.isfinite(reward)
        )
        obs = jnp.where(jnp.isfinite(obs), obs, 0.0)
        reward = jnp.where(diverged, 0.0, reward)
        metrics = {k: jnp.where(diverged | ~jnp.isfinite(v), 0.0, v) for k, v in metrics.items()}
        metrics["diverged"] = diverged.astype(jnp.float32)
        return obs, reward, metrics, diverged


class GraspHandleEnv(ArticulatedSkillEnv):
    """The ManipGen grasp_handle skill on one world (see module docstring)."""

    has_terminal_phase = True

    def __init__(self, config: GraspHandleConfig = GraspHandleConfig(), handle=None, grasps=None):
        super().__init__(config, handle, grasps)
        six = config.keypoint_dof == 6
        self._reward_keypoints = _GRIPPER_KEYPOINTS_6DOF if six else _GRIPPER_KEYPOINTS

    def reset(self, key: jax.Array) -> State:
        cfg = self.config
        k = jax.random.split(key, 5)
        root_pos, root_quat = self.sample_start_placement(k[1])
        lo, hi = self._joint_range()[0], self._joint_range()[1]
        q0 = lo + (hi - lo) * jax.random.uniform(k[2], (), maxval=cfg.init_joint_ratio)
        hid = None
        if self.handle_set is not None:  # own key: the single-handle stream is unchanged
            p = jnp.asarray(self.handle_probs(), jnp.float32)
            hid = jax.random.choice(jax.random.fold_in(key, 1), len(p), p=p)
        centre, kps = self._row(self._grip_centre, hid), self._row(self._keypoints, hid)
        # One placement serves both the start screening and compose's state.
        placed = self._placed(root_pos, root_quat, q0, hid)
        offset_h, aim_h, noise, roll = self._reachable_start(
            k[3], k[4], placed[1], hid, centre, kps
        )
        return self.compose(
            k[0], root_pos, root_quat, q0, offset_h, roll, aim_h, noise, hid, placed=placed
        )

    def _reachable_start(self, k_offset, k_roll, handle_pose, hid, centre, kps):
        """(offset, aim, rotation noise or None, roll) of a start TCP pose the arm can reach;
        handle_pose: (pos [3], rot [3, 3]) of the placed handle in the world (`_placed`).

        Draws `init_ik_tries` start poses of the sampler and, for each, its half-turn twin
        about the approach axis (roll + pi: the same gripper and key-points, so the roll stays
        uniform) and keeps the first whose IK error is below `init_ik_tolerance` (draw order,
        the drawn roll before its twin); where none is, the one with the lowest error; 0 tries:
        the first draw as drawn. Without this, 31 of 128 door starts missed the sampled pose
        (IK error > 0.01, the arm at a joint limit), and 14 of them left even a scripted expert
        > 5 cm from every pre-grasp after 120 steps (`benchmarks/grasp_handle_expert.py`,
        2026-12-23; `benchmarks/start_reach.py` counts the misses)."""
        cfg = self.config
        n = max(cfg.init_ik_tries, 1)
        offsets, aims, noises = jax.vmap(lambda kk: start_offset(cfg, centre, kps, kk))(
            jax.random.split(k_offset, n)
        )
        rolls = jax.random.uniform(k_roll, (n,), minval=-jnp.pi, maxval=jnp.pi)
        rolls = jnp.stack([rolls, rolls + jnp.pi], axis=1).reshape(-1)  # [2n], twins adjacent
        # [2n] candidates (noises is None for 'shell'; vmap broadcast its fixed aim point).
        cand = jax.tree.map(lambda x: jnp.repeat(x, 2, axis=0), (offsets, aims, noises))
        cand = (*cand, rolls)
        at = lambda i: jax.tree.map(lambda x: x[i], cand)
        if cfg.init_ik_tries == 0:  # the sampler alone, reached or not
            return at(0)
        hp, hr = handle_pose

        def err(offset_h, aim_h, noise, roll):
            pos, rot = self._start_target(hp, hr, hid, offset_h, roll, aim_h, noise)
            return self.kin.ik(self.q_home, pos, rot, iters=_SCREEN_IK_ITERS)[1]

        return at(first_reached(jax.vmap(err)(*cand), cfg.init_ik_tolerance))

    def _start_target(self, hp, hr, hid, offset_h, roll, aim_h=None, rot_noise=None):
        """World TCP pose (pos [3], rot [3, 3]) of a start given the handle pose (hp, hr):
        grip centre + `offset_h` (handle frame) aimed at `aim_h` with `roll`, then `rot_noise`."""
        centre = hp + hr @ self._row(self._grip_centre, hid)
        tcp_pos = centre + hr @ offset_h
        aim = centre if aim_h is None else hp + hr @ aim_h
        tcp_rot = _look_at(aim - tcp_pos, roll)
        if rot_noise is not None:
            tcp_rot = rot_noise @ tcp_rot
        return tcp_pos, tcp_rot

    def compose(
        self,
        rng,
        root_pos,
        root_quat,
        q0,
        offset_h,
        roll,
        aim_h=None,
        rot_noise=None,
        handle_id=None,
        placed=None,
    ) -> State:
        """Initial state: asset root pose (world), joint `q0`, TCP at handle grip centre +
        `offset_h` ([3], handle frame, m) pointing at `aim_h` (handle frame; default the grip
        centre) with `roll` (rad), then rotated by `rot_noise` ([3, 3], world; default none).
        handle_id: int32 [] handle of the multi-handle batch (required there, else unused).
        placed: `_placed(root_pos, root_quat, q0, handle_id)` where the caller already has it
        (reset does), else computed here."""
        if placed is None:
            placed = self._placed(root_pos, root_quat, q0, handle_id)
        data, (hp, hr) = placed
        tcp_pos, tcp_rot = self._start_target(hp, hr, handle_id, offset_h, roll, aim_h, rot_noise)
        data, ik_err = self._arm_at(data, tcp_pos, tcp_rot, jnp.full((2,), FINGER_MAX))
        tcp = self._tcp(data)
        q = self._joint(data)
        info = {
            "rng": rng,
            "t": jnp.zeros((), jnp.int32),
            "q_init": q,
            "prev_q": q,
            "prev_z": tcp[0][2],
            "terminal_pending": jnp.zeros((), bool),
            "truncation": jnp.zeros(()),
            "ik_error": ik_err,
            "grasp_reach": self._grasp_reach(data, handle_id),
        }
        terms = {k: jnp.zeros(()) for k in REWARD_TERMS}
        metrics = {
            **{f"reward/{k}": v for k, v in terms.items()},
            "success": jnp.zeros(()),
            "diverged": jnp.zeros(()),
        }
        obs = self._obs(data, info, terms, jnp.zeros(()), tcp)
        return State(
            data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=metrics, info=info
        )

    def _grasp_reach(self, data, hid):
        """bool [G, 2]: which pre-grasps (column 0) and half-turn twins (column 1) of the
        world's handle, at its start pose, the arm reaches from its start joints (IK error <
        `init_ik_tolerance` after the screening's iterations); all True with `reach_grasps`
        off. A pre-grasp past a joint limit drew the reward's nearest-grasp term (and the
        scripted expert) to where the arm cannot go: of 128 door + bar worlds, 16 left the
        expert 2-5 cm short, 10 of those at a joint limit (`benchmarks/grasp_handle_expert.py`,
        2026-12-23)."""
        hp, hr = self._handle_pose(data)
        gp, gr = self._grasps_world(hp, hr, hid)
        if not self.config.reach_grasps:
            return jnp.ones((gp.shape[0], 2), bool)
        q = data.qpos[self.kin.qpos_adr]
        rots = jnp.stack([gr, gr * jnp.array([-1.0, -1.0, 1.0])], axis=1)  # [G, 2, 3, 3]
        err = jax.vmap(
            jax.vmap(lambda p, r: self.kin.ik(q, p, r, iters=_SCREEN_IK_ITERS)[1], (None, 0)),
            (0, 0),
        )(gp, rots)
        return err < self.config.init_ik_tolerance

    def _nearest(self, data, info, tcp_pos, tcp_rot):
        """The reward's nearest scored pre-grasp: (key-point distance, world pos [3], rot [3, 3]),
        `_nearest_grasp` over this world's handle grasps (searched once per step: the reward
        term and the optional `obs_grasp_target` share it)."""
        hp, hr = self._handle_pose(data)
        gp, gr = self._grasps_world(hp, hr, self._handle_id(data))
        return _nearest_grasp(tcp_pos, tcp_rot, gp, gr, info["grasp_reach"], self._reward_keypoints)

    def _reward_terms(self, data, info, tcp_pos, tcp_rot, nearest):
        """Named reward terms; `nearest` = `self._nearest(...)` of this step."""
        _, hr = self._handle_pose(data)
        span = jnp.maximum(self._joint_range()[1] - self._joint_range()[0], 1e-6)
        return {
            "grasp_keypoint": nearest[0],
            "gripper_direction": -(hr.T @ tcp_rot[:, 2])[0],
            "ee_height_change": jnp.abs(tcp_pos[2] - info["prev_z"]),
            "joint_change": jnp.abs(self._joint(data) - info["prev_q"]) / span,
        }

    def _reward(self, terms):
        cfg = self.config
        s = cfg.reward_scales
        dense = (
            s[0]
            * multi_scale(cfg.grasp_temp, terms["grasp_keypoint"])
            * _direction_factor(
                terms["gripper_direction"], cfg.direction_temp, cfg.direction_threshold
            )
        )
        return dense - s[1] * terms["ee_height_change"] - s[2] * terms["joint_change"]

    def _obs(self, data, info, terms, last, tcp, nearest=None):
        cfg = self.config
        parts = self._obs_common(data, tcp)
        parts += [
            jnp.stack([terms["joint_change"], terms["grasp_keypoint"], terms["ee_height_change"]]),
            jnp.reshape(last, (1,)),
        ]
        if cfg.obs_grasp_target:
            p, r = tcp[0], tcp[1]
            _, tp, trot = self._nearest(data, info, p, r) if nearest is None else nearest
            parts.append(grasp_target_obs(p, r, tp, trot))
        if cfg.obs_arm_joints:
            parts.append(arm_joints_obs(data.qpos[self.kin.qpos_adr], self.kin.lower, self.kin.upper))
        return jnp.concatenate([jnp.ravel(x) for x in parts]).astype(jnp.float32)

    def policy_step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        p, r, _, _ = self._tcp(state.data)
        tp, tr = delta_pose_target(p, r, action, cfg.pos_action_scale, cfg.rot_action_scale)
        data = self._physics(state.data, tp, tr, FINGER_MAX)
        tcp = self._tcp(data)
        nearest = self._nearest(data, state.info, tcp[0], tcp[1])
        terms = self._reward_terms(data, state.info, tcp[0], tcp[1], nearest)
        reward = self._reward(terms)
        t = state.info["t"] + 1
        last = t >= cfg.episode_length
        info = {**state.info, "t": t, "prev_q": self._joint(data), "prev_z": tcp[0][2]}
        metrics = {**{f"reward/{k}": v for k, v in terms.items()}, "success": jnp.zeros(())}
        obs = self._obs(data, state.info, terms, last.astype(jnp.float32), tcp, nearest)
        obs, reward, metrics, diverged = self._guard(data, obs, reward, metrics)
        info = {**info, "terminal_pending": last & ~diverged}
        done = (last | diverged).astype(jnp.float32)
        return state.replace(
            data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info
        )

    def terminal_phase(self, state: State) -> State:
        """Scripted close then 3 cm pull along the handle's outward axis; success bonus."""
        cfg = self.config
        _, hr = self._handle_pose(state.data)
        data = self._scripted_close_pull(state.data, cfg.pull_steps, cfg.pull_distance, hr)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        success = ((self._finger_gap(data) > cfg.grasp_success_gap) & finite).astype(jnp.float32)
        reward = state.reward + cfg.success_bonus * success
        metrics = {
            **state.metrics,
            "success": success,
            "diverged": jnp.maximum(state.metrics["diverged"], 1.0 - finite.astype(jnp.float32)),
        }
        info = {**state.info, "terminal_pending": jnp.zeros((), bool)}
        return state.replace(data=data, reward=reward, metrics=metrics, info=info)


register("grasp_handle", GraspHandleEnv, GraspHandleConfig)
