"""Plan-Seq-Learn at scale in MJX (thesis ch.3): two-stage table-top tasks in which ONE local
policy, shared across stages, is trained with PPO while a traced Sequencing Module moves the
arm between stages.

Tasks: `psl_pick_place` (grasp a 4 cm cube, place it on a plate) and `psl_nut_peg` (grasp a
square nut by its handle, lower it around a round peg; the nut is a ring of four boxes plus a
handle box, MJX-friendly primitives only). Plan = ((grasp, object), (place, target)).

Stage conditions are traced versions of `envs_mjx.core.stages` (the CPU PSL pipeline),
with its dataclass thresholds as the single source of truth: grasp = object risen >= `lift`
above its stage-start height AND caged (>= `min_points` of the object's surface key-points
inside the finger box in the hand frame, fingers not closed on nothing); place = object bottom
within `xy_radius` of the target centre and in the `z_above` band above the target top AND
released (not caged; as the CPU pipeline checks it). For the nut the place target is the
peg's base (the table) and the nut must also be around the peg: ring centre within the hole's
clearance of the peg axis, i.e. lowered over it rather than dropped beside it.

Stage clock (thesis: "evaluate the condition at every time-step ... otherwise it times out
after H_l steps", H_l = 25): a stage advances when its condition holds or it times out; a
timed-out stage counts as failed but the episode goes on to the next stage (the thesis' plan
loop continues after `break`/timeout). The episode terminates (`done`) when the last stage
ends; `success` = every stage's condition was met.

Sequencing (traced, no host round-trip): at reset and at every stage advance the arm is set to
a pre-pose `approach_height` above the next stage's target (gripper down, yawed to the
object), solved by `PandaKinematics.ik` from the current joints, qvel zeroed; +-`approach_noise`
models the Sequencing Module's pose-estimation error, and `pose_noise` adds the thesis'
pose-noise ablation (Gaussian, std sigma, kept `POSE_NOISE_CLEARANCE` above the target). This
is a teleport, the MJX stand-in for the thesis' motion planner reaching q_target (the learner
never sees the path). After a met grasp the object is carried by the same rigid transform as
the TCP (the planner treats the grasped object as part of the robot), so a held object stays
held exactly; after a timed-out grasp nothing is carried. We
teleport rather than run the impedance controller to the IK pose under `lax.cond` because
under `vmap` a cond lowers to a select: every world would pay the N extra physics substeps on
every step; the teleport costs one IK solve and a select.

Deferred sequencing (the batch guard): the same select would make every world pay the
`ik_iters` IK iterations on every step, though a stage ends once per ~25 steps. So
`policy_step` is pure and IK-free: where a non-last stage ended it sets
`info['sequence_pending']` (with the move's key `sequence_key` and `sequence_held`) and
`sequence_phase(state)` performs the move and recomputes what depends on the moved world
(obs, `stage_start`, divergence masking, from this step's raw terms and flags kept in
`info['step_raw']`). `Env.step` = `policy_step` + `sequence_phase` under `lax.cond` (correct
unbatched, alone); `envs_mjx.core.wrappers.VmapWrapper` instead runs the vmapped phase once
per batch under `lax.cond(any(pending))`, as it runs a terminal phase, so steps on which no
world advanced skip the IK. Both give the same states, rewards and RNG stream as sequencing
inside the step. A wrapper that calls `policy_step` itself must run the phase where pending
(`EpisodeWrapper` does: deferred for `action_repeat` 1, inside its repeat loop otherwise).

Action: the RAPS low-level protocol of `envs_mjx.raps_tasks` (7-d `[dpos, drot, gripper]` in
[-1, 1] into the task-space impedance controller; gripper +1 open / -1 closed), on the same
Panda table-top base. Observation (local, float32 [26]; state features stand in for the
thesis' wrist camera, which is the DAgger students' business): finger joints (2), TCP linear
and angular velocity in the TCP frame (6), world down in the TCP frame (3), object grasp point
minus TCP (3, TCP frame), object orientation in the TCP frame (6: first two columns), current
stage goal minus object (3, TCP frame: the lift goal for grasp stages, the place point for
place stages), stage time fraction (1), one-hot stage (2).

Reward (x `reward_scale`): grasp stages reach + `grasp_weight` x caged + `lift_weight` x
caged x rise / lift;
place stages carry (caged x closeness of object to the place point) + place (in region) +
release (in region and not caged); + `stage_bonus` on the step a stage condition fires. Every
raw term is in `metrics` as `reward/<name>`; `stage_complete` / `stage_timeout` sum to the
stages completed / timed out per episode.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.core.config import field
from envs_mjx.core.env import State, tree_where
from envs_mjx.core.stages import STAGE_TIMEOUT, GraspCondition, PlaceCondition
from envs_mjx.raps_tasks import TCP_DOWN, PandaTableTask, PandaTaskConfig
from envs_mjx.registry import register
from envs_mjx.robots.panda.kinematics import mat_to_quat, quat_to_mat
from envs_mjx.robots.panda.model import FINGER_MAX
from envs_mjx.skills import _tabletop as tt

GRASP, PLACE = 0, 1
#: `pose_noise` never lowers the pre-pose below this height (m) over the stage target (the
#: grasp point / the held object's place point): a teleport into the object or the plate would
#: start the stage in penetration (the CPU pipeline likewise keeps a noisy pre-grasp above the
#: object's top).
POSE_NOISE_CLEARANCE = 0.04
#: Reward terms in summation order (the reward is their sum in this order; dicts that went
#: through a pytree come back key-sorted, so the order is fixed here).
_TERMS = ("reach", "grasp", "lift", "carry", "place", "release", "bonus")


@dataclasses.dataclass(frozen=True)
class PslTaskConfig(PandaTaskConfig):
    """Configuration of the PSL MJX tasks (units: m, rad, s); the Panda/controller fields are
    `envs_mjx.raps_tasks.PandaTaskConfig`'s."""

    stage_timeout: int = field(
        STAGE_TIMEOUT, doc="low-level steps before a stage times out (thesis H_l = 25)", low=1
    )
    approach_height: float = field(
        0.06, doc="pre-pose height of the TCP / held object above the stage target (m)", low=0.0
    )
    approach_noise: float = field(
        0.01, doc="uniform +- xyz error of the sequenced pre-pose (pose estimate, m)", low=0.0
    )
    pose_noise: float = field(
        0.0,
        doc="std (m) of Gaussian noise on the sequenced pre-pose position, on top of "
        "approach_noise (the thesis' pose-noise ablation, sigma 0.01 / 0.025 / 0.1 / 0.5 on "
        "RS-Can); the noisy pre-pose never drops below 4 cm over the stage target",
        low=0.0,
    )
    ik_iters: int = field(40, doc="damped-least-squares IK iterations per sequencing", low=1)
    object_noise: float = field(
        0.05, doc="uniform +- xy noise of the object and target positions (m)", low=0.0
    )
    yaw_noise: float = field(0.3, doc="uniform +- yaw of the object (rad)", low=0.0)
    grasp_weight: float = field(0.5, doc="weight of the caged term (grasp stages)", low=0.0)
    lift_weight: float = field(
        2.0,
        doc="weight of the caged x rise term (grasp stages): above grasp_weight so that "
        "holding without lifting is not a resting point",
        low=0.0,
    )
    stage_bonus: float = field(5.0, doc="reward when a stage condition fires", low=0.0)
    reward_scale: float = field(0.1, doc="scale of the per-step reward", low=0.0)


# Traced stage conditions (thresholds: envs_mjx.core.stages) -------------------------


def caged(
    cond: GraspCondition,
    obj_points: jax.Array,
    hand_pos: jax.Array,
    hand_rot: jax.Array,
    opening: jax.Array,
) -> jax.Array:
    """`GraspCondition.caged` traced: object points [N, 3] (world) inside the finger box in
    the hand frame ([3], [3, 3]), or on both sides of the pads in its slab (an object wider
    than the pads); `opening` = per-finger opening (m). bool []."""
    local = (obj_points - hand_pos) @ hand_rot
    slab = (jnp.abs(local[:, 1]) <= opening + 0.005) & (
        jnp.abs(local[:, 2] - cond.cage_z) <= cond.cage_half[1]
    )
    x, half = local[:, 0], cond.cage_half[0]
    pads = jnp.sum(slab & (jnp.abs(x) <= half))
    left = jnp.sum(slab & (x < -half) & (x >= -cond.span))
    right = jnp.sum(slab & (x > half) & (x <= cond.span))
    held = (pads >= cond.min_points) | (jnp.minimum(left, right) >= cond.min_points)
    return (opening >= cond.min_opening) & held


def grasp_condition(
    cond: GraspCondition,
    start_pos: jax.Array,
    obj_pos: jax.Array,
    obj_points: jax.Array,
    hand_pos: jax.Array,
    hand_rot: jax.Array,
    opening: jax.Array,
) -> jax.Array:
    """`GraspCondition.__call__` traced: risen >= `lift` since the stage began AND caged."""
    lifted = obj_pos[2] - start_pos[2] >= cond.lift
    return lifted & caged(cond, obj_points, hand_pos, hand_rot, opening)


def place_region(
    cond: PlaceCondition, obj_bottom: jax.Array, target_pos: jax.Array, target_top: jax.Array
) -> jax.Array:
    """`PlaceCondition.__call__` traced: object bottom point [3] within `xy_radius` of the
    target centre and `z_above` of the target top. bool []."""
    dxy = jnp.linalg.norm(obj_bottom[:2] - target_pos[:2])
    dz = obj_bottom[2] - target_top
    return (dxy <= cond.xy_radius) & (dz >= cond.z_above[0]) & (dz <= cond.z_above[1])


def _box_surface_points(half, center=(0.0, 0.0, 0.0), spacing: float = 0.01) -> np.ndarray:
    """Grid points on the surface of a box (half sizes [3], centre [3]), about `spacing`
    apart: the stand-in for the segmented object point cloud of the CPU pipeline."""
    axes = [np.linspace(-h, h, max(2, int(round(2 * h / spacing)) + 1)) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on = np.any(np.isclose(np.abs(g), np.asarray(half)), axis=1)
    return (g[on] + np.asarray(center)).astype(np.float32)


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def _rot_z(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _PslTask(PandaTableTask):
    """Panda + one free object + one static (mocap) target; plan (grasp obj, place target).

    Subclasses set `OBJ_HALF_Z` (ring/cube half height), `GRASP_LOCAL` (grasp point in the
    object frame), `_object_boxes()` and `_add_target`, `_target_pose`, `_place_extra`."""

    STAGES = (GRASP, PLACE)
    #: `policy_step` leaves the stage-advance move to `sequence_phase` (module docstring).
    has_sequence_phase = True
    OBJ_HALF_Z = 0.02
    DENSITY = 500.0  # kg/m^3
    GRASP_LOCAL = (0.0, 0.0, 0.0)

    def __init__(self, config: PslTaskConfig):
        self.grasp_cond, self.place_cond = GraspCondition(), PlaceCondition()
        super().__init__(config)
        boxes = self._object_boxes()
        self.obj_points = np.concatenate([_box_surface_points(h, c) for h, c in boxes])
        self._stage_kind = np.asarray(self.STAGES, np.int32)

    @property
    def n_stages(self) -> int:
        return len(self.STAGES)

    @property
    def episode_length(self) -> int:
        """Every stage at most `stage_timeout` steps."""
        return self.n_stages * self.config.stage_timeout

    # Scene -----------------------------------------------------------------------------
    def _object_boxes(self) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """(half sizes, centre) of the object's boxes in its body frame."""
        raise NotImplementedError

    def _add_objects(self, spec):
        b = spec.worldbody.add_body(name="obj", pos=[0.5, 0.0, self.OBJ_HALF_Z + 0.001])
        b.add_freejoint(name="obj_joint")
        for i, (half, centre) in enumerate(self._object_boxes()):
            g = b.add_geom(
                name=f"obj_geom{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=list(half),
                pos=list(centre),
                density=self.DENSITY,
                rgba=[0.8, 0.1, 0.1, 1.0],
                friction=[1.0, 0.005, 0.0001],
                condim=3,
            )
            tt.set_collision(g, tt.OBJECT)
        target = spec.worldbody.add_body(name="target", mocap=True, pos=[0.5, 0.15, 0.0])
        self._add_target(target)

    def _add_target(self, body) -> None:
        raise NotImplementedError

    def _resolve(self, m):
        self._obj_qadr = int(m.jnt_qposadr[m.joint("obj_joint").id])
        self._obj_dof = int(m.jnt_dofadr[m.joint("obj_joint").id])
        self._target_mocap = int(m.body_mocapid[m.body("target").id])

    # Object / target state ----------------------------------------------------------------
    def object_pose(self, data) -> tuple[jax.Array, jax.Array]:
        """Object position [3] (body origin) and rotation [3, 3], world frame."""
        a = self._obj_qadr
        return data.qpos[a : a + 3], quat_to_mat(data.qpos[a + 3 : a + 7])

    def grasp_point(self, data) -> jax.Array:
        p, r = self.object_pose(data)
        return p + r @ jnp.asarray(self.GRASP_LOCAL, jnp.float32)

    def target_pos(self, data) -> jax.Array:
        return data.mocap_pos[self._target_mocap]

    def _region_top(self, data) -> jax.Array:
        """Height the place band is measured from (plate top; the table for the peg)."""
        raise NotImplementedError

    def _approach_top(self, data) -> jax.Array:
        """Height the held object hovers `approach_height` above at the place pre-pose."""
        return self._region_top(data)

    def _place_extra(self, data) -> jax.Array:
        """Task-specific extra place test (bool []); True by default."""
        return jnp.ones((), bool)

    def hand_pose(self, data) -> tuple[jax.Array, jax.Array]:
        """`hand` body pose (the frame of the cage box): position [3], rotation [3, 3]."""
        ps, rs, _, _ = self.kin.frames(data.qpos[self.kin.qpos_adr])
        return ps[-1], rs[-1]

    def opening(self, data) -> jax.Array:
        """Per-finger opening (m): mean of the two finger joints."""
        return jnp.mean(data.qpos[self._finger_qadr])

    def is_caged(self, data) -> jax.Array:
        p, r = self.object_pose(data)
        pts = p + jnp.asarray(self.obj_points) @ r.T
        hp, hr = self.hand_pose(data)
        return caged(self.grasp_cond, pts, hp, hr, self.opening(data))

    def grasp_done(self, data, start_pos) -> jax.Array:
        p, r = self.object_pose(data)
        pts = p + jnp.asarray(self.obj_points) @ r.T
        hp, hr = self.hand_pose(data)
        return grasp_condition(self.grasp_cond, start_pos, p, pts, hp, hr, self.opening(data))

    def in_place_region(self, data) -> jax.Array:
        p, _ = self.object_pose(data)
        bottom = p - jnp.array([0.0, 0.0, self.OBJ_HALF_Z])
        inside = place_region(
            self.place_cond, bottom, self.target_pos(data), self._region_top(data)
        )
        return inside & self._place_extra(data)

    def place_done(self, data) -> jax.Array:
        return self.in_place_region(data) & ~self.is_caged(data)

    def stage_condition(self, data, stage, start_pos) -> jax.Array:
        """The current stage's termination condition (bool [])."""
        kind = jnp.asarray(self._stage_kind)[stage]
        return jnp.where(kind == GRASP, self.grasp_done(data, start_pos), self.place_done(data))

    def _place_point(self, data) -> jax.Array:
        """Where the object origin should be when placed (region centre, resting)."""
        t = self.target_pos(data)
        return jnp.array([t[0], t[1], self._region_top(data) + self.OBJ_HALF_Z])

    def stage_goal(self, data, stage, start_pos) -> jax.Array:
        """Goal position of the object origin for the stage [3]: lifted, or placed."""
        kind = jnp.asarray(self._stage_kind)[stage]
        lifted = start_pos + jnp.array([0.0, 0.0, self.grasp_cond.lift])
        return jnp.where(kind == GRASP, lifted, self._place_point(data))

    # Sequencing Module -----------------------------------------------------------------
    def prepose(self, data, stage, key, held) -> tuple[jax.Array, jax.Array]:
        """Pre-pose TCP target of `stage` (position [3], rotation [3, 3]) with noise.

        grasp: `approach_height` above the grasp point, gripper down, yawed to the object;
        place: the `held` object `approach_height` above the approach top (hand rotation
        kept), or, with nothing held, the TCP there, gripper down."""
        cfg = self.config
        kind = jnp.asarray(self._stage_kind)[stage]
        up = jnp.array([0.0, 0.0, cfg.approach_height])
        _, r_obj = self.object_pose(data)
        yaw = jnp.arctan2(r_obj[1, 0], r_obj[0, 0])
        down = _rot_z(yaw) @ jnp.asarray(TCP_DOWN)
        g_pos = self.grasp_point(data) + up
        tcp, r_tcp = self.kin.fk(data.qpos[self.kin.qpos_adr])
        obj, _ = self.object_pose(data)
        t = self.target_pos(data)
        hover = jnp.array([t[0], t[1], self._approach_top(data) + self.OBJ_HALF_Z]) + up
        p_pos = jnp.where(held, tcp + hover - obj, hover)
        p_rot = jnp.where(held, r_tcp, jnp.asarray(TCP_DOWN))
        pos = jnp.where(kind == GRASP, g_pos, p_pos)
        rot = jnp.where(kind == GRASP, down, p_rot)
        n = cfg.approach_noise
        noisy = pos + jax.random.uniform(key, (3,), minval=-n, maxval=n)
        if cfg.pose_noise > 0:  # static: the default keeps its RNG stream and program
            eps = cfg.pose_noise * jax.random.normal(jax.random.fold_in(key, 1), (3,))
            floor = pos[2] - cfg.approach_height + POSE_NOISE_CLEARANCE
            noisy = noisy + eps
            noisy = noisy.at[2].set(jnp.maximum(noisy[2], floor))
        return noisy, rot

    def sequence(self, data, stage, key, held):
        """Moves the arm to `stage`'s pre-pose (IK, teleport, qvel zeroed); a `held` object
        (bool []: the grasp stage just ended with its condition met, the thesis' "object
        detected as grasped") is carried by the TCP's rigid transform. Only a met grasp
        carries: a grasp that timed out with the fingers merely around the object leaves it
        behind (else a timeout would deliver the object for free). Opens the fingers before
        a grasp stage."""
        kin = self.kin
        q0 = data.qpos[kin.qpos_adr]
        p0, r0 = kin.fk(q0)
        pos, rot = self.prepose(data, stage, key, held)
        q1, _ = kin.ik(q0, pos, rot, iters=self.config.ik_iters)
        p1, r1 = kin.fk(q1)
        qpos = data.qpos.at[kin.qpos_adr].set(q1)
        obj, r_obj = self.object_pose(data)
        d_rot = r1 @ r0.T
        a = self._obj_qadr
        moved_pos = p1 + d_rot @ (obj - p0)
        moved_quat = mat_to_quat(d_rot @ r_obj)
        qpos = qpos.at[a : a + 3].set(jnp.where(held, moved_pos, obj))
        qpos = qpos.at[a + 3 : a + 7].set(jnp.where(held, moved_quat, qpos[a + 3 : a + 7]))
        is_grasp = jnp.asarray(self._stage_kind)[stage] == GRASP
        fingers = jnp.where(is_grasp, FINGER_MAX, qpos[self._finger_qadr])
        qpos = qpos.at[self._finger_qadr].set(fingers)
        # mjx.step starts with a forward pass over qpos, and everything read before the next
        # step (obs, conditions) comes from qpos, so no mjx.forward is needed here.
        return data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel))

    # Scripted expert (state-based) -----------------------------------------------------
    def expert_action(
        self, state: State, lift_below: float = 0.017, retract_above: float = 0.035,
        gain: float = 2.0,
    ) -> jax.Array:  # fmt: skip
        """A privileged scripted local policy (true object state, unbatched; a baseline, not
        a ceiling: PPO does better, 99 % against its 64 % without noise): grasp = move
        to the grasp point with open fingers (`gain` x the error, clipped), close, lift once
        the fingers stop on the object (per-finger opening < `lift_below`); place = lower
        the held object to the place point, open until the fingers clear it (opening >
        `retract_above`), retract up. float32 [7]."""
        d = state.data
        sc = self.config.pos_action_scale
        up = jnp.array([0.0, 0.0, 1.0])
        tcp, _ = self.kin.fk(d.qpos[self.kin.qpos_adr])
        obj, _ = self.object_pose(d)
        op = self.opening(d)
        e0 = self.grasp_point(d) - tcp
        descend = (op > 0.035) & (e0[2] < -0.006)
        lift = jnp.where(op < lift_below, up, 0.0 * up)
        dpos0 = jnp.where(descend, jnp.clip(e0 / sc * gain, -1, 1), lift)
        e1 = self._place_point(d) - obj
        lower = (op < 0.03) & (e1[2] < -0.006)
        retract = jnp.where(op > retract_above, up, 0.0 * up)
        dpos1 = jnp.where(lower, jnp.clip(e1 / sc * gain, -1, 1), retract)
        first = state.info["stage"] == 0
        dpos = jnp.where(first, dpos0, dpos1)
        grip = jnp.where(first, jnp.where(descend, 1.0, -1.0), jnp.where(lower, -1.0, 1.0))
        return jnp.concatenate([dpos, jnp.zeros(3), grip[None]]).astype(jnp.float32)

    # Observation / reward ----------------------------------------------------------------
    def _local_obs(self, data, stage, stage_t, start_pos) -> jax.Array:
        kin = self.kin
        q, qd = data.qpos[kin.qpos_adr], data.qvel[kin.dof_adr]
        tcp, r, jac = kin.jacobian(q)
        vel = jac @ qd
        _, r_obj = self.object_pose(data)
        obj, _ = self.object_pose(data)
        rel_obj = r.T @ (self.grasp_point(data) - tcp)
        rel_goal = r.T @ (self.stage_goal(data, stage, start_pos) - obj)
        r_local = r.T @ r_obj
        onehot = jax.nn.one_hot(stage, self.n_stages)
        frac = stage_t / self.config.stage_timeout
        parts = [
            data.qpos[self._finger_qadr],
            r.T @ vel[:3],
            r.T @ vel[3:],
            r.T @ jnp.array([0.0, 0.0, -1.0]),
            rel_obj,
            r_local[:, 0],
            r_local[:, 1],
            rel_goal,
            jnp.reshape(frac, (1,)),
            onehot,
        ]
        return jnp.concatenate(parts).astype(jnp.float32)

    def _terms(self, data, stage, start_pos, cond) -> dict[str, jax.Array]:
        kind = jnp.asarray(self._stage_kind)[stage]
        g, p = (kind == GRASP).astype(jnp.float32), (kind == PLACE).astype(jnp.float32)
        tcp, _ = self.kin.fk(data.qpos[self.kin.qpos_adr])
        obj, _ = self.object_pose(data)
        held = self.is_caged(data).astype(jnp.float32)
        rise = jnp.clip((obj[2] - start_pos[2]) / self.grasp_cond.lift, 0.0, 1.0)
        d_reach = jnp.linalg.norm(self.grasp_point(data) - tcp)
        d_place = jnp.linalg.norm(self._place_point(data) - obj)
        region = self.in_place_region(data).astype(jnp.float32)
        return {
            "reach": g * (1.0 - jnp.tanh(10.0 * d_reach)),
            "grasp": g * held * self.config.grasp_weight,
            "lift": g * held * rise * self.config.lift_weight,
            "carry": p * held * (1.0 - jnp.tanh(10.0 * d_place)),
            "place": p * region,
            "release": p * region * (1.0 - held),
            "bonus": self.config.stage_bonus * cond.astype(jnp.float32),
        }

    # Env -------------------------------------------------------------------------------
    def _place_world(self, key, data):
        """Per-world object pose (qpos) and target position (mocap), traced."""
        cfg = self.config
        k1, k2, k3 = jax.random.split(key, 3)
        n = cfg.object_noise
        xy = jnp.asarray(self.OBJ_XY) + jax.random.uniform(k1, (2,), minval=-n, maxval=n)
        yaw = jax.random.uniform(k2, (), minval=-cfg.yaw_noise, maxval=cfg.yaw_noise)
        a = self._obj_qadr
        qpos = data.qpos.at[a : a + 3].set(jnp.array([xy[0], xy[1], self.OBJ_HALF_Z + 0.001]))
        qpos = qpos.at[a + 3 : a + 7].set(_yaw_quat(yaw))
        txy = jnp.asarray(self.TARGET_XY) + jax.random.uniform(k3, (2,), minval=-n, maxval=n)
        mpos = data.mocap_pos.at[self._target_mocap].set(jnp.array([txy[0], txy[1], 0.0]))
        return data.replace(qpos=qpos, mocap_pos=mpos)

    def reset(self, key: jax.Array) -> State:
        k_obj, k_seq, k_rng = jax.random.split(key, 3)
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32).at[self.kin.qpos_adr].set(self.q_home)
        qpos = qpos.at[self._finger_qadr].set(FINGER_MAX)
        data = self._make_data()
        data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel))
        data = self._place_world(k_obj, data)
        stage = jnp.zeros((), jnp.int32)
        data = self.sequence(data, stage, k_seq, jnp.zeros((), bool))
        data = mjx.forward(self.mjx_model, data)
        start, _ = self.object_pose(data)
        terms = self._terms(data, stage, start, jnp.zeros((), bool))
        metrics = {f"reward/{k}": jnp.zeros_like(v) for k, v in terms.items()}
        metrics.update(
            stage_complete=jnp.zeros(()), stage_timeout=jnp.zeros(()), success=jnp.zeros(())
        )
        no = jnp.zeros((), bool)
        info = {
            "rng": k_rng,
            "t": jnp.zeros((), jnp.int32),
            "stage": stage,
            "stage_t": jnp.zeros((), jnp.int32),
            "stage_start": start,
            "stages_met": jnp.zeros((), jnp.int32),
            "sequence_pending": no,
            "sequence_key": k_seq,
            "sequence_held": no,
            "step_raw": {
                "terms": {k: jnp.zeros_like(v) for k, v in terms.items()},
                "cond": no,
                "timed_out": no,
                "success": no,
                "finished": no,
            },
        }
        obs = self._local_obs(data, stage, info["stage_t"], start)
        return State(
            data=data,
            obs=obs,
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics=metrics,
            info=info,
        )

    def advance_clock(self, data, info, cond):
        """Stage clock without the move (pure, no IK): returns (info, done, timed_out) after
        this step's condition `cond`. Where a non-last stage ended (condition or timeout)
        `info['sequence_pending']` is set, with the move's key and held flag, for
        `sequence_phase`; `stage_start` is the unmoved object there until the move."""
        cfg = self.config
        stage, t = info["stage"], info["stage_t"] + 1
        timed_out = (t >= cfg.stage_timeout) & ~cond
        ended = cond | timed_out
        last = stage == self.n_stages - 1
        nxt = jnp.where(ended & ~last, stage + 1, stage)
        key, k_seq = jax.random.split(info["rng"])
        grasped = cond & (jnp.asarray(self._stage_kind)[stage] == GRASP)
        start, _ = self.object_pose(data)
        info = {
            **info,
            "rng": key,
            "t": info["t"] + 1,
            "stage": nxt,
            "stage_t": jnp.where(ended, 0, t),
            "stage_start": jnp.where(ended, start, info["stage_start"]),
            "stages_met": info["stages_met"] + cond.astype(jnp.int32),
            "sequence_pending": ended & ~last,
            "sequence_key": k_seq,
            "sequence_held": grasped,
        }
        return info, ended & last, timed_out

    def _apply_sequence(self, data, info):
        """The pending move: (data, info) with the arm at the new stage's pre-pose and
        `stage_start` read from the moved object."""
        data = self.sequence(data, info["stage"], info["sequence_key"], info["sequence_held"])
        start, _ = self.object_pose(data)
        return data, {**info, "stage_start": start, "sequence_pending": jnp.zeros((), bool)}

    def advance(self, data, info, cond):
        """Stage clock with the move done at once: returns (data, info, done, timed_out);
        on advance (condition or timeout) the next stage is sequenced."""
        info, done, timed_out = self.advance_clock(data, info, cond)
        pending = info["sequence_pending"]
        data, info = tree_where(pending, self._apply_sequence(data, info), (data, info))
        return data, info, done, timed_out

    def _finish(self, state: State, data, info) -> State:
        """The step's State from (possibly moved) `data`: obs, divergence masking of the raw
        terms and flags in `info['step_raw']`, reward, done."""
        cfg = self.config
        raw = info["step_raw"]
        terms = raw["terms"]
        obs = self._local_obs(data, info["stage"], info["stage_t"], info["stage_start"])
        diverged = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(obs)))
        ok = (~diverged).astype(jnp.float32)
        reward = cfg.reward_scale * sum(terms[k] for k in _TERMS)
        metrics = {f"reward/{k}": ok * terms[k] for k in _TERMS}
        metrics.update(
            stage_complete=ok * raw["cond"].astype(jnp.float32),
            stage_timeout=ok * raw["timed_out"].astype(jnp.float32),
            success=ok * raw["success"].astype(jnp.float32),
        )
        return state.replace(
            data=data,
            obs=jnp.where(jnp.isfinite(obs), obs, 0.0),
            reward=jnp.where(diverged, 0.0, reward),
            done=(raw["finished"] | diverged).astype(jnp.float32),
            metrics=metrics,
            info=info,
        )

    def policy_step(self, state: State, action: jax.Array) -> State:
        """One control step WITHOUT the stage-advance move: where
        `info['sequence_pending']`, `sequence_phase` must follow (`step` and the wrappers
        do); elsewhere the returned State is final."""
        info = state.info
        data = self.apply_action(state.data, action)
        stage = info["stage"]
        cond = self.stage_condition(data, stage, info["stage_start"])
        terms = self._terms(data, stage, info["stage_start"], cond)
        success = cond & (stage == self.n_stages - 1) & (info["stages_met"] == self.n_stages - 1)
        info, finished, timed_out = self.advance_clock(data, info, cond)
        raw = {
            "terms": terms,
            "cond": cond,
            "timed_out": timed_out,
            "success": success,
            "finished": finished,
        }
        return self._finish(state, data, {**info, "step_raw": raw})

    def sequence_phase(self, state: State) -> State:
        """The deferred Sequencing Module move of a world whose stage just advanced (called
        only where `info['sequence_pending']`): teleport to the pre-pose, then the step's
        obs / reward / done from the moved world."""
        data, info = self._apply_sequence(state.data, state.info)
        return self._finish(state, data, info)


class PslPickPlaceEnv(_PslTask):
    """Grasp a 4 cm cube, place it on a 12 x 12 cm plate."""

    HALF = 0.02
    OBJ_HALF_Z = HALF
    OBJ_XY = (0.5, -0.1)
    TARGET_XY = (0.5, 0.15)
    PLATE = (0.06, 0.06, 0.005)  # plate half sizes (m)

    def _object_boxes(self):
        return [((self.HALF,) * 3, (0.0, 0.0, 0.0))]

    def _add_target(self, body):
        g = body.add_geom(
            name="plate",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(self.PLATE),
            pos=[0.0, 0.0, self.PLATE[2]],
            rgba=[0.2, 0.6, 0.2, 1.0],
        )
        tt.set_collision(g, tt.OBSTACLE)

    def _region_top(self, data):
        return self.target_pos(data)[2] + 2 * self.PLATE[2]


class PslNutPegEnv(_PslTask):
    """Grasp a square nut (ring of four boxes + a handle box) by its handle and lower it
    around a round peg (a capsule from the table to `2 * PEG_HALF_Z`)."""

    RING_IN = 0.022  # inner half width of the square hole (m)
    WALL = 0.012  # ring wall thickness (m)
    RING_HALF_Z = 0.01
    HANDLE = (0.02, 0.025, 0.01)  # handle half sizes: across (grasp width), along +y, height
    PEG_R, PEG_HALF_Z = 0.012, 0.025
    OBJ_HALF_Z = RING_HALF_Z
    #: Light (40 g): held by the handle the ring is a cantilever; heavier, it pivots in the
    #: pads and droops instead of rising with the hand.
    DENSITY = 200.0
    OBJ_XY = (0.45, -0.12)
    TARGET_XY = (0.55, 0.12)
    #: Ring centre to peg axis (xy) allowed once the nut is down: the hole's clearance plus
    #: 5 mm of contact slack.
    AROUND = RING_IN - PEG_R + 0.005

    @property
    def GRASP_LOCAL(self):  # noqa: N802 - class-constant style, derived from the geometry
        return (0.0, self.RING_IN + self.WALL + self.HANDLE[1], 0.0)

    def _object_boxes(self):
        i, w, hz = self.RING_IN, self.WALL, self.RING_HALF_Z
        c = i + w / 2
        long = (i + w, w / 2, hz)  # walls along x (at +-y)
        short = (w / 2, i, hz)  # walls along y (at +-x)
        return [
            (long, (0.0, c, 0.0)),
            (long, (0.0, -c, 0.0)),
            (short, (c, 0.0, 0.0)),
            (short, (-c, 0.0, 0.0)),
            (self.HANDLE, self.GRASP_LOCAL),
        ]

    def _add_target(self, body):
        # A capsule (MJX has no cylinder-box collision) whose rounded cap ends at the top.
        g = body.add_geom(
            name="peg",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[self.PEG_R, self.PEG_HALF_Z - self.PEG_R, 0.0],
            pos=[0.0, 0.0, self.PEG_HALF_Z],
            rgba=[0.7, 0.7, 0.7, 1.0],
        )
        tt.set_collision(g, tt.OBSTACLE)

    def _region_top(self, data):
        return self.target_pos(data)[2]  # the peg's base: the nut must come down to the table

    def _approach_top(self, data):
        return self.target_pos(data)[2] + 2 * self.PEG_HALF_Z

    def _place_extra(self, data):
        """Around the peg: ring centre within the hole's clearance of the axis, below its top."""
        p, _ = self.object_pose(data)
        t = self.target_pos(data)
        around = jnp.linalg.norm(p[:2] - t[:2]) <= self.AROUND
        return around & (p[2] < t[2] + 2 * self.PEG_HALF_Z)


register("psl_pick_place", PslPickPlaceEnv, PslTaskConfig)
register("psl_nut_peg", PslNutPegEnv, PslTaskConfig)
__all__ = [
    "PslNutPegEnv",
    "PslPickPlaceEnv",
    "PslTaskConfig",
    "caged",
    "grasp_condition",
    "place_region",
]
