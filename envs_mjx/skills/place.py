"""ManipGen `place`: set a grasped object down near where it was picked, at rest, and let go.

Thesis ch.6 + appendix (THESIS_NOTES.md):
  * start: grasped states made by executing pick's scripted grasp (a pre-grasp that passed
    the grasp check, scripted close) and moving the held object to a TCP pose sampled in a
    cuboid of side 0.2 m around the picking pose (here its upper half plus 2 cm clearance,
    so nothing starts in contact with the table). They are generated once at construction in
    one jitted batch, kept only if the object is still held, cached on disk and sampled by
    `reset`; clutter and walls are then placed around the target, away from the hand.
  * action/control as pick; the gripper is held closed during the episode (120 steps);
    then the scripted release opens the gripper (20 steps) and retracts 0.1 m back along
    the approach axis (30 steps).
  * reward: exp(-15 d(object key-points, nearest rest-pose key-points at the target)) *
    exp(-3 d(gripper key-points, in-hand grasp key-points)) - 5 dir_change; +15 on
    success; success = after the release the object lies within 4 cm (xy) of the target on
    one of its stable faces (any yaw), i.e. it is on the table, at rest, and let go.
Rest poses come from `envs_mjx.assets.rest_poses` (the reward's: up to `rest_max_stable`
diverse stable faces x 8 yaws; the success test's: every stable face and a round side's
whole roll; faces kept only if the object stays at rest on them in simulation). Works with
the multi-object batch (`num_objects > 0`): every table (rest poses, stable faces,
key-points, grasps, start states) is indexed by the world's object id.
Observation (float32 [obs_dim]): TCP pos (3), TCP quat (4), TCP linear+angular velocity (6),
object pos (3), object quat (4), 16 object key-points (48), target object position (3),
finger joints (2), clutter xy relative to the target (2 per clutter), obstacle centre xyz +
yaw (cos, sin) relative to the target (5 per obstacle, zero when absent), raw reward terms
(3), last-step flag (1).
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

from envs_mjx.core.cache import cache_root, model_fingerprint, save_npz
from envs_mjx.core.config import ConfigError, field
from envs_mjx.core.env import State
from envs_mjx.registry import register
from envs_mjx.robots.panda.controller import delta_pose_target, finger_close_command
from envs_mjx.robots.panda.kinematics import mat_to_quat, quat_to_mat
from envs_mjx.skills import _tabletop as tt
from envs_mjx.skills.pick import _GRIPPER_KEYPOINTS, PickConfig, PickEnv, _yaw_quat

REWARD_TERMS = ("rest_keypoint", "grasp_offset", "dir_change")
_START_FIELDS = ("qpos", "qvel", "target_pos", "target_quat", "grasp_pos", "grasp_rot", "oid")


# Fields that only act in `reset` (not in making the start states): left out of the start
# states' cache key, which thus stays the one of the configs before they existed.
_RESET_ONLY = ("target_xy_noise",)


def _start_fields(cfg) -> tuple:
    names = [f.name for f in dataclasses.fields(cfg)]
    return tuple(v for n, v in zip(names, dataclasses.astuple(cfg), strict=True) if n not in _RESET_ONLY)


@dataclasses.dataclass(frozen=True)
class PlaceConfig(PickConfig):
    """Configuration of the place skill (units: m, rad, s). Inherits pick's scene, control
    and scripted-grasp fields (they make the start states); place's own fields follow."""

    obs_grasp_target: bool = field(False, doc="pick's observation input; place has none (must stay false)")
    obs_arm_joints: bool = field(False, doc="pick's observation input; place has none (must stay false)")
    reward_scales: tuple[float, ...] = field(
        (1.0, 5.0), doc="scales of (rest-keypoint * grasp product, dir_change)"
    )
    success_bonus: float = field(15.0, doc="reward added on success", low=0.0)
    obstacle_dist: tuple[float, ...] = field(
        (0.12, 0.25), doc="obstacle distance from the target (m)"
    )
    rest_weight: float = field(
        15.0, doc="exp(-w d) temperature of the rest-pose key-point term (1/m)", low=0.0
    )
    grasp_weight: float = field(
        3.0, doc="exp(-w d) temperature of the in-hand grasp key-point term (1/m)", low=0.0
    )
    close_ramp_steps: int = field(
        10,
        doc="the scripted close that makes the start states ramps the finger command to 0 "
        "over this many steps (measured: 159 vs 149 of 256 box picks held with a step command)",
        low=0,
    )
    num_start_states: int = field(256, doc="grasped start states generated at construction", low=1)
    start_rounds: int = field(
        8, doc="batches of 2 x num_start_states pick attempts before giving up", low=1
    )
    start_cube: float = field(
        0.2, doc="side of the start cuboid around the picking pose (m)", low=0.0
    )
    start_lift: float = field(0.02, doc="lowest start height above the picking pose (m)", low=0.0)
    target_xy_noise: float = field(
        -1.0,
        doc="where the object is to be set down: -1 = where it was picked (each start state's "
        "picking pose, up to start_cube / 2 off in x and y); >= 0 = ManipGen's "
        "(envs/franka_place.py): the held object's xy at the episode start plus an offset "
        "uniform in a disc of this radius (m), so 0 = straight below the start. A wrist-camera "
        "student cannot see a target elsewhere: distillation uses 0 "
        "(experiments/manipgen/distill.py)",
        low=-1.0,
    )
    hand_clearance: float = field(
        0.15, doc="clutter/walls keep this xy distance from the start TCP (m)", low=0.0
    )
    release_steps: int = field(20, doc="scripted gripper-opening steps after the episode", low=1)
    retract_steps: int = field(30, doc="scripted retract steps after opening", low=1)
    retract_distance: float = field(
        0.1, doc="retract distance back along the approach axis (m)", low=0.0
    )
    success_xy: float = field(
        0.04, doc="success: object xy within this distance of the target (m)", low=0.0
    )
    rest_height_tol: float = field(
        0.01, doc="success: COM height within this of the stable face's (m)", low=0.0
    )
    rest_angle_tol: float = field(
        0.2, doc="success: down axis within this angle of a stable face's normal (rad)", low=0.0
    )
    rest_max_stable: int = field(
        6,
        doc="stable faces per object before the yaw turns in the reward's rest-pose set "
        "(the most different ones, envs_mjx.assets.rest_poses.diverse_faces; the success "
        "test takes every stable face)",
        low=1,
    )
    rest_num_yaw: int = field(8, doc="yaw turns per stable face", low=1)
    rest_check_seconds: float = field(
        0.5, doc="simulated time a rest pose must stay at rest (s)", low=0.0
    )

    def __post_init__(self):
        for name in ("obs_grasp_target", "obs_arm_joints"):  # pick's observation, not place's
            if getattr(self, name):
                raise ConfigError(f"{name}: a pick input; place's observation has no such part")
        for name in ("object_x", "object_y", "obstacle_dist", "object_size_range"):
            v = getattr(self, name)
            if len(v) != 2 or v[0] > v[1]:
                raise ConfigError(f"{name}: expected (low, high) with low <= high, got {v!r}")
        for name in ("kp", "kd"):
            if len(getattr(self, name)) != 6:
                raise ConfigError(f"{name}: expected 6 values, got {getattr(self, name)!r}")
        if len(self.reward_scales) != 2:
            raise ConfigError(f"reward_scales: expected 2 values, got {self.reward_scales!r}")
        if self.grasp_keep and self.num_objects:
            raise ConfigError("grasp_keep: one object only (num_objects > 0 checks its own)")


def _reward_rest_keypoint(kp_obj, kp_rest) -> jax.Array:
    """Mean key-point distance (m) from the object [K, 3] to the nearest rest pose [R, K, 3]."""
    return jnp.min(jnp.mean(jnp.linalg.norm(kp_rest - kp_obj[None], axis=-1), axis=-1))


def _reward_grasp_offset(tcp_pos, tcp_rot, grasp_pos_w, grasp_rot_w) -> jax.Array:
    """Mean gripper key-point distance (m) between the TCP and the in-hand grasp pose."""
    kp = jnp.asarray(_GRIPPER_KEYPOINTS)
    return jnp.mean(
        jnp.linalg.norm((tcp_pos + kp @ tcp_rot.T) - (grasp_pos_w + kp @ grasp_rot_w.T), axis=-1)
    )


class PlaceEnv(PickEnv):
    """The ManipGen place skill on one world (see module docstring)."""

    def __init__(self, config: PlaceConfig = PlaceConfig(), asset=None, grasps=None):
        super().__init__(config, asset=asset, grasps=grasps)
        self._init_rest_poses()
        self._init_start_states()

    # ------------------------------------------------------------ construction
    def _hulls(self, i: int):
        from envs_mjx.assets import multi

        if self.objects is not None:
            return self.objects.hulls[i], self.objects.assets[i]
        return multi.slot_hulls(self.asset, len(self.asset.parts), 64), self.asset

    def _init_rest_poses(self):
        from envs_mjx.assets import rest_poses

        cfg = self.config
        n = 1 if self.objects is None else len(self.objects)
        poses, faces = [], []
        for i in range(n):
            hulls, asset = self._hulls(i)
            p, f = rest_poses.object_rest_poses_and_faces(
                asset,
                hulls,
                cfg.rest_max_stable,
                cfg.rest_num_yaw,
                roll_step=cfg.rest_angle_tol,
                seconds=cfg.rest_check_seconds,
            )
            poses.append(p)
            faces.append(f)
        self.rest_poses = poses
        self.stable_faces = faces  # per object: (down axes [S, 3], COM heights [S]) at rest
        s_max = max(len(h) for _, h in faces)
        sidx = [np.arange(s_max) % len(h) for _, h in faces]  # pad by repeating faces
        self._stable_down = jnp.asarray(
            np.stack([d[j] for (d, _), j in zip(faces, sidx, strict=True)]), jnp.float32
        )  # [N, S, 3] object frame
        self._stable_z = jnp.asarray(
            np.stack([h[j] for (_, h), j in zip(faces, sidx, strict=True)]), jnp.float32
        )  # [N, S]
        r = max(len(p) for p in poses)
        idx = [np.arange(r) % len(p) for p in poses]  # pad by repeating poses
        quat = np.stack([p.quat[j] for p, j in zip(poses, idx, strict=True)])
        height = np.stack([p.height[j] for p, j in zip(poses, idx, strict=True)])
        down = np.einsum(
            "nrji,j->nri", np.stack([[_quat_np(q) for q in qs] for qs in quat]), [0.0, 0.0, -1.0]
        )
        self._rest_quat = jnp.asarray(quat, jnp.float32)  # [N, R, 4]
        self._rest_z = jnp.asarray(height, jnp.float32)  # [N, R]
        self._rest_down = jnp.asarray(down, jnp.float32)  # [N, R, 3] object frame
        if self.objects is None:
            self._rest_quat, self._rest_z, self._rest_down = (
                self._rest_quat[0],
                self._rest_z[0],
                self._rest_down[0],
            )
            self._stable_down, self._stable_z = self._stable_down[0], self._stable_z[0]

    def _start_key(self) -> str:
        cfg = self.config
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(np.asarray(self._grasp_pos), np.float32).tobytes())
        h.update(np.ascontiguousarray(np.asarray(self._grasp_rot), np.float32).tobytes())
        h.update(np.ascontiguousarray(np.asarray(self._keypoints), np.float32).tobytes())
        h.update(model_fingerprint(self.mj_model))
        h.update(
            repr(
                (
                    self.mj_model.nq,
                    self.mj_model.ngeom,
                    self.scene.source.name,
                    _start_fields(cfg),
                    None if self.objects is None else self.objects.names,
                    mujoco.__version__,
                    2,  # 2: ramped close, per-object quotas
                )
            ).encode()
        )
        return h.hexdigest()[:32]

    def _init_start_states(self):
        cfg = self.config
        path = os.path.join(cache_root(), "place_starts", self._start_key() + ".npz")
        out = None
        if os.path.exists(path):
            with np.load(path, allow_pickle=False) as z:
                out = {k: z[k] for k in _START_FIELDS}
            if len(out["qpos"]) != cfg.num_start_states:
                out = None
        if out is None:
            out = self._generate_start_states()
            save_npz(path, **out)
        self.start_states = {k: jnp.asarray(v) for k, v in out.items()}

    def _start_quotas(self) -> np.ndarray:
        """int [N] start states per object: num_start_states split evenly over the objects
        that have a pre-grasp (objects without one are never picked, see pick)."""
        cfg = self.config
        if self.objects is None:
            return np.array([cfg.num_start_states])
        usable = np.flatnonzero(self.has_grasps)
        if cfg.num_start_states < len(usable):
            raise ConfigError(
                f"num_start_states: {cfg.num_start_states} < {len(usable)} objects with a "
                "pre-grasp; every object needs at least one start state"
            )
        quota = np.zeros(len(self.objects), np.int64)
        quota[usable] = cfg.num_start_states // len(usable)
        quota[usable[: cfg.num_start_states % len(usable)]] += 1
        return quota

    def _generate_start_states(self) -> dict[str, np.ndarray]:
        """Rounds of 2 x num_start_states scripted picks; each round spreads its candidates
        evenly over the objects still short of their quota, so every object gets its share
        (a hard object gets more candidates once the easy ones are full). Objects with
        fewer held states than their quota after `start_rounds` repeat theirs; one with none
        raises."""
        cfg = self.config
        gen = jax.jit(jax.vmap(self.grasped_start))
        quota = self._start_quotas()
        got = [{k: [] for k in _START_FIELDS} for _ in quota]
        count = np.zeros(len(quota), np.int64)
        batch = 2 * cfg.num_start_states
        for r in range(cfg.start_rounds):
            short = np.flatnonzero(count < quota)
            if len(short) == 0:
                break
            keys = jax.random.split(jax.random.PRNGKey(cfg.object_seed * 1000 + r), batch)
            oids = short[np.arange(batch) % len(short)].astype(np.int32)
            res = jax.device_get(gen(keys, jnp.asarray(oids)))
            ok = np.asarray(res["ok"])
            for o in short:
                idx = np.flatnonzero(ok & (oids == o))[: quota[o] - count[o]]
                for k in _START_FIELDS:
                    got[o][k].append(np.asarray(res[k])[idx])
                count[o] += len(idx)
        parts = []
        for o in np.flatnonzero(quota):
            if count[o] == 0:
                what = "the object" if self.objects is None else f"object {self.objects.names[o]!r}"
                raise ValueError(
                    f"num_start_states: no scripted pick held {what} in {cfg.start_rounds} "
                    "rounds; check its grasps (grasp_check) or size, or raise start_rounds"
                )
            idx = np.arange(quota[o]) % count[o]  # too few: repeat its held states
            parts.append({k: np.concatenate(v)[idx] for k, v in got[o].items()})
        return {k: np.concatenate([p[k] for p in parts]) for k in _START_FIELDS}

    def grasped_start(self, key: jax.Array, object_id: jax.Array | None = None) -> dict:
        """One pick attempt (unbatched; vmapped at construction): object `object_id` (int32 [],
        multi-object batch; ignored with one object) at a random table pose, TCP at a random
        kept pre-grasp, scripted close (close_steps, the finger command ramped to 0 over
        close_ramp_steps as in pick), then a linear move (lift_steps) to an offset in the start
        cuboid. Returns qpos, qvel, the picking pose of the object (target_pos/quat), the
        in-hand grasp (TCP in the object frame), object id and `ok` (IK reached, fingers not
        shut, object moved with the hand within 2 cm and lifted over start_lift / 2)."""
        cfg = self.config
        k = jax.random.split(key, 8)
        oid = None
        if self.objects is not None:
            if object_id is None:
                raise ValueError("num_objects: pass the object id of the pick attempt")
            oid = jnp.asarray(object_id, jnp.int32)
        ox = jax.random.uniform(k[1], (), minval=cfg.object_x[0], maxval=cfg.object_x[1])
        oy = jax.random.uniform(k[2], (), minval=cfg.object_y[0], maxval=cfg.object_y[1])
        obj_pos = jnp.array([ox, oy, self._row(self._rest_height, oid) + 0.001])
        obj_quat = _yaw_quat(jax.random.uniform(k[3], (), minval=-jnp.pi, maxval=jnp.pi))
        gp, gr = self._grasps_world(obj_pos, obj_quat, oid)
        gi = jax.random.randint(k[4], (), 0, cfg.num_grasps)
        g_pos, g_rot = gp[gi], gr[gi]
        n_c, n_o = cfg.num_clutter, cfg.num_obstacles
        far = jnp.stack([jnp.full((n_c,), tt.PARK_X), 1.0 + 0.2 * jnp.arange(n_c)], -1)
        state = self.compose(
            k[5],
            obj_pos,
            obj_quat,
            g_pos,
            g_rot,
            far,
            jnp.zeros((n_c,)),
            jnp.zeros((n_o, 2)),
            jnp.zeros((n_o,)),
            jnp.zeros((n_o,), bool),
            object_id=oid,
        )
        half = cfg.start_cube / 2
        offset = jax.random.uniform(
            k[6],
            (3,),
            minval=jnp.array([-half, -half, cfg.start_lift]),
            maxval=jnp.array([half, half, cfg.start_lift + half]),
        )
        n_close = cfg.close_steps

        def scripted(d, i):
            frac = jnp.clip((i - n_close + 1.0) / cfg.lift_steps, 0.0, 1.0)
            # Ramped close (see pick's terminal_phase): a step command slams wide grasps open.
            finger = finger_close_command(i, cfg.close_ramp_steps, self._finger_open)
            return self._physics(d, g_pos + offset * frac, g_rot, finger), None

        data, _ = jax.lax.scan(
            scripted, state.data, jnp.arange(n_close + cfg.lift_steps, dtype=jnp.float32)
        )
        p_end, q_end = self._object_pose(data.qpos)
        tcp_p, tcp_r, _, _ = self._tcp(data)
        r_obj = quat_to_mat(q_end)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        # Held: the object moved with the hand (within 2 cm of the TCP's own displacement,
        # not of the commanded offset, which the impedance controller still lags at the end
        # of the lift) and is off the table.
        moved = tcp_p - self._tcp(state.data)[0]
        held = (jnp.linalg.norm(p_end - obj_pos - moved) < 0.02) & (
            p_end[2] - obj_pos[2] > cfg.start_lift / 2
        )
        ok = (
            (state.info["ik_error"] < 0.01)
            & held
            & (jnp.sum(data.qpos[self._finger_qadr]) > 0.002)
            & finite
        )
        return {
            "qpos": data.qpos,
            "qvel": data.qvel,
            "target_pos": obj_pos,
            "target_quat": obj_quat,
            "grasp_pos": r_obj.T @ (tcp_p - p_end),
            "grasp_rot": r_obj.T @ tcp_r,
            "oid": jnp.zeros((), jnp.int32) if oid is None else oid.astype(jnp.int32),
            "ok": ok,
        }

    # ------------------------------------------------------------ reset
    def reset(self, key: jax.Array) -> State:
        cfg = self.config
        keys = jax.random.split(key, 4)
        st = self.start_states
        i = jax.random.randint(keys[1], (), 0, cfg.num_start_states)
        row = {k: v[i] for k, v in st.items()}
        oid = row["oid"] if self.objects is not None else None
        target = row["target_pos"]
        qpos = row["qpos"]
        if cfg.target_xy_noise >= 0:  # ManipGen: below the held object's start xy (+ a disc)
            held_xy = self._object_pose(qpos)[0][:2]
            tk = jax.random.split(jax.random.fold_in(keys[1], 1))
            direction = jax.random.normal(tk[0], (2,))
            direction = direction / jnp.maximum(jnp.linalg.norm(direction), 1e-9)
            radius_u = cfg.target_xy_noise * jnp.sqrt(jax.random.uniform(tk[1], ()))
            target = target.at[:2].set(held_xy + radius_u * direction)
        tcp_xy = self.kin.fk(qpos[self.kin.qpos_adr])[0][:2]
        radius = self._row(self._obj_radius, oid)

        # Clutter: lying capsules around the target, outside its footprint; those within
        # hand_clearance of the start TCP are parked (nothing starts in contact).
        n_c = cfg.num_clutter
        ck = jax.random.split(keys[2], 3)
        r_min = radius + cfg.clutter_half_length + cfg.clutter_radius + 0.02
        cr = jax.random.uniform(
            ck[0], (n_c,), minval=r_min, maxval=jnp.maximum(cfg.clutter_max_dist, r_min + 1e-3)
        )
        ca = jax.random.uniform(ck[1], (n_c,), minval=-jnp.pi, maxval=jnp.pi)
        cyaw = jax.random.uniform(ck[2], (n_c,), minval=-jnp.pi, maxval=jnp.pi)
        cxy = target[:2] + cr[:, None] * jnp.stack([jnp.cos(ca), jnp.sin(ca)], -1)
        near = jnp.linalg.norm(cxy - tcp_xy, axis=-1) < cfg.hand_clearance
        park = jnp.stack([jnp.full((n_c,), tt.PARK_X), 1.0 + 0.2 * jnp.arange(n_c)], -1)
        cxy = jnp.where(near[:, None], park, cxy)
        for j in range(n_c):
            a = int(self._clutter_qadr[j])
            qpos = qpos.at[a : a + 3].set(
                jnp.array([cxy[j, 0], cxy[j, 1], cfg.clutter_radius + 0.001])
            )
            qpos = qpos.at[a + 3 : a + 7].set(_yaw_quat(cyaw[j]))

        data = self._make_data()
        data = data.replace(qpos=qpos, qvel=row["qvel"], ctrl=jnp.zeros_like(data.ctrl))
        if self.objects is not None:
            data = data.replace(userdata=data.userdata.at[0].set(oid.astype(data.userdata.dtype)))
        n_o = cfg.num_obstacles
        obstacle = jnp.zeros((max(n_o, 1), 5))
        if n_o:
            ok = jax.random.split(keys[3], 4)
            present = jax.random.bernoulli(ok[0], cfg.obstacle_prob, (n_o,))
            od = jax.random.uniform(
                ok[1], (n_o,), minval=cfg.obstacle_dist[0], maxval=cfg.obstacle_dist[1]
            )
            base = jax.random.uniform(ok[2], (), minval=-jnp.pi, maxval=jnp.pi)
            oa = (
                base
                + jnp.arange(n_o) * (2 * jnp.pi / n_o)
                + jax.random.uniform(ok[3], (n_o,), minval=-0.5, maxval=0.5)
            )
            oxy = target[:2] + (od + radius)[:, None] * jnp.stack([jnp.cos(oa), jnp.sin(oa)], -1)
            present = present & (jnp.linalg.norm(oxy - tcp_xy, axis=-1) > cfg.hand_clearance + 0.2)
            oyaw = oa + jnp.pi / 2
            park_o = jnp.stack([jnp.full((n_o,), tt.PARK_X), -1.0 - 0.6 * jnp.arange(n_o)], -1)
            opos = jnp.concatenate(
                [jnp.where(present[:, None], oxy, park_o), jnp.full((n_o, 1), 0.15)], -1
            )
            data = data.replace(
                mocap_pos=data.mocap_pos.at[self._obstacle_mocap].set(opos),
                mocap_quat=data.mocap_quat.at[self._obstacle_mocap].set(jax.vmap(_yaw_quat)(oyaw)),
            )
            rel = jnp.concatenate(
                [opos - target, jnp.cos(oyaw)[:, None], jnp.sin(oyaw)[:, None]], -1
            )
            obstacle = jnp.where(present[:, None], rel, 0.0)
        data = mjx.forward(self._world_model(data), data)
        tcp = self._tcp(data)
        info = {
            "rng": keys[0],
            "t": jnp.zeros((), jnp.int32),
            "target_pos": target,
            "target_quat": row["target_quat"],
            "grasp_pos": row["grasp_pos"],
            "grasp_rot": row["grasp_rot"],
            "prev_tcp_z": tcp[1][:, 2],
            "obstacles": obstacle,
            "terminal_pending": jnp.zeros((), bool),
            "truncation": jnp.zeros(()),
        }
        terms = self._place_terms(data, info, tcp[0], tcp[1])
        metrics = {
            **{f"reward/{k}": v for k, v in terms.items()},
            "success": jnp.zeros(()),
            "place_xy": jnp.zeros(()),
            "diverged": jnp.zeros(()),
        }
        obs = self._place_obs(data, info, terms, jnp.zeros(()), tcp)
        return State(
            data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=metrics, info=info
        )

    # ------------------------------------------------------------ reward / success
    def _object_keypoints(self, data):
        obj_pos, obj_quat = self._object_pose(data.qpos)
        kp = self._row(self._keypoints, self._object_id(data))
        return obj_pos + kp @ quat_to_mat(obj_quat).T

    def _rest_keypoints(self, data, info):
        """Key-points [R + 1, K, 3] of every rest pose at the target xy, plus the picking pose."""
        oid = self._object_id(data)
        kp = self._row(self._keypoints, oid)
        quats, z = self._row(self._rest_quat, oid), self._row(self._rest_z, oid)
        rots = jax.vmap(quat_to_mat)(quats)
        centres = jnp.concatenate(
            [jnp.broadcast_to(info["target_pos"][:2], (len(z), 2)), z[:, None]], -1
        )
        rest = centres[:, None, :] + jnp.einsum("rij,kj->rki", rots, kp)
        own = info["target_pos"] + kp @ quat_to_mat(info["target_quat"]).T
        return jnp.concatenate([rest, own[None]], axis=0)

    def _place_terms(self, data, info, tcp_pos, tcp_rot):
        obj_pos, obj_quat = self._object_pose(data.qpos)
        d_rest = _reward_rest_keypoint(
            self._object_keypoints(data), self._rest_keypoints(data, info)
        )
        r_obj = quat_to_mat(obj_quat)
        d_grasp = _reward_grasp_offset(
            tcp_pos, tcp_rot, obj_pos + r_obj @ info["grasp_pos"], r_obj @ info["grasp_rot"]
        )
        cosang = jnp.clip(jnp.dot(tcp_rot[:, 2], info["prev_tcp_z"]), -1.0, 1.0)
        dir_change = jnp.arccos(cosang - 1e-7 * jnp.sign(cosang))
        return {"rest_keypoint": d_rest, "grasp_offset": d_grasp, "dir_change": dir_change}

    def _place_reward(self, terms):
        cfg = self.config
        s = cfg.reward_scales
        dense = (
            s[0]
            * jnp.exp(-cfg.rest_weight * terms["rest_keypoint"])
            * jnp.exp(-cfg.grasp_weight * terms["grasp_offset"])
        )
        return dense - s[1] * terms["dir_change"]

    def placed(self, data, info) -> tuple[jax.Array, jax.Array]:
        """(success bool [], xy distance to the target m []): the object lies within
        `success_xy` of the target on one of its stable faces (down axis within
        `rest_angle_tol` of the face's normal, COM height within `rest_height_tol`; any yaw;
        every face that holds it at rest and a round side's whole roll,
        `rest_poses.object_stable_faces`, not only the reward's `rest_max_stable` diverse
        faces)."""
        cfg = self.config
        oid = self._object_id(data)
        obj_pos, obj_quat = self._object_pose(data.qpos)
        down = quat_to_mat(obj_quat).T @ jnp.array(
            [0.0, 0.0, -1.0]
        )  # world down in the object frame
        rest_down, rest_z = self._row(self._stable_down, oid), self._row(self._stable_z, oid)
        ang = jnp.arccos(jnp.clip(rest_down @ down, -1.0, 1.0))
        at_rest = jnp.any(
            (ang < cfg.rest_angle_tol) & (jnp.abs(obj_pos[2] - rest_z) < cfg.rest_height_tol)
        )
        d_xy = jnp.linalg.norm(obj_pos[:2] - info["target_pos"][:2])
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        return at_rest & (d_xy < cfg.success_xy) & finite, d_xy

    # ------------------------------------------------------------ observation / step
    def _place_obs(self, data, info, terms, last, tcp):
        p, r, _, vel = tcp
        obj_pos, obj_quat = self._object_pose(data.qpos)
        parts = [
            p,
            mat_to_quat(r),
            vel,
            obj_pos,
            obj_quat,
            self._object_keypoints(data).reshape(-1),
            info["target_pos"],
            data.qpos[self._finger_qadr],
        ]
        if self.config.num_clutter:
            cl = (
                jnp.stack([data.qpos[int(a) : int(a) + 2] for a in self._clutter_qadr])
                - info["target_pos"][:2]
            )
            parts.append(cl.reshape(-1))
        if self.config.num_obstacles:
            parts.append(info["obstacles"].reshape(-1))
        parts += [jnp.stack([terms[k] for k in REWARD_TERMS]), jnp.reshape(last, (1,))]
        return jnp.concatenate([jnp.ravel(x) for x in parts]).astype(jnp.float32)

    def policy_step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        p, r, _, _ = self._tcp(state.data)
        tp, tr = delta_pose_target(p, r, action, cfg.pos_action_scale, cfg.rot_action_scale)
        data = self._physics(state.data, tp, tr, 0.0)  # gripper held closed
        tcp = self._tcp(data)
        terms = self._place_terms(data, state.info, tcp[0], tcp[1])
        reward = self._place_reward(terms)
        t = state.info["t"] + 1
        last = t >= cfg.episode_length
        info = {**state.info, "t": t, "prev_tcp_z": tcp[1][:, 2]}
        obs = self._place_obs(data, info, terms, last.astype(jnp.float32), tcp)
        diverged = ~(
            jnp.all(jnp.isfinite(data.qpos))
            & jnp.all(jnp.isfinite(data.qvel))
            & jnp.all(jnp.isfinite(obs))
            & jnp.isfinite(reward)
        )
        obs = jnp.where(jnp.isfinite(obs), obs, 0.0)
        reward = jnp.where(diverged, 0.0, reward)
        metrics = {
            **{f"reward/{k}": v for k, v in terms.items()},
            "success": jnp.zeros(()),
            "place_xy": jnp.zeros(()),
        }
        metrics = {k: jnp.where(diverged | ~jnp.isfinite(v), 0.0, v) for k, v in metrics.items()}
        metrics["diverged"] = diverged.astype(jnp.float32)
        info = {**info, "terminal_pending": last & ~diverged}
        done = (last | diverged).astype(jnp.float32)
        return state.replace(
            data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info
        )

    def terminal_phase(self, state: State) -> State:
        """Scripted release: open the gripper holding the pose, then retract back along the
        approach axis; then the success test and bonus."""
        cfg = self.config
        p0, r0, _, _ = self._tcp(state.data)
        n_open = cfg.release_steps
        back = -cfg.retract_distance * r0[:, 2]

        def scripted(d, i):
            frac = jnp.clip((i - n_open + 1.0) / cfg.retract_steps, 0.0, 1.0)
            return self._physics(d, p0 + back * frac, r0, self._finger_open), None

        data, _ = jax.lax.scan(
            scripted, state.data, jnp.arange(n_open + cfg.retract_steps, dtype=jnp.float32)
        )
        success, d_xy = self.placed(data, state.info)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        success = success.astype(jnp.float32)
        metrics = {
            **state.metrics,
            "success": success,
            "place_xy": jnp.where(finite, d_xy, 0.0),
            "diverged": jnp.maximum(state.metrics["diverged"], 1.0 - finite.astype(jnp.float32)),
        }
        info = {**state.info, "terminal_pending": jnp.zeros((), bool)}
        return state.replace(
            data=data, reward=state.reward + cfg.success_bonus * success, metrics=metrics, info=info
        )


def _quat_np(q) -> np.ndarray:
    from envs_mjx.assets._geometry import quat_to_mat as _q2m

    return _q2m(np.asarray(q, float))


register("place", PlaceEnv, PlaceConfig)
