"""ManipGen `open` and `close`: pull or push a grasped door/drawer handle to the joint target.

Thesis ch.6 + appendix and ManipGen code (`franka_open.py`, `franka_close.py`, task yamls):
  * start: a grasped-handle state. At construction, scripted grasps from the filtered handle
    pre-grasps are executed in simulation (random placement, joint at U(0, 0.6) of the range
    for open, U(0.4, 1) for close; close the gripper, then a few small random moves with it
    closed for diversity); the ones still holding the handle are stored (placement, joint,
    TCP pose in the handle frame, finger opening, arm seed; disk-cached) and `reset`
    samples them, re-solving IK against the world's own (randomised) door or drawer.
  * target: open = joint upper limit, close = lower limit; doors default to ManipGen's
    30-degree partial target from the start angle (`door_partial_deg`, 0 = full range).
  * reward: ms(0, key-point distance) * exp(0.5 min(-g_x - 0.8, 0)) * exp(-2.5 dof_ratio)
    - 30 |d TCP in the handle frame| - 0.4 |(R_h^T a_pos)_yz|, dof_ratio = |q - q_target| /
    range; success = dof_ratio < 0.2 at the last step. The gripper is held closed; there is
    no scripted end motion (the thesis has none for these skills).
Observation (float32 [78]): TCP pos (3), quat (4), velocity (6), handle pos (3), quat (4),
joint position and velocity (2), 16 handle key-points (48), q - q_target (1), key-point
distance (1), TCP displacement in the handle frame (3), last action's translation in the
handle frame (3) - ManipGen's layout.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.core.cache import model_fingerprint, save_npz
from envs_mjx.core.config import ConfigError, field
from envs_mjx.core.env import State
from envs_mjx.registry import register
from envs_mjx.robots.panda.controller import delta_pose_target
from envs_mjx.robots.panda.model import FINGER_MAX
from envs_mjx.skills.grasp_handle import (
    ArticulatedSkillConfig,
    ArticulatedSkillEnv,
    _chunked,
    _direction_factor,
    _hash_file,
    _part_signature,
    _reward_grasp_keypoint,
)
from envs_mjx.skills.pick import multi_scale

REWARD_TERMS = ("grasp_keypoint", "gripper_direction", "dof_ratio", "grasp_offset", "action_yz")
_START_FIELDS = ("root_pos", "root_quat", "q", "rel_pos", "rel_rot", "fingers", "q_arm")


@dataclasses.dataclass(frozen=True)
class ArticulateConfig(ArticulatedSkillConfig):
    """The open / close skills (`task` picks which)."""

    task: str = field(
        "open",
        doc="open (to the upper joint limit) or close (to the lower)",
        choices=("open", "close"),
    )
    num_start_states: int = field(
        64, doc="grasped-handle start states generated at construction", low=1
    )
    start_candidates: int = field(96, doc="scripted grasps tried to produce them", low=1)
    init_joint_ratio: tuple[float, ...] = field(
        (0.0, 0.6), doc="open: start joint ~ U(lo, hi) x range; close uses 1 - that"
    )
    noise_steps: int = field(
        10, doc="small random moves with the gripper closed after each scripted grasp", low=0
    )
    noise_scale: float = field(
        0.2, doc="their action magnitude (x action scales)", low=0.0, high=1.0
    )
    door_partial_deg: float = field(
        30.0, doc="doors: target = start +- this many degrees (0 = full range)", low=0.0
    )
    grasp_temp: float = field(
        0.0, doc="temperature of the key-point kernel (ManipGen: 0, the factor is 1)", high=0.0
    )
    dof_temp: float = field(-2.5, doc="temperature of exp(temp * dof_ratio)", high=0.0)
    reward_scales: tuple[float, ...] = field(
        (1.0, 30.0, 0.4), doc="scales of (key-point*direction*dof product, grasp offset, yz action)"
    )
    action_yz_threshold: float = field(
        0.0, doc="yz action magnitude allowed before the penalty", low=0.0
    )
    success_ratio: float = field(
        0.2, doc="success: dof_ratio below this at the last step", low=0.0, high=1.0
    )

    def __post_init__(self):
        super().__post_init__()
        v = self.init_joint_ratio
        if len(v) != 2 or not 0.0 <= v[0] <= v[1] <= 1.0:
            raise ConfigError(f"init_joint_ratio: expected 0 <= low <= high <= 1, got {v!r}")
        if len(self.reward_scales) != 3:
            raise ConfigError(f"reward_scales: expected 3 values, got {self.reward_scales!r}")


def dof_ratio(q, q_target, lo, hi) -> jax.Array:
    """|q - q_target| / (hi - lo): 0 at the target, 1 a whole range away."""
    return jnp.abs(q - q_target) / jnp.maximum(hi - lo, 1e-6)


def joint_target(task: str, q0, lo, hi, partial) -> jax.Array:
    """open: hi (or q0 + partial, clipped); close: lo (or q0 - partial). partial 0 = full."""
    if task == "open":
        return jnp.where(partial > 0, jnp.minimum(q0 + partial, hi), hi)
    return jnp.where(partial > 0, jnp.maximum(q0 - partial, lo), lo)


class ArticulateEnv(ArticulatedSkillEnv):
    """ManipGen open/close on one world (see module docstring)."""

    has_terminal_phase = False

    def __init__(
        self,
        config: ArticulateConfig = ArticulateConfig(),
        handle=None,
        grasps=None,
        start_states=None,
    ):
        super().__init__(config, handle, grasps)
        self.start_states = (
            start_states if start_states is not None else self._cached_start_states()
        )
        n = len(self.start_states["q"])
        if n == 0:
            raise ValueError(
                f"handle_family: no scripted grasp of {self.handle.name!r} produced a "
                "grasped start state (try another handle_seed)"
            )
        if self.handle_set is None:
            self._starts = {k: jnp.asarray(v, jnp.float32) for k, v in self.start_states.items()}
        else:
            self._init_multi_starts()
        self._partial = (
            float(np.deg2rad(config.door_partial_deg)) if config.asset.kind == "door" else 0.0
        )

    # ---------------------------------------------------------------- start states
    def _init_multi_starts(self) -> None:
        """Per-handle start tables [num_handles, M, ...] (M = the most any handle has, rows
        cycled), `_start_count` [num_handles] and `has_starts`; reset draws a handle that has
        start states, then one of its own."""
        st = self.start_states
        hid = st["handle_id"].astype(int)
        n_h = len(self.handle_set)
        count = np.bincount(hid, minlength=n_h)
        m = int(count.max())
        self.has_starts = count > 0
        tables = {}
        for k in _START_FIELDS:
            v = st[k]
            rows = np.zeros((n_h, m) + v.shape[1:], np.float32)
            for h in np.flatnonzero(self.has_starts):
                mine = v[hid == h]
                rows[h] = mine[np.arange(m) % len(mine)]
            tables[k] = jnp.asarray(rows)
        self._starts = tables
        self._start_count = jnp.asarray(np.maximum(count, 1), jnp.int32)

    def _start_ratio(self):
        lo, hi = self.config.init_joint_ratio
        return (lo, hi) if self.config.task == "open" else (1.0 - hi, 1.0 - lo)

    def scripted_start(self, key: jax.Array, handle_id: jax.Array | None = None):
        """One grasped-handle candidate: (record dict, valid bool). Unbatched; vmap it.
        handle_id: int32 [] (multi-handle batch)."""
        cfg = self.config
        k = jax.random.split(key, 5)
        root_pos, root_quat = self.sample_start_placement(k[0])
        lo, hi = self._joint_range()[0], self._joint_range()[1]
        r0, r1 = self._start_ratio()
        q0 = lo + (hi - lo) * jax.random.uniform(k[1], (), minval=r0, maxval=r1)
        g_pos = self._row(self._grasp_pos, handle_id)
        g_rot = self._row(self._grasp_rot, handle_id)
        g = jax.random.randint(k[2], (), 0, g_pos.shape[0])
        data, (hp, hr) = self._placed(root_pos, root_quat, q0, handle_id)
        data, ik_err = self._arm_at(
            data, hp + hr @ g_pos[g], hr @ g_rot[g], jnp.full((2,), FINGER_MAX)
        )
        p0, rot0, _, _ = self._tcp(data)

        def close(d, i):
            return self._physics(d, p0, rot0, self._close_finger(i)), None

        data, _ = jax.lax.scan(close, data, jnp.arange(cfg.close_steps, dtype=jnp.float32))
        noise = cfg.noise_scale * jax.random.uniform(
            k[3], (max(cfg.noise_steps, 1), 6), minval=-1.0, maxval=1.0
        )

        def jiggle(d, a):
            p, r, _, _ = self._tcp(d)
            tp, tr = delta_pose_target(p, r, a, cfg.pos_action_scale, cfg.rot_action_scale)
            return self._physics(d, tp, tr, 0.0), None

        if cfg.noise_steps:
            data, _ = jax.lax.scan(jiggle, data, noise[: cfg.noise_steps])
        p, r, _, _ = self._tcp(data)
        hp, hr = self._handle_pose(data)
        q = self._joint(data)
        rec = {
            "root_pos": root_pos,
            "root_quat": root_quat,
            "q": q,
            "rel_pos": hr.T @ (p - hp),
            "rel_rot": hr.T @ r,
            "fingers": data.qpos[self._finger_qadr],
            "q_arm": data.qpos[self.kin.qpos_adr],
        }
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        held = self._finger_gap(data) > cfg.grasp_success_gap
        valid = (
            held & (ik_err < 0.01) & finite & (jnp.linalg.norm(rec["rel_pos"] - g_pos[g]) < 0.03)
        )
        if handle_id is not None:
            rec["handle_id"] = jnp.asarray(handle_id, jnp.float32)
        return rec, valid

    def _cached_start_states(self) -> dict[str, np.ndarray]:
        """Valid scripted starts (`_START_FIELDS`, float32), disk-cached. Multi-handle batch:
        `start_candidates` tries per handle with a pre-grasp, up to `num_start_states` kept
        per handle, plus a `handle_id` column."""
        cfg = self.config
        if self.handle_set is None:
            handles = [
                self.handle.name,
                [
                    (p.type, np.round(p.size, 6).tolist(), np.round(p.pos, 6).tolist())
                    for p in self.handle.parts
                ],
            ]
        else:
            hs = self.handle_set
            handles = [hs.slot_types] + [(h.name, _part_signature(h)) for h in hs.assets]
        path = (
            _hash_file(
                "articulated_starts",
                [
                    np.frombuffer(model_fingerprint(self.mj_model), np.uint8),
                    np.asarray(self._grasp_pos),
                    np.asarray(self._grasp_rot),
                    *handles,
                    self.scene.source.name,
                    cfg.asset,
                    cfg.task,
                    cfg.start_candidates,
                    cfg.init_joint_ratio,
                    cfg.noise_steps,
                    cfg.noise_scale,
                    cfg.close_steps,
                    cfg.close_ramp_steps,
                    cfg.ctrl_dt,
                    cfg.n_substeps,
                    cfg.kp,
                    cfg.kd,
                    cfg.solver_iterations,
                    cfg.ls_iterations,
                    cfg.max_contact_points,
                    cfg.max_geom_pairs,
                    cfg.grasp_success_gap,
                    cfg.impl,
                    mujoco.__version__,
                    3,  # 2: ramped close; 3: the asset follows its mocap root on MJX-jax
                ],
            )
            + ".npz"
        )
        fields = _START_FIELDS + (() if self.handle_set is None else ("handle_id",))
        if os.path.exists(path):
            with np.load(path, allow_pickle=False) as z:
                out = {k: z[k] for k in fields}
        elif self.handle_set is None:
            keys = jax.random.split(jax.random.PRNGKey(cfg.handle_seed + 1), cfg.start_candidates)
            rec, valid = jax.jit(jax.vmap(self.scripted_start))(keys)
            valid = np.asarray(valid)
            out = {k: np.asarray(v)[valid].astype(np.float32) for k, v in rec.items()}
            save_npz(path, **out)
        else:
            hid = np.repeat(np.flatnonzero(self.has_grasps), cfg.start_candidates).astype(np.int32)
            keys = jax.random.split(jax.random.PRNGKey(cfg.handle_set_seed + 1), len(hid))
            rec, valid = _chunked(jax.jit(jax.vmap(self.scripted_start)), (np.asarray(keys), hid))
            valid = valid.astype(bool)
            out = {k: np.asarray(v)[valid].astype(np.float32) for k, v in rec.items()}
            save_npz(path, **out)
        if self.handle_set is None:
            return {k: v[: cfg.num_start_states] for k, v in out.items()}
        h = out["handle_id"].astype(int)
        rank = np.zeros(len(h), int)  # position of each record among its handle's
        for i in np.unique(h):
            rank[h == i] = np.arange(np.sum(h == i))
        keep = rank < cfg.num_start_states
        return {k: v[keep] for k, v in out.items()}

    # ---------------------------------------------------------------- reset / step
    def reset(self, key: jax.Array) -> State:
        k0, k1 = jax.random.split(key)
        hid = None
        if self.handle_set is None:
            i = jax.random.randint(k1, (), 0, self._starts["q"].shape[0])
            s = {k: v[i] for k, v in self._starts.items()}
        else:  # a handle with start states, then one of its own
            p = jnp.asarray(self.handle_probs(self.has_starts), jnp.float32)
            hid = jax.random.choice(jax.random.fold_in(key, 1), len(p), p=p)
            i = jax.random.randint(k1, (), 0, self._start_count[hid])
            s = {k: v[hid, i] for k, v in self._starts.items()}
        return self.compose(
            k0,
            s["root_pos"],
            s["root_quat"],
            s["q"],
            s["rel_pos"],
            s["rel_rot"],
            s["fingers"],
            s["q_arm"],
            hid,
        )

    def compose(
        self, rng, root_pos, root_quat, q0, rel_pos, rel_rot, fingers, q_arm, handle_id=None
    ) -> State:
        """Initial state from a stored grasp: TCP at (rel_pos [3], rel_rot [3,3]) in the
        handle frame of this world's asset at joint `q0`, fingers [2] (m), IK seed q_arm.
        handle_id: int32 [] handle of the multi-handle batch (required there)."""
        cfg = self.config
        data, (hp, hr) = self._placed(root_pos, root_quat, q0, handle_id)
        data, ik_err = self._arm_at(
            data, hp + hr @ rel_pos, hr @ rel_rot, fingers, q_seed=q_arm, ik_iters=30
        )
        data = data.replace(ctrl=data.ctrl.at[-1].set(0.0))
        lo, hi = self._joint_range()[0], self._joint_range()[1]
        q = self._joint(data)
        tcp = self._tcp(data)
        hp, hr = self._handle_pose(data)
        info = {
            "rng": rng,
            "t": jnp.zeros((), jnp.int32),
            "q_init": q,
            "q_target": joint_target(cfg.task, q, lo, hi, self._partial),
            "prev_rel": hr.T @ (tcp[0] - hp),
            "action_h": jnp.zeros(3),
            "terminal_pending": jnp.zeros((), bool),
            "truncation": jnp.zeros(()),
            "ik_error": ik_err,
        }
        terms = {k: jnp.zeros(()) for k in REWARD_TERMS}
        terms["dof_ratio"] = dof_ratio(q, info["q_target"], lo, hi)
        metrics = {
            **{f"reward/{k}": v for k, v in terms.items()},
            "success": jnp.zeros(()),
            "diverged": jnp.zeros(()),
        }
        obs = self._obs(data, info, terms, tcp, jnp.zeros(3), jnp.zeros(3))
        return State(
            data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=metrics, info=info
        )

    def _reward_terms(self, data, info, tcp_pos, tcp_rot, action):
        hp, hr = self._handle_pose(data)
        gp, gr = self._grasps_world(hp, hr, self._handle_id(data))
        lo, hi = self._joint_range()[0], self._joint_range()[1]
        rel = hr.T @ (tcp_pos - hp)
        a_h = hr.T @ jnp.clip(action[:3], -1.0, 1.0)
        return (
            {
                "grasp_keypoint": _reward_grasp_keypoint(tcp_pos, tcp_rot, gp, gr),
                "gripper_direction": -(hr.T @ tcp_rot[:, 2])[0],
                "dof_ratio": dof_ratio(self._joint(data), info["q_target"], lo, hi),
                "grasp_offset": jnp.linalg.norm(rel - info["prev_rel"]),
                "action_yz": jnp.linalg.norm(a_h[1:]),
            },
            rel,
            a_h,
        )

    def _reward(self, terms):
        cfg = self.config
        s = cfg.reward_scales
        dense = (
            s[0]
            * multi_scale(cfg.grasp_temp, terms["grasp_keypoint"])
            * _direction_factor(
                terms["gripper_direction"], cfg.direction_temp, cfg.direction_threshold
            )
            * jnp.exp(cfg.dof_temp * terms["dof_ratio"])
        )
        return (
            dense
            - s[1] * terms["grasp_offset"]
            - s[2] * jnp.maximum(terms["action_yz"] - cfg.action_yz_threshold, 0.0)
        )

    def success(self, terms) -> jax.Array:
        return (terms["dof_ratio"] < self.config.success_ratio).astype(jnp.float32)

    def _obs(self, data, info, terms, tcp, offset, a_h):
        parts = self._obs_common(data, tcp)
        parts.insert(6, jnp.reshape(data.qvel[self.ids.dofadr], (1,)))
        parts += [
            jnp.reshape(self._joint(data) - info["q_target"], (1,)),
            jnp.reshape(terms["grasp_keypoint"], (1,)),
            offset,
            a_h,
        ]
        return jnp.concatenate([jnp.ravel(x) for x in parts]).astype(jnp.float32)

    def policy_step(self, state: State, action: jax.Array) -> State:
        cfg = self.config
        p, r, _, _ = self._tcp(state.data)
        tp, tr = delta_pose_target(p, r, action, cfg.pos_action_scale, cfg.rot_action_scale)
        data = self._physics(state.data, tp, tr, 0.0)
        tcp = self._tcp(data)
        terms, rel, a_h = self._reward_terms(data, state.info, tcp[0], tcp[1], action)
        reward = self._reward(terms)
        t = state.info["t"] + 1
        last = t >= cfg.episode_length
        success = self.success(terms) * last.astype(jnp.float32)
        info = {**state.info, "t": t, "prev_rel": rel, "action_h": a_h}
        metrics = {**{f"reward/{k}": v for k, v in terms.items()}, "success": success}
        obs = self._obs(data, info, terms, tcp, rel - state.info["prev_rel"], a_h)
        obs, reward, metrics, diverged = self._guard(data, obs, reward, metrics)
        done = (last | diverged).astype(jnp.float32)
        return state.replace(
            data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info
        )


register("open", ArticulateEnv, lambda: ArticulateConfig(task="open"))
register("close", ArticulateEnv, lambda: ArticulateConfig(task="close"))
